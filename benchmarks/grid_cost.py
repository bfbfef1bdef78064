"""What the grid costs, measured on its finished cells, as a page block for docs/benchmarks.md.

    python benchmarks/grid_cost.py results/paper-grid [--cpus-per-run 1] [--cpus 2]
        [--out benchmarks/results/grid_cost.md]

Reads each finished cell's ``cell_done.json`` (its training and evaluation seconds) through the
same code as ``sweep.py --dry-run`` (``sb3_diffrew.cli.sweep.print_costs``) and writes its
table and totals: minutes per cell by algorithm and penetration, the hours the cells not yet
done take on this machine, and the whole grid at its budget and at the paper's 50,000
episodes, here and on one 64-core node.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb3_diffrew.cli.sweep import print_costs  # noqa: E402
from sb3_diffrew.common.safe_files import load_yaml_file  # noqa: E402
from sb3_diffrew.sweep import SweepSpec  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path, help="a sweep folder (with sweep.yaml)")
    p.add_argument("--cpus-per-run", type=float, default=1.0)
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the machine the cells ran on")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "grid_cost.md")
    args = p.parse_args()
    spec = SweepSpec(**load_yaml_file(args.sweep / "sweep.yaml"))
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        print_costs(spec, args.sweep.resolve(), args.cpus_per_run, int(args.cpus // args.cpus_per_run))
    command = "python benchmarks/grid_cost.py " + shlex.join(sys.argv[1:])
    args.out.write_text(f"`{command}`\n\n```\n{text.getvalue().rstrip()}\n```\n")
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
