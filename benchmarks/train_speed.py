"""Training throughput as a user waits for it: env steps per second of ``train.py`` itself,
against the env alone stepping random legal actions, in the same command.

    python benchmarks/train_speed.py [--algos mappo madqn qmix] [--episodes 80] [-- extra train.py args]

For each algorithm, ``train.py`` runs in a subprocess with its defaults (greedy evaluation
off, so only training is timed); its ``progress.csv`` gives the seconds at which each episode
ended, and the rate is env steps (180 per episode of one copy) between the first and the last
logged episode over the seconds between them (start-up and SUMO warm-up excluded, and stated).
The env-alone rate comes from ``benchmarks/env_speed.py``'s loop, run right before each
training run. Last line per algorithm:
``algo=<a> train_env_steps_per_s=<n> env_only_steps_per_s=<n> ratio=<n>``.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.env_speed import env_loop  # noqa: E402
from envs.highway.config import HighwayConfig  # noqa: E402


def train_rate(algo: str, episodes: int, extra: list[str], run_dir: Path) -> tuple[float, float]:
    """(env steps/s between the first and last episode, seconds before the first episode)."""
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", algo, "--episodes", str(episodes),
           "--eval-every", "0", "--checkpoint-every", "0", "--no-progress",
           "--run-dir", str(run_dir), "--run-name", algo, *extra]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - start
    with open(run_dir / algo / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    first, last = rows[len(rows) // 10], rows[-1]  # skip the first tenth (QMIX fills its buffer)
    steps = (int(last["episode"]) - int(first["episode"])) * HighwayConfig().episode_steps
    seconds = float(last["time_s"]) - float(first["time_s"])
    return steps / seconds, wall - float(last["time_s"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["mappo", "madqn", "qmix"])
    parser.add_argument("--episodes", type=int, default=80)
    parser.add_argument("--env-steps", type=int, default=10000, help="steps of the env-alone loop")
    parser.add_argument("--penetration", type=float, default=0.5)
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"] + ["--penetration", str(args.penetration)]
    cfg = HighwayConfig(penetration=args.penetration)
    with tempfile.TemporaryDirectory() as tmp:
        for algo in args.algos:
            env_only = env_loop(cfg, args.env_steps, seed=0)
            train, startup = train_rate(algo, args.episodes, extra, Path(tmp))
            print(f"# {algo}: start-up and teardown (imports, workers, SUMO warm-up, final save) "
                  f"{startup:.1f} s")
            print(f"algo={algo} train_env_steps_per_s={train:.0f} env_only_steps_per_s={env_only:.0f} "
                  f"ratio={train / env_only:.3f}", flush=True)


if __name__ == "__main__":
    main()
