"""The paper's grid on Ray Tune: one cell (algorithm, reward, penetration, seed) is one
``train.py`` run followed by its ``evaluate.py`` evaluation, each in its own subprocess
(libsumo allows one simulation per process).

``sweeps/<name>/`` holds

- ``sweep.yaml``: what every run of the sweep shares (budget, ``--set``, evaluation protocol,
  env copies); written by the first invocation, checked by every later one;
- ``runs/<algo>_<reward>_p<pen>_s<seed>/``: plain ``train.py`` run folders, each with
  ``eval/`` (``evaluate.py``'s tables and ``trials.csv``) and ``cell_done.json`` once finished;
- ``logs/<cell>.log``: the output of the cell's subprocesses;
- ``ray/``: Tune's experiment state, one experiment per invocation;
- ``failures.csv``: cells that failed after their retries, one line per failure.

Running the same command again resumes the sweep: finished cells are skipped, interrupted
ones continue from their newest checkpoint (``train.py --resume``).
"""

from __future__ import annotations

import csv
import ctypes
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
SPEC_FILE = "sweep.yaml"
DONE_FILE = "cell_done.json"
POLL_S = 10.0  # seconds between progress reports of a running cell
PROGRESS_WINDOW = 100  # episodes in the running success rate and return reported to Tune


@dataclass(frozen=True)
class Cell:
    algo: str
    reward: str
    penetration: float
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algo}_{self.reward}_p{self.penetration:g}_s{self.seed}"


@dataclass
class SweepSpec:
    """A sweep's axes and the settings its runs share."""

    name: str
    algos: list[str]
    rewards: list[str]
    penetrations: list[float]
    seeds: list[int]
    episodes: int = 50000
    sets: list[str] = dataclasses.field(default_factory=list)
    eval_trials: int = 3
    eval_episodes: int = 1000
    n_envs: int = 1
    profile: str = "paper"

    SHARED = ("episodes", "sets", "eval_trials", "eval_episodes", "n_envs", "profile")

    def cells(self) -> list[Cell]:
        return [Cell(a, r, float(p), int(s)) for a in self.algos for r in self.rewards
                for p in self.penetrations for s in self.seeds]

    def shared(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.SHARED}


class SweepError(ValueError):
    """A sweep that cannot start as asked (the command line exits with 2)."""


def sweep_dir(root: Path, name: str) -> Path:
    return (Path(root) / name).resolve()


def record_spec(folder: Path, spec: SweepSpec) -> None:
    """Write ``sweep.yaml`` on the first invocation; later ones must share its settings (the
    axes may grow: new cells join the sweep)."""
    path = folder / SPEC_FILE
    if path.exists():
        saved = yaml.safe_load(path.read_text()) or {}
        differs = {k: (saved.get(k), v) for k, v in spec.shared().items() if saved.get(k) != v
                   and not (k == "episodes" and v > saved.get(k, v))}  # a longer budget is fine
        if differs:
            lines = "; ".join(f"{k}: sweep has {old!r}, asked {new!r}" for k, (old, new) in differs.items())
            raise SweepError(f"sweep {folder} was started with other settings ({lines}); "
                             "use the same ones to resume it, or another --name")
        axes = {k: sorted(set(saved.get(k, [])) | set(getattr(spec, k)))
                for k in ("algos", "rewards", "penetrations", "seeds")}
        saved["episodes"] = spec.episodes
        path.write_text(yaml.safe_dump({**saved, **axes}, sort_keys=False))
        return
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(dataclasses.asdict(spec), sort_keys=False))


def cell_dir(folder: Path, cell: Cell) -> Path:
    return folder / "runs" / cell.name


def cell_status(folder: Path, spec: SweepSpec, cell: Cell) -> tuple[str, int]:
    """("done" | "partial" | "new", episodes trained so far)."""
    run = cell_dir(folder, cell)
    if is_done(run, spec):
        return "done", spec.episodes
    if (run / "config.yaml").exists():
        return "partial", trained_episodes(run)
    return "new", 0


