"""A sweep's cells on disk: the spec, each cell's run folder and status, its commands."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..algos import entry
from ..common.safe_files import load_yaml_file, write_inside
from ..rewards import check_reward_origin, reward_label
from ..run import check_no_symlinks, load_config, own_eval_dir, protocol_dir

SPEC_FILE = "sweep.yaml"
DONE_FILE = "cell_done.json"
SEARCH_VALUES = "search_values.json"  # a search trial's sampled --set values (sweep.search)
PROGRESS_WINDOW = 100  # episodes in the running success rate and return reported to Tune


@dataclass(frozen=True)
class Cell:
    algo: str
    reward: str
    penetration: float
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algo}_{reward_label(self.reward)}_p{self.penetration:g}_s{self.seed}"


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
        """Seed by seed: a sweep that stops early has covered the grid at one seed before it adds
        replicates."""
        return [Cell(a, r, float(p), int(s)) for s in self.seeds for a in self.algos
                for r in self.rewards for p in self.penetrations]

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
    check_no_symlinks(folder)  # sweep.yaml, logs, runs and their files are written in there
    if path.exists():
        try:
            saved = load_yaml_file(path) or {}
        except ValueError as err:
            raise SweepError(f"{path} is damaged ({str(err).splitlines()[0]}): repair it, or move the "
                             "sweep folder away and start again") from None
        if not isinstance(saved, dict) or not all(isinstance(saved.get(k, []), list)
                                                  for k in ("algos", "rewards", "penetrations", "seeds")):
            raise SweepError(f"{path} is not a sweep spec (a mapping with the axes as lists): repair it, "
                             "or move the sweep folder away and start again")
        differs = {k: (saved.get(k), v) for k, v in spec.shared().items() if saved.get(k) != v
                   and not (k == "episodes" and v > saved.get(k, v))}  # a longer budget is fine
        if differs:
            lines = "; ".join(f"{k}: sweep has {old!r}, asked {new!r}" for k, (old, new) in differs.items())
            raise SweepError(f"sweep {folder} was started with other settings ({lines}); "
                             "use the same ones to resume it, or another --name")
        for reward in saved.get("rewards", []):  # a reward the folder brought: never imported from it
            try:
                check_reward_origin(reward, folder)
            except ValueError as err:
                raise SweepError(str(err)) from None
        axes = {k: sorted(set(saved.get(k, [])) | set(getattr(spec, k)))
                for k in ("algos", "rewards", "penetrations", "seeds")}
        saved["episodes"] = spec.episodes
        write_inside(folder, SPEC_FILE, yaml.safe_dump({**saved, **axes}, sort_keys=False))
        return
    folder.mkdir(parents=True, exist_ok=True)
    write_inside(folder, SPEC_FILE, yaml.safe_dump(dataclasses.asdict(spec), sort_keys=False))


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
    if not path.exists():
        return False
    try:
        return int(json.loads(path.read_text())["episodes"]) >= spec.episodes
    except (ValueError, KeyError, TypeError):  # damaged: the cell is evaluated again
        return False


def trained_episodes(run: Path) -> int:
    """Episodes in the run's ``progress.csv`` (its last line), 0 when there is none."""
    path = run / "progress.csv"
    if not path.exists():
        return 0
    with open(path, "rb") as fh:
        fh.seek(0, os.SEEK_END)
        fh.seek(max(0, fh.tell() - 4096))
        lines = fh.read().decode(errors="replace").strip().splitlines()
    if not lines:
        return 0
    last = lines[-1]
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


def update_threads(cpus_per_run: float) -> int:
    """QMIX's torch threads during its updates in a run that reserves ``cpus_per_run`` CPUs:
    its env copies wait out the updates, so they may use the reservation, up to train.py's 2."""
    return max(1, min(2, int(cpus_per_run)))


def train_command(spec: SweepSpec, cell: Cell, run: Path, cpus_per_run: float = 1.0) -> list[str]:
    # the package's modules, not a clone's files: a sweep runs from an installed package too
    base = [sys.executable, "-m", "sb3_diffrew.cli.train", "--no-progress"]
    if entry(cell.algo).update_threads is not None:  # never more threads than the run reserved CPUs
        base += ["--update-threads", str(update_threads(cpus_per_run))]
    algo = entry(cell.algo)
    if algo.replay_bytes is not None and not algo.replay_in_checkpoints:
        base.append("--save-replay")  # sweep.keep carries an interrupted cell only with its buffer
    if (run / "config.yaml").exists():
        return [*base, "--resume", str(run), "--episodes", str(spec.episodes)]
    sets = [arg for item in spec.sets for arg in ("--set", item)]
    return [*base, "--algo", cell.algo, "--reward", cell.reward, "--penetration", f"{cell.penetration:g}",
            "--seed", str(cell.seed), "--episodes", str(spec.episodes), "--n-envs", str(spec.n_envs),
            "--profile", spec.profile, "--run-dir", str(run.parent), "--run-name", run.name, *sets]


def evaluate_command(spec: SweepSpec, run: Path) -> list[str]:
    return [sys.executable, "-m", "sb3_diffrew.cli.evaluate", str(run), "--trials", str(spec.eval_trials),
            "--episodes", str(spec.eval_episodes), "--no-reference", "--no-progress"]


