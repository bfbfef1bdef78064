"""A small grid through sweep.py (Ray packs runs onto the cores) against the same runs one
after another through train.py and evaluate.py, in one command; and Ray's start-up cost.

    python benchmarks/sweep_overhead.py [--episodes 60] [--seeds 0 1] [--cpus-per-run 1]

The grid: MAPPO x {DR, GR} x penetration 0.5 x --seeds, --n-envs 1 per run, evaluation
1 x --eval-episodes. Last line:
``sequential_s=<n> sweep_s=<n> speedup=<n> ray_start_s=<n>``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def timed(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def ray_start_seconds(cpus: int) -> float:
    code = (f"import time; t = time.perf_counter(); import ray; ray.init(num_cpus={cpus}, "
            "include_dashboard=False); ray.shutdown(); print(time.perf_counter() - t)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--cpus-per-run", type=float, default=1.0)
    p.add_argument("--num-cpus", type=int, default=2)
    args = p.parse_args()
    rewards = ["dr", "gr"]
    cells = [(r, s) for r in rewards for s in args.seeds]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sequential = 0.0
        for reward, seed in cells:
            name = f"mappo_{reward}_s{seed}"
            sequential += timed([sys.executable, "train.py", "--algo", "mappo", "--reward", reward,
                                 "--seed", str(seed), "--episodes", str(args.episodes), "--n-envs", "1",
                                 "--run-dir", str(tmp / "seq"), "--run-name", name, "--no-progress"])
            sequential += timed([sys.executable, "evaluate.py", str(tmp / "seq" / name), "--trials", "1",
                                 "--episodes", str(args.eval_episodes), "--no-reference", "--no-progress"])
        sweep = timed([sys.executable, "sweep.py", "--algos", "mappo", "--rewards", *rewards,
                       "--penetrations", "0.5", "--seeds", *map(str, args.seeds),
                       "--episodes", str(args.episodes), "--eval-trials", "1",
                       "--eval-episodes", str(args.eval_episodes), "--n-envs", "1",
                       "--cpus-per-run", str(args.cpus_per_run), "--num-cpus", str(args.num_cpus),
                       "--sweep-dir", str(tmp), "--name", "bench", "--no-progress"])
        done = len(list((tmp / "bench" / "runs").glob("*/cell_done.json")))
        assert done == len(cells), f"the sweep finished {done} of {len(cells)} cells"
    ray_start = ray_start_seconds(args.num_cpus)
    print(f"{len(cells)} runs of {args.episodes} episodes + evaluation 1 x {args.eval_episodes}, "
          f"--n-envs 1, {args.cpus_per_run:g} CPUs per run on {args.num_cpus} CPUs")
    print(f"one after another (train.py + evaluate.py): {sequential:.1f} s")
    print(f"sweep.py on a local Ray:                     {sweep:.1f} s")
    print(f"Ray start and shutdown alone:                {ray_start:.1f} s")
    print(f"sequential_s={sequential:.1f} sweep_s={sweep:.1f} speedup={sequential / sweep:.2f} "
          f"ray_start_s={ray_start:.1f}")


if __name__ == "__main__":
    main()
