"""Where a training run's wall time goes, per algorithm and setting: ``train_timeline.py`` run
for each, one line per run.

    python benchmarks/breakdown.py [--algos mappo ippo madqn qmix] [--episodes 60]
        [--settings p0.5 p0.25 p1.0 gr] [--out FILE]

A setting is ``pX`` (DR at penetration X) or ``gr`` (GR at 50 %: from scratch, the first
episodes of a GR run). Each run is a fresh ``train.py`` (evaluation off) in its own process.
Lines ``algo=<a> penetration=<p> reward=<r> env_steps_per_s=<n> own_step_share=<s> wait_share=<s>
act_share=<s> update_share=<s> rest_share=<s> learner_busy_share=<s>``: the shares of the
learner's wall time in stepping its own env copy, waiting for the workers' copies, acting,
updating, and its own bookkeeping (``train_timeline.summary_line``); ``--out`` also writes them,
after the command, for ``benchmarks/tables.py``.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def setting_args(setting: str) -> list[str]:
    if setting == "gr":
        return ["--reward", "gr", "--penetration", "0.5"]
    if setting.startswith("p"):
        return ["--reward", "dr", "--penetration", setting[1:]]
    raise SystemExit(f"unknown setting {setting!r}: pX (a penetration) or gr")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["mappo", "ippo", "madqn", "qmix"])
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--settings", nargs="+", default=["p0.5", "p0.25", "p1.0", "gr"])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    lines = []
    for setting in args.settings:
        for algo in args.algos:
            timeline_algo, extra = ("mappo", ["--algo", "ippo"]) if algo == "ippo" else (algo, [])
            cmd = [sys.executable, str(ROOT / "benchmarks" / "train_timeline.py"), "--algo", timeline_algo,
                   "--episodes", str(args.episodes), "--", *extra, *setting_args(setting)]
            out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout
            line = out.strip().splitlines()[-1].replace(f"algo={timeline_algo}", f"algo={algo}", 1)
            lines.append(line)
            print(line, flush=True)
    if args.out is not None:
        args.out.write_text(f"# command: python {shlex.join(['benchmarks/breakdown.py', *sys.argv[1:]])}\n"
                            + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