# Longer than this between two logged episodes is a stopped process (SIGSTOP, a suspended
# machine), not training: an episode takes about a second, a training-time evaluation seconds.
STOP_GAP_S = 300.0


def training_seconds(run: Path) -> float | None:
    """Seconds the run trained for, from its ``progress.csv`` (each session's ``time_s`` starts
    at 0, so a resumed run's sessions are added; a gap over ``STOP_GAP_S`` between two episodes
    is a stop and does not count); None without one."""
    path = run / "progress.csv"
    if not path.exists():
        return None
    total = last = 0.0
    try:
        with open(path, errors="replace") as fh:
            for row in csv.DictReader(fh):
                now = float(row["time_s"])
                if now < last:  # a resumed session started its clock again
                    total += last
                elif now - last > STOP_GAP_S and last > 0:
                    total -= now - last
                last = now
    except (ValueError, KeyError, TypeError, csv.Error):
        return None
    return total + last


def progress_metrics(run: Path) -> dict[str, float]:
    """Episodes so far, and the success rate and team return of the last episodes."""
    path = run / "progress.csv"
    if not path.exists():
        return {"episodes": 0}
    try:
        with open(path, errors="replace") as fh:
            rows = list(csv.DictReader(fh))[-PROGRESS_WINDOW:]
        if not rows:
            return {"episodes": 0}

        def mean(key: str) -> float:
            values = [float(r[key]) for r in rows if r.get(key) not in (None, "", "nan")]
            return sum(values) / len(values) if values else float("nan")

        return {"episodes": int(rows[-1]["episode"]), "success_rate": mean("success_rate"),
                "team_return": mean("team_return")}
    except (ValueError, KeyError, TypeError, csv.Error):  # damaged: progress is unknown, not fatal
        return {"episodes": trained_episodes(run)}


def finish_cell(spec: SweepSpec, run: Path, evaluate_s: float | None = None) -> dict[str, float]:
    """Write ``cell_done.json`` (atomically) from the run's evaluation, with the seconds the
    cell took to train and evaluate (its cost, for ``sweep.py --dry-run``); its metrics."""
    # the tables of the sweep's protocol (evaluate.py's seed 1000), wherever another protocol's are
    folder = protocol_dir(own_eval_dir(run, load_config(run)), spec.eval_trials, spec.eval_episodes, 1000)
    with open(folder / "metrics.csv") as fh:
        row = next(csv.DictReader(fh))  # the first: the best model at the cell's own setting
    metrics = {"episodes": trained_episodes(run),
               **{k: float(row[f"{k}_mean"] or "nan") for k in ("success_rate", "avg_speed", "min_gap",
                                                      "lc_freq", "collisions_per_cav")},
               "eval_return": float(row["return_mean"])}
    done = {"episodes": metrics["episodes"], "eval_trials": spec.eval_trials,
            "eval_episodes": spec.eval_episodes, "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
            "train_s": training_seconds(run), "evaluate_s": evaluate_s, "metrics": metrics}
    write_inside(run, DONE_FILE, json.dumps(done, indent=1))
    return metrics


def cell_seconds(run: Path) -> tuple[float | None, float | None]:
    """(training, evaluation) seconds of a finished cell, from its ``cell_done.json`` (cells
    finished before it recorded them: training from ``progress.csv``, evaluation unknown)."""
    try:
        done = json.loads((run / DONE_FILE).read_text())
    except (OSError, ValueError):
        return training_seconds(run), None
    train = training_seconds(run)  # read again: a cell recorded before stops were left out
    if train is None and isinstance(done.get("train_s"), (int, float)):
        train = float(done["train_s"])
    evaluate = done.get("evaluate_s")
    return train, float(evaluate) if isinstance(evaluate, (int, float)) else None


@dataclass(frozen=True)
class CellCost:
    """What the finished cells of one algorithm at one penetration took, per cell (medians)."""
    algo: str
    penetration: float
    cells: int
    train_s_per_episode: float
    evaluate_s: float | None


def measured_costs(folder: Path, spec: SweepSpec) -> dict[tuple[str, float], CellCost]:
    """The finished cells' costs by (algorithm, penetration); rewards and seeds pooled."""
    samples: dict[tuple[str, float], list[tuple[float, float | None]]] = {}
    for cell in spec.cells():
        run = cell_dir(folder, cell)
        episodes = trained_episodes(run)
        if not is_done(run, spec) or episodes <= 0:
            continue
        train, evaluate = cell_seconds(run)
        if train is not None:
            samples.setdefault((cell.algo, cell.penetration), []).append((train / episodes, evaluate))
    costs = {}
    for key, rows in samples.items():
        evaluations = [e for _, e in rows if e is not None]
        costs[key] = CellCost(key[0], key[1], len(rows), statistics.median(r for r, _ in rows),
                              statistics.median(evaluations) if evaluations else None)
    return costs


def cell_minutes(costs: dict[tuple[str, float], CellCost], cell: Cell, episodes: int) -> float | None:
    """A cell's estimated minutes at ``episodes``: its algorithm's at its penetration, else at
    the nearest measured penetration; None where no cell of its algorithm finished."""
    same = [c for (algo, _), c in costs.items() if algo == cell.algo]
    if not same:
        return None
    cost = min(same, key=lambda c: abs(c.penetration - cell.penetration))
    return (cost.train_s_per_episode * episodes + (cost.evaluate_s or 0.0)) / 60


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
