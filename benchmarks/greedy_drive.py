"""Shared by the greedy-policy probes (``greedy_gap.py``, ``q_margins.py``): open a run's model
on one env copy in this process, and drive it until enough episodes have ended."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb3_diffrew.evaluation import open_model as open_run_model  # noqa: E402
from sb3_diffrew.run import RunConfig, load_config, validate_loaded  # noqa: E402

TARGET = {0: (3, 3), 1: (1, 2), 2: (0, 0)}  # goal one-hot index (left, straight, right) -> lanes


def open_model(run: Path, model_name: str):
    """(config, VecEnv, model) for ``best``, ``final`` or a checkpoint's name (``ep_0000756``)."""
    cfg = load_config(run)
    validate_loaded(cfg, run)  # as evaluate.py checks a run before driving it
    folder = run / "checkpoints" if model_name.startswith("ep_") else run
    path = folder / f"{model_name}.safetensors"
    if not path.is_file():
        saved = sorted(p.stem for p in (run / "checkpoints").glob("ep_*.safetensors"))
        raise SystemExit(f"{run}: no model {model_name!r}: allowed are best, final and {saved}")
    venv, model = open_run_model(cfg, path)
    return cfg, venv, model


def drive(venv, episodes: int, seed: int, decide: Callable[[np.ndarray], np.ndarray],
          rows: dict[str, list]) -> dict[str, np.ndarray]:
    """Step ``decide(obs) -> actions`` until ``episodes`` episodes ended, then close the VecEnv;
    returns ``rows`` (what ``decide`` recorded, a list per name) as float arrays."""
    venv.seed(seed)
    obs = venv.reset()
    done_episodes = 0
    try:
        while done_episodes < episodes:
            obs, _, _, infos = venv.step(decide(obs))
            done_episodes += sum("episode_metrics" in info for info in infos)
    finally:
        venv.close()
    return {k: np.asarray(v, dtype=float) for k, v in rows.items()}


def seat_lane(cfg: RunConfig, obs_row: np.ndarray) -> tuple[int, tuple[int, int]]:
    """A seat's lane and its target lanes, read from its observation."""
    lane = int(round(obs_row[1] * (cfg.scenario.n_lanes - 1)))
    return lane, TARGET[int(np.argmax(obs_row[4:7]))]


def probe_runs(description: str, measure: Callable[..., dict[str, np.ndarray]]
               ) -> Iterator[tuple[Path, argparse.Namespace, dict[str, np.ndarray]]]:
    """The probes' command line (runs, episodes, seed, model): (run, arguments,
    ``measure(run, episodes, seed, model)``) for each run given."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--model", default="best",
                        help="best, final or a checkpoint's name (ep_0000756)")
    args = parser.parse_args()
    th.set_num_threads(1)
    for run in args.runs:
        yield run, args, measure(run, args.episodes, args.seed, args.model)