def is_done(run: Path, spec: SweepSpec) -> bool:
    """Trained for the sweep's budget and evaluated (a longer budget makes a cell partial)."""
    path = run / DONE_FILE
    return path.exists() and int(json.loads(path.read_text())["episodes"]) >= spec.episodes


def trained_episodes(run: Path) -> int:
    """Episodes in the run's ``progress.csv`` (its last line), 0 when there is none."""
    path = run / "progress.csv"
    if not path.exists():
        return 0
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        fh.seek(max(0, fh.tell() - 4096))
        last = fh.read().decode(errors="replace").strip().splitlines()[-1]
    head = last.split(",", 1)[0]
    return int(head) if head.isdigit() else 0


def prepare_run_folder(folder: Path, run: Path) -> None:
    """Make ``run`` either resumable (a config and a checkpoint) or absent. A folder left by
    a crash before its first checkpoint cannot be resumed: a folder holding only the lock and
    the command log is cleared (nothing was trained), any other is moved to
    ``<sweep>/abandoned/`` (kept, out of the report's way), and the cell starts anew."""
    if not run.exists():
        return
    leftovers = {p.name for p in run.iterdir()}
    if (run / "config.yaml").exists() and any((run / "checkpoints").glob("ep_*.safetensors")):
        return
    if leftovers <= {".lock", "command.txt"}:
        for name in leftovers:
            (run / name).unlink()
        run.rmdir()
        return
    target = folder / "abandoned" / f"{run.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    target.parent.mkdir(parents=True, exist_ok=True)
    run.rename(target)
    print(f"{run} had no checkpoint to resume from: moved to {target}", file=sys.stderr)


def train_command(spec: SweepSpec, cell: Cell, run: Path) -> list[str]:
    base = [sys.executable, str(REPO_ROOT / "train.py"), "--no-progress"]
    if (run / "config.yaml").exists():
        return [*base, "--resume", str(run), "--episodes", str(spec.episodes)]
    sets = [arg for item in spec.sets for arg in ("--set", item)]
    return [*base, "--algo", cell.algo, "--reward", cell.reward, "--penetration", f"{cell.penetration:g}",
            "--seed", str(cell.seed), "--episodes", str(spec.episodes), "--n-envs", str(spec.n_envs),
            "--profile", spec.profile, "--run-dir", str(run.parent), "--run-name", run.name, *sets]


def evaluate_command(spec: SweepSpec, run: Path) -> list[str]:
    return [sys.executable, str(REPO_ROOT / "evaluate.py"), str(run), "--trials", str(spec.eval_trials),
            "--episodes", str(spec.eval_episodes), "--no-reference", "--no-progress"]


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the process that started it dies (a lost node,
    a killed Ray worker), so no training outlives its trial; train.py saves a checkpoint on
    SIGTERM."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


class LoggedProcess:
    """A subprocess whose output is appended to a log file."""

    def __init__(self, cmd: list[str], log: Path) -> None:
        log.parent.mkdir(parents=True, exist_ok=True)
        self.log = open(log, "a")  # noqa: SIM115 - closed in stop()/wait()
        self.log.write(f"\n$ {' '.join(cmd)}\n")
        self.log.flush()
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, cwd=REPO_ROOT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                     preexec_fn=_die_with_parent if sys.platform == "linux" else None)

    def wait(self, timeout: float) -> int | None:
        """The exit code, or None while it runs after ``timeout`` seconds."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self.log.close()
        return code

    def stop(self, grace_s: float = 120.0) -> None:
        """SIGTERM (train.py writes a checkpoint), SIGKILL after ``grace_s``."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def progress_metrics(run: Path) -> dict[str, float]:
    """Episodes so far, and the success rate and team return of the last episodes."""
    path = run / "progress.csv"
    if not path.exists():
        return {"episodes": 0}
    with open(path) as fh:
        rows = list(csv.DictReader(fh))[-PROGRESS_WINDOW:]
    if not rows:
        return {"episodes": 0}

    def mean(key: str) -> float:
        values = [float(r[key]) for r in rows if r.get(key) not in (None, "", "nan")]
        return sum(values) / len(values) if values else float("nan")

    return {"episodes": int(rows[-1]["episode"]), "success_rate": mean("success_rate"),
            "team_return": mean("team_return")}


