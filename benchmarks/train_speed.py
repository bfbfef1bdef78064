"""Training throughput as a user waits for it: env steps per second of ``train.py`` itself,
against the env alone stepping random legal actions, in the same command.

    python benchmarks/train_speed.py [--algos ippo mappo madqn qmix] [--episodes 80] [-- extra train.py args]

For each algorithm, ``train.py`` runs in a subprocess with its defaults (greedy evaluation
off, so only training is timed); its ``progress.csv`` gives the seconds at which each episode
ended, and the rate is env steps (180 per episode of one copy) between the first and the last
logged episode over the seconds between them (start-up and SUMO warm-up excluded, and stated).
The env-alone rate comes from ``benchmarks/env_speed.py``'s loop, run right before and right
after each training run (their mean: one loop on a shared machine swings by 20 %; both are
printed). Last line per algorithm:
``algo=<a> train_env_steps_per_s=<n> env_only_steps_per_s=<n> ratio=<n>``.

``--vec-env supersuit`` also times each algorithm through SuperSuit's vector env (``train.py
--vec-env supersuit``, IPPO and MADQN) right after ours and prints
``algo=<a> supersuit_env_steps_per_s=<n> seats_over_supersuit=<n>``.

``--repeats N`` runs each N times, this code and the baseline in turn (which one first
alternating, so a drift in the machine's speed falls on both alike), and gives the medians and
the median, lowest and highest of the paired speedups.

``--baseline-ref REF`` also times that commit's ``train.py`` (a temporary git worktree,
the same Python environment; a commit from before the seats needs ``pip install
supersuit==3.11.0``) and prints the speedup; code from before ``time_s`` was logged is
timed by its own per-episode rate. ``--baseline-algo`` names the algorithm there when it
differs (before 0.2.0, ``mappo`` was today's ``ippo``).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.env_speed import env_loop  # noqa: E402
from envs.highway.config import HighwayConfig  # noqa: E402


def train_rate(algo: str, episodes: int, extra: list[str], run_dir: Path,
               root: Path = ROOT) -> tuple[float, float]:
    """(env steps/s between the first and last episode, seconds outside training)."""
    cmd = [sys.executable, str(root / "train.py"), "--algo", algo, "--episodes", str(episodes),
           "--eval-every", "0", "--no-progress", "--run-dir", str(run_dir), "--run-name", algo,
           *extra]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=root)
    wall = time.perf_counter() - start
    with open(run_dir / algo / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    first, last = rows[len(rows) // 10], rows[-1]  # skip the first tenth (QMIX fills its buffer)
    if "time_s" not in last:  # code before time_s was logged: its own per-episode rate
        rates = sorted(float(r["env_steps_per_s"]) for r in rows[len(rows) // 10:])
        return rates[len(rates) // 2], float("nan")
    steps = (int(last["episode"]) - int(first["episode"])) * HighwayConfig().episode_steps
    seconds = float(last["time_s"]) - float(first["time_s"])
    return steps / seconds, wall - float(last["time_s"])


def paired_rates(algo: str, args, extra: list[str], tmp: Path,
                 base_root: Path | None) -> tuple[list[float], list[float]]:
    """``args.repeats`` rates of this code and of the baseline, run in turn with which one goes
    first alternating, so a drift in the machine's speed falls on both alike."""
    rates: list[float] = []
    base_rates: list[float] = []
    for r in range(args.repeats):
        turns = [(rates, algo, ROOT)]
        if base_root is not None:
            turns.append((base_rates, args.baseline_algo or algo, base_root))
        for into, name, root in turns[:: 1 if r % 2 == 0 else -1]:
            folder = tmp / f"runs_{len(into)}_{root.name}"
            rate, startup = train_rate(name, args.episodes, extra, folder, root)
            into.append(rate)
            print(f"# {algo}: {'this' if root == ROOT else 'baseline'} {rate:.0f} env steps/s "
                  f"(start-up and teardown: imports, workers, SUMO warm-up, final save {startup:.1f} s)")
    return rates, base_rates


