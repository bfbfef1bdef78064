"""The Tune side: a cell as a trainable, the sweep's progress bar, the run itself."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from ..common.safe_files import write_inside
from .cells import (
    DONE_FILE,
    SEARCH_VALUES,
    SPEC_FILE,
    Cell,
    SweepError,
    SweepSpec,
    cell_dir,
    cell_status,
    evaluate_command,
    finish_cell,
    is_done,
    prepare_run_folder,
    progress_metrics,
    train_command,
)
from .process import LoggedProcess

POLL_S = 10.0  # seconds between progress reports of a running cell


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
            self.cpus_per_run = float(config["cpus_per_run"])
            self.workdir = Path(config["workdir"])
            if not (self.folder / SPEC_FILE).exists():
                raise RuntimeError(f"{self.folder} is not visible on node {socket.gethostname()}: on a "
                                   "cluster the sweep folder must be on a filesystem every node mounts "
                                   "at the same path")
            self.space = config.get("space")  # a search trial's sampled values (sweep.search)
            self.run = cell_dir(self.folder, self.cell)
            if self.space is not None:
                values = {k: v.item() if hasattr(v, "item") else v for k, v in self.space.items()}
                self.space = values
                self.spec = dataclasses.replace(self.spec, sets=[*self.spec.sets,
                                                                 *[f"{k}={v!r}" for k, v in values.items()]])
                self.run = self.run.with_name(f"{self.cell.name}_{self.trial_id}")
            self.log_path = self.folder / "logs" / f"{self.run.name}.log"
            self.child: LoggedProcess | None = None
            self.phase = "done" if is_done(self.run, self.spec) else "train"
            self.started = time.monotonic()  # the running phase's start

        def _start(self, cmd: list[str]) -> None:
            import ray

            self.started = time.monotonic()
            self.child = LoggedProcess(cmd, self.log_path, cwd=self.workdir)
            self.child.log.write(f"# on host {socket.gethostname()}, Ray node "
                                 f"{ray.get_runtime_context().get_node_id()}\n")
            self.child.log.flush()

        def step(self) -> dict[str, Any]:
            if self.phase == "done":
                return {**json.loads((self.run / DONE_FILE).read_text())["metrics"], "done": True}
            if self.child is None:
                if self.phase == "train":
                    prepare_run_folder(self.folder, self.run)
                    self._start(train_command(self.spec, self.cell, self.run, self.cpus_per_run))
                else:
                    self._start(evaluate_command(self.spec, self.run))
            assert self.child is not None  # started above, or still running from before
            code = self.child.wait(POLL_S)
            if code is None:  # a searcher reads the objective from every result: NaN until known
                return {"success_rate": float("nan"), **progress_metrics(self.run), "phase": self.phase}
            self.child = None
            if code != 0:
                script = "train.py" if self.phase == "train" else "evaluate.py"
                raise RuntimeError(f"{script} exited with {code} for {self.cell.name}; see {self.log_path}")
            if self.phase == "train":
                self.phase = "evaluate"
                if self.space is not None:
                    write_inside(self.run, SEARCH_VALUES, json.dumps(self.space))
                return {"success_rate": float("nan"), **progress_metrics(self.run), "phase": "train"}
            self.phase = "done"
            return {**finish_cell(self.spec, self.run, time.monotonic() - self.started), "done": True}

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


class SweepProgress:
    """Episodes trained over the whole sweep, with rate and ETA (a Tune callback)."""

    def __init__(self, total: int, already: dict[str, int], cells_total: int, cells_done: int,
                 show: bool = True) -> None:
        from ray import tune
        from tqdm import tqdm

        class _Callback(tune.Callback):
            def on_trial_result(cb, iteration, trials, trial, result):  # noqa: N805, ARG002
                # a search's trials share one cell: each is its own run
                key = trial.trial_id if "space" in trial.config else Cell(**trial.config["cell"]).name
                self.update(key, result)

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

    def update(self, name: str, result: dict[str, Any]) -> None:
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
              show_progress: bool = True, search: tuple[list, int] | None = None,
              ) -> tuple[list[str], list[tuple[str, str]]]:
    """Run ``cells`` as Tune trials; (cells finished, (cell, error) of those that failed).
    ``search``: (dimensions, trials) of an Optuna search over the one cell of ``spec``
    (``sweep.search``) instead of the grid."""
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
        shared = {"folder": str(folder), "spec": dataclasses.asdict(spec), "cpus_per_run": cpus_per_run,
                  # the sweep's own folder: a user's reward imports from there, as in train.py
                  "workdir": str(Path.cwd())}
        if search is None:
            progress = SweepProgress(len(status) * spec.episodes, {k: v[1] for k, v in status.items()},
                                     len(status), sum(v[0] == "done" for v in status.values()), show_progress)
            param_space = {**shared, "cell": tune.grid_search([dataclasses.asdict(c) for c in cells
                                                               if status[c.name][0] != "done"])}
            searcher, samples = None, 1
        else:
            import optuna
            from ray.tune.search.optuna import OptunaSearch

            optuna.logging.set_verbosity(optuna.logging.WARNING)  # its per-study info lines

            from .search import OBJECTIVE

            dims, samples = search
            progress = SweepProgress(samples * spec.episodes, {}, samples, 0, show_progress)
            param_space = {**shared, "cell": dataclasses.asdict(cells[0]),
                           "space": {d.key: d.tune_domain() for d in dims}}
            searcher = OptunaSearch(metric=OBJECTIVE, mode="max", seed=cells[0].seed)

        def trial_name(trial) -> str:
            name = Cell(**trial.config["cell"]).name
            return f"{name}_{trial.trial_id}" if search is not None else name

        trainable = tune.with_resources(cell_trainable(), {"cpu": cpus_per_run})
        tuner = tune.Tuner(
            trainable,
            param_space=param_space,
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent, search_alg=searcher,
                                        num_samples=samples, trial_name_creator=trial_name,
                                        trial_dirname_creator=trial_name),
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
    failures = [(Cell(**(r.config or {})["cell"]).name, str(r.error))
                for r in (results[i] for i in range(len(results))) if r.error is not None]
    return finished, failures


def node_cpus() -> float:
    """CPUs of the largest alive node of the connected Ray cluster."""
    import ray

    return max((n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)


def check_fits(cpus_per_run: float, largest_node: float) -> None:
    if cpus_per_run > largest_node:
        raise SweepError(f"a run asks for {cpus_per_run:g} CPUs but the largest Ray node has "
                         f"{largest_node:g}: it would never start. Lower --n-envs or --cpus-per-run")