def cell_trainable():
    """The Tune trainable of one cell: train (or go on), evaluate, mark done. A class, not a
    function, so that Tune's ``cleanup`` on a stop (Ctrl-C) can let the training subprocess
    write its checkpoint: Ray kills a worker's children when the worker exits."""
    from ray import tune

    class CellTrainable(tune.Trainable):
        def setup(self, config: dict[str, Any]) -> None:
            self.folder = Path(config["folder"])
            self.spec = SweepSpec(**config["spec"])
            self.cell = Cell(**config["cell"])
            if not (self.folder / SPEC_FILE).exists():
                raise RuntimeError(f"{self.folder} is not visible on node {socket.gethostname()}: on a "
                                   "cluster the sweep folder must be on a filesystem every node mounts "
                                   "at the same path")
            self.run = cell_dir(self.folder, self.cell)
            self.log_path = self.folder / "logs" / f"{self.cell.name}.log"
            self.child: LoggedProcess | None = None
            self.phase = "done" if is_done(self.run, self.spec) else "train"

        def _start(self, cmd: list[str]) -> None:
            import ray

            self.child = LoggedProcess(cmd, self.log_path)
            self.child.log.write(f"# on host {socket.gethostname()}, Ray node "
                                 f"{ray.get_runtime_context().get_node_id()}\n")
            self.child.log.flush()

        def step(self) -> dict[str, Any]:
            if self.phase == "done":
                return {**json.loads((self.run / DONE_FILE).read_text())["metrics"], "done": True}
            if self.child is None:
                if self.phase == "train":
                    prepare_run_folder(self.folder, self.run)
                    self._start(train_command(self.spec, self.cell, self.run))
                else:
                    self._start(evaluate_command(self.spec, self.run))
            code = self.child.wait(POLL_S)
            if code is None:
                return {**progress_metrics(self.run), "phase": self.phase}
            self.child = None
            if code != 0:
                script = "train.py" if self.phase == "train" else "evaluate.py"
                raise RuntimeError(f"{script} exited with {code} for {self.cell.name}; see {self.log_path}")
            if self.phase == "train":
                self.phase = "evaluate"
                return {**progress_metrics(self.run), "phase": "train"}
            self.phase = "done"
            return {**finish_cell(self.spec, self.run), "done": True}

        # The cell's state lives in its run folder (checkpoints, cell_done.json), not in Tune:
        # a retried trial reads it back in setup().
        def save_checkpoint(self, checkpoint_dir: str) -> dict[str, Any]:  # noqa: ARG002
            return {}

        def load_checkpoint(self, checkpoint: Any) -> None:
            pass

        def cleanup(self) -> None:
            if self.child is not None:
                self.child.stop()

    return CellTrainable


def finish_cell(spec: SweepSpec, run: Path) -> dict[str, float]:
    """Write ``cell_done.json`` (atomically) from the run's evaluation; its metrics."""
    with open(run / "eval" / "metrics.csv") as fh:
        row = next(csv.DictReader(fh))
    metrics = {"episodes": trained_episodes(run),
               **{k: float(row[f"{k}_mean"] or "nan") for k in ("success_rate", "avg_speed", "min_gap",
                                                      "lc_freq", "collisions_per_cav")},
               "eval_return": float(row["return_mean"])}
    done = {"episodes": metrics["episodes"], "eval_trials": spec.eval_trials,
            "eval_episodes": spec.eval_episodes, "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
            "metrics": metrics}
    tmp = run / f"{DONE_FILE}.tmp"
    tmp.write_text(json.dumps(done, indent=1))
    tmp.replace(run / DONE_FILE)
    return metrics


def record_failures(folder: Path, failures: list[tuple[str, str]]) -> None:
    path = folder / "failures.csv"
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(["time", "cell", "error", "log"])
        for name, error in failures:
            writer.writerow([time.strftime("%Y-%m-%d %H:%M:%S"), name, error.strip().splitlines()[-1][:500],
                             str(folder / "logs" / f"{name}.log")])


