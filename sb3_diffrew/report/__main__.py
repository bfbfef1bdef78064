"""python -m sb3_diffrew.report PATHS... [--out DIR] [--smooth EPISODES] [--threshold PCT]"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..run import check_no_symlinks
from . import __doc__ as DOC
from . import build_report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.report", description=DOC.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("paths", nargs="+", type=Path, help="sweep folders, folders of runs, or run folders")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: <sweep>/report for one sweep folder, else report/)")
    p.add_argument("--smooth", type=int, default=50, help="episodes in the training curves' rolling mean")
    p.add_argument("--threshold", type=float, default=60.0,
                   help="training success (%%) every cell's convergence is timed to")
    args = p.parse_args(argv)
    if args.smooth < 1 or not 0 < args.threshold <= 100:
        p.error("--smooth must be >= 1 and --threshold in (0, 100]")
    out = args.out
    if out is None:
        single = len(args.paths) == 1 and (args.paths[0] / "sweep.yaml").exists()
        out = args.paths[0] / "report" if single else Path("report")
    try:
        check_no_symlinks(out)  # the report is written there: never through a planted link
        path = build_report(args.paths, out, args.smooth, args.threshold)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    print(f"report: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
