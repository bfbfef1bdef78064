"""Put the kept results' tables into the docs, so no number there is typed by hand.

    python benchmarks/docs_tables.py           # rewrite every block below from its file
    python benchmarks/docs_tables.py --check   # exit 1 naming the blocks that are stale

A block in a page of ``docs/`` (or the README) is

    <!-- kept: benchmarks/results/driver_team.md -->
    ...whatever the file holds, copied here...
    <!-- /kept -->

and holds exactly the named file's text (a table a benchmark script wrote from its kept
results). ``tests/test_benchmarks.py`` checks that every block is current.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- kept: (?P<path>[^ ]+) -->\n)(?P<body>.*?)(<!-- /kept -->)", re.DOTALL)


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def refreshed(text: str) -> str:
    def fill(match: re.Match) -> str:
        source = ROOT / match["path"]
        if not source.is_file():
            raise SystemExit(f"kept block names {match['path']}, which does not exist")
        body = source.read_text()
        return match[1] + body + ("" if body.endswith("\n") else "\n") + match[4]

    return BLOCK.sub(fill, text)


def stale() -> list[str]:
    return [str(p.relative_to(ROOT)) for p in pages() if refreshed(p.read_text()) != p.read_text()]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="only say which pages are stale")
    args = p.parse_args()
    if args.check:
        old = stale()
        for name in old:
            print(f"{name}: a kept block differs from its file (run python benchmarks/docs_tables.py)")
        return 1 if old else 0
    for page in pages():
        text = page.read_text()
        new = refreshed(text)
        if new != text:
            page.write_text(new)
            print(f"updated {page.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