class SweepProgress:
    """Episodes trained over the whole sweep, with rate and ETA (a Tune callback)."""

    def __init__(self, total: int, already: dict[str, int], cells_total: int, cells_done: int,
                 show: bool = True) -> None:
        from ray import tune
        from tqdm import tqdm

        class _Callback(tune.Callback):
            def on_trial_result(cb, iteration, trials, trial, result):  # noqa: N805, ARG002
                self.update(trial.config["cell"], result)

            def on_trial_complete(cb, iteration, trials, trial):  # noqa: N805, ARG002
                self.finished(ok=True)

            def on_trial_error(cb, iteration, trials, trial):  # noqa: N805, ARG002
                self.finished(ok=False)

        self.callback = _Callback()
        self.episodes = dict(already)
        self.cells_done, self.cells_total, self.failed = cells_done, cells_total, 0
        self.bar = tqdm(total=total, initial=sum(already.values()), unit="ep", desc="sweep",
                        smoothing=0.05, dynamic_ncols=True, disable=not show)
        self._postfix()

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"cells {self.cells_done}/{self.cells_total} done, {self.failed} failed")

    def update(self, cell: dict[str, Any], result: dict[str, Any]) -> None:
        name = Cell(**cell).name
        episodes = int(result.get("episodes", 0) or 0)
        self.bar.update(max(0, episodes - self.episodes.get(name, 0)))
        self.episodes[name] = max(episodes, self.episodes.get(name, 0))

    def finished(self, ok: bool) -> None:
        if ok:
            self.cells_done += 1
        else:
            self.failed += 1
        self._postfix()

    def close(self) -> None:
        self.bar.close()


def run_sweep(spec: SweepSpec, folder: Path, cells: list[Cell], cpus_per_run: float,
              address: str | None = None, num_cpus: int | None = None,
              max_concurrent: int | None = None, max_retries: int = 2,
              show_progress: bool = True) -> tuple[list[str], list[tuple[str, str]]]:
    """Run ``cells`` as Tune trials; (cells finished, (cell, error) of those that failed)."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's plain reporter: verbose=0 is quiet
    import ray
    from ray import tune

    if address is None:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    else:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    try:
        check_fits(cpus_per_run, node_cpus())
        status = {c.name: cell_status(folder, spec, c) for c in spec.cells()}
        progress = SweepProgress(len(status) * spec.episodes, {k: v[1] for k, v in status.items()},
                                 len(status), sum(v[0] == "done" for v in status.values()), show_progress)
        trainable = tune.with_resources(cell_trainable(), {"cpu": cpus_per_run})
        tuner = tune.Tuner(
            trainable,
            param_space={"folder": str(folder), "spec": dataclasses.asdict(spec),
                         "cell": tune.grid_search([dataclasses.asdict(c) for c in cells
                                                   if status[c.name][0] != "done"])},
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent,
                                        trial_name_creator=lambda t: Cell(**t.config["cell"]).name,
                                        trial_dirname_creator=lambda t: Cell(**t.config["cell"]).name),
            run_config=tune.RunConfig(name=time.strftime("%Y%m%d-%H%M%S"), storage_path=str(folder / "ray"),
                                      failure_config=tune.FailureConfig(max_failures=max_retries),
                                      callbacks=[progress.callback], verbose=0),
        )
        try:
            results = tuner.fit()
        finally:
            progress.close()
    finally:
        ray.shutdown()
    finished = [c.name for c in cells if cell_status(folder, spec, c)[0] == "done"]
    failures = [(Cell(**r.config["cell"]).name, str(r.error)) for r in results if r.error is not None]
    return finished, failures


def node_cpus() -> float:
    """CPUs of the largest alive node of the connected Ray cluster."""
    import ray

    return max((n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)


def check_fits(cpus_per_run: float, largest_node: float) -> None:
    if cpus_per_run > largest_node:
        raise SweepError(f"a run asks for {cpus_per_run:g} CPUs but the largest Ray node has "
                         f"{largest_node:g}: it would never start. Lower --n-envs or --cpus-per-run")
