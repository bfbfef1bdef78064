"""Put the kept results' tables into the docs, so no number there is typed by hand.

    python benchmarks/docs_tables.py           # rewrite every block below from its file
    python benchmarks/docs_tables.py --check   # exit 1 naming the blocks that are stale

A block in a page of ``docs/`` (or the README) is

    <!-- kept: benchmarks/results/driver_team.md -->
    ...whatever the file holds, copied here...
    <!-- /kept -->

and holds exactly the named file's text (a table a benchmark script wrote from its kept
results), its relative links (figures, clips, tables beside the file) pointing from the page.
``tests/test_benchmarks.py`` checks that every block is current.
"""

from __future__ import annotations

import argparse
import os
import posixpath
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- kept: (?P<path>[^ ]+) -->\n)(?P<body>.*?)(<!-- /kept -->)", re.DOTALL)


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


LINK = re.compile(r"\]\((?!https?:|#|/)([^)]+)\)")


def rebased(body: str, source: Path, page: Path) -> str:
    """``body``'s relative links, written from ``source``'s folder, as seen from ``page``'s."""
    folder = Path(os.path.relpath(source.parent, page.parent)).as_posix()
    return body if folder == "." else LINK.sub(lambda m: f"]({posixpath.normpath(f'{folder}/{m[1]}')})", body)


def refreshed(text: str, page: Path = ROOT / "README.md") -> str:
    def fill(match: re.Match) -> str:
        source = ROOT / match["path"]
        if not source.is_file():
            raise SystemExit(f"kept block names {match['path']}, which does not exist")
        body = rebased(source.read_text(), source, page)
        return match[1] + body + ("" if body.endswith("\n") else "\n") + match[4]

    return BLOCK.sub(fill, text)


def stale() -> list[str]:
    return [str(p.relative_to(ROOT)) for p in pages() if refreshed(p.read_text(), p) != p.read_text()]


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
        new = refreshed(text, page)
        if new != text:
            page.write_text(new)
            print(f"updated {page.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
