"""Experiment trackers beside TensorBoard: Weights & Biases and MLflow (``train.py --track``).

Each finished episode's row (the one ``progress.csv`` gets: team return, reward components,
the paper's metrics, env steps per second) is logged with the episode as its step, and the
run's resolved configuration as the tracker's config or parameters. Both write offline into
files on this machine unless told otherwise, so nothing leaves it by default:

- ``wandb``: offline, into ``.wandb/`` beside the run folders (``runs/.wandb/wandb/offline-run-*``;
  ``wandb sync`` uploads one later); ``WANDB_MODE=online`` logs live.
- ``mlflow``: a file store in ``<run>/mlruns/`` (``mlflow ui --backend-store-uri <run>/mlruns``);
  ``MLFLOW_TRACKING_URI`` points it at a server.

Both are an extra of the package (``pip install 'sb3-diffrew[track]'``); a tracker never
changes what is learned.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

TRACKERS = ("wandb", "mlflow")
PROJECT = "sb3-diffrew"


def _numbers(row: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in row.items() if k != "episode"
            and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


def _flat(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{name}."))
        else:
            out[name] = value
    return out


class WandbTracker:
    def __init__(self, run_dir: Path, config: dict[str, Any]) -> None:
        import wandb

        # beside the run folders, not in one: wandb links latest-run in its folder, and a run
        # folder holds no links (docs/faults.md); no run may be named .wandb (a leading dot)
        folder = run_dir.parent / ".wandb"
        folder.mkdir(exist_ok=True)
        self.run = wandb.init(project=PROJECT, name=run_dir.name, id=run_dir.name.replace(".", "-"),
                              dir=str(folder), config=_flat(config), resume="allow",
                              mode=os.environ.get("WANDB_MODE", "offline"))  # type: ignore[arg-type]

    def log(self, row: dict[str, Any], episode: int) -> None:
        self.run.log(_numbers(row), step=episode)

    def close(self) -> None:
        self.run.finish()


class MlflowTracker:
    def __init__(self, run_dir: Path, config: dict[str, Any]) -> None:
        import mlflow

        self.mlflow = mlflow
        # MLflow 3.x keeps its file store (no database to install) behind this opt-in
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        local = (run_dir / "mlruns").resolve().as_uri()
        mlflow.set_tracking_uri(os.environ.get("MLFLOW_TRACKING_URI", local))
        mlflow.set_experiment(PROJECT)
        self.run = mlflow.start_run(run_name=run_dir.name)
        params = {k: str(v)[:500] for k, v in _flat(config).items()}  # MLflow caps a parameter's value
        mlflow.log_params(params)

    def log(self, row: dict[str, Any], episode: int) -> None:
        self.mlflow.log_metrics(_numbers(row), step=episode)

    def close(self) -> None:
        self.mlflow.end_run()


def check_tracker(name: str | None) -> None:
    """ValueError for an unknown tracker or one that is not installed, before anything runs."""
    if name is None:
        return
    if name not in TRACKERS:
        raise ValueError(f"--track {name!r} is unknown: allowed are {TRACKERS}")
    import importlib.util

    if importlib.util.find_spec(name) is None:
        raise ValueError(f"--track {name} needs {name}, an extra: pip install 'sb3-diffrew[track]' "
                         "(or pip install -e '.[track]' in a clone)")


def open_tracker(name: str | None, run_dir: Path, config: dict[str, Any]):
    """The tracker ``name`` for ``run_dir`` (None: none)."""
    if name is None:
        return None
    return {"wandb": WandbTracker, "mlflow": MlflowTracker}[name](Path(run_dir), config)