class _Results:
    """Result lines printed, and with ``--out`` also written after the command that made them."""

    def __init__(self, path: Path | None, argv: list[str]) -> None:
        self.path = path
        if path is not None:
            import shlex

            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(f"# command: python {shlex.join(['benchmarks/train_speed.py', *argv[1:]])}\n")

    def line(self, text: str) -> None:
        print(text, flush=True)
        if self.path is not None:
            with open(self.path, "a") as fh:
                fh.write(text + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["ippo", "mappo", "madqn", "qmix"])
    parser.add_argument("--episodes", type=int, default=80)
    parser.add_argument("--env-steps", type=int, default=10000, help="steps of the env-alone loop")
    parser.add_argument("--penetration", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=1,
                        help="runs of each (this code and the baseline in turn); the median is given")
    parser.add_argument("--baseline-ref", default=None, metavar="GIT_REF",
                        help="also time train.py of this commit (a temporary git worktree, same "
                             "Python environment) in the same command, and print the speedup")
    parser.add_argument("--out", type=Path, default=None,
                        help="also write the command and the result lines here (benchmarks/tables.py "
                             "turns benchmarks/results/*.txt into docs/benchmarks.md's tables)")
    parser.add_argument("--vec-env", choices=("seats", "supersuit"), default="seats",
                        help="supersuit: also time train.py --vec-env supersuit beside ours")
    parser.add_argument("--baseline-algo", default=None, metavar="NAME",
                        help="the algorithm's name in the baseline commit, if it differs (before "
                             "0.2.0, 'mappo' was today's 'ippo')")
    args, extra = parser.parse_known_args()
    out = _Results(args.out, sys.argv)
    extra = [a for a in extra if a != "--"] + ["--penetration", str(args.penetration)]
    cfg = HighwayConfig(penetration=args.penetration)
    with tempfile.TemporaryDirectory() as tmp:
        base_root = None
        if args.baseline_ref:
            base_root = Path(tmp) / "baseline"
            subprocess.run(["git", "worktree", "add", "--detach", str(base_root), args.baseline_ref],
                           check=True, cwd=ROOT, capture_output=True)
        try:
            for algo in args.algos:
                before = env_loop(cfg, args.env_steps, seed=0)
                rates, base_rates = paired_rates(algo, args, extra, Path(tmp), base_root)
                after = env_loop(cfg, args.env_steps, seed=0)
                env_only = (before + after) / 2
                train = statistics.median(rates)
                print(f"# {algo}: env alone {before:.0f} before and {after:.0f} after training")
                if base_root is not None:
                    ratios = [a / b for a, b in zip(rates, base_rates)]
                    base = statistics.median(base_rates)
                    spread = (f" speedup_min={min(ratios):.2f} speedup_max={max(ratios):.2f}"
                              if len(ratios) > 1 else "")
                    out.line(f"algo={algo} baseline={args.baseline_ref} baseline_env_steps_per_s={base:.0f} "
                             f"this_env_steps_per_s={train:.0f} "
                             f"speedup={statistics.median(ratios):.2f}{spread}")
                out.line(f"algo={algo} train_env_steps_per_s={train:.0f} "
                         f"env_only_steps_per_s={env_only:.0f} ratio={train / env_only:.3f}")
                if args.vec_env == "supersuit":
                    theirs, _ = train_rate(algo, args.episodes, [*extra, "--vec-env", "supersuit"],
                                           Path(tmp) / "supersuit_runs")
                    out.line(f"algo={algo} supersuit_env_steps_per_s={theirs:.0f} "
                             f"seats_over_supersuit={train / theirs:.2f}")
        finally:
            if base_root is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(base_root)], cwd=ROOT,
                               capture_output=True)


if __name__ == "__main__":
    main()
