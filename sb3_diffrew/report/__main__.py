"""python -m sb3_diffrew.report PATHS... [--long-runs PATHS...] [--out DIR] [--page PAGE] [options]"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from ..run import check_no_symlinks
from . import __doc__ as DOC
from . import build_report


def page_text(report: Path, page: Path) -> str:
    """``report``'s text with its relative links (figures, sub-reports) pointing from ``page``."""
    folder = Path(os.path.relpath(report.parent, page.parent)).as_posix()
    return re.sub(r"\]\((?!https?:)([^)]+)\)", lambda m: f"]({folder}/{m[1]})", report.read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.report", description=DOC.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("paths", nargs="+", type=Path, help="sweep folders, folders of runs, or run folders")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: <sweep>/report for one sweep folder, else report/)")
    p.add_argument("--page", type=Path, default=None,
                   help="also write the report as this Markdown page (e.g. docs/results.md), its figures "
                        "and tables in the folder of the same name beside it (docs/results/)")
    p.add_argument("--long-runs", nargs="+", type=Path, default=None,
                   help="runs of one setting, far longer than the grid's: Figure 3 and the claim about "
                        "the later training stages come from them")
    p.add_argument("--smooth", type=int, default=50, help="episodes in the training curves' rolling mean")
    p.add_argument("--threshold", type=float, default=60.0,
                   help="training success (%%) every cell's convergence is timed to")
    args = p.parse_args(argv)
    if args.smooth < 1 or not 0 < args.threshold <= 100:
        p.error("--smooth must be >= 1 and --threshold in (0, 100]")
    out = args.out
    if out is None and args.page is not None:
        out = args.page.with_suffix("")
    if out is None:
        single = len(args.paths) == 1 and (args.paths[0] / "sweep.yaml").exists()
        out = args.paths[0] / "report" if single else Path("report")
    try:
        check_no_symlinks(out)  # the report is written there: never through a planted link
        path = build_report(args.paths, out, args.smooth, args.threshold, args.long_runs, args.page)
        if args.page is not None:
            check_no_symlinks(args.page.parent)
            args.page.write_text(page_text(path, args.page))
            path = args.page
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    except OSError as err:  # a read-only or full --out: nothing half-written is claimed
        p.error(f"cannot write the report into {out}: {err.strerror or err}")
    print(f"report: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
