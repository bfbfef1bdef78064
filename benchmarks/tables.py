"""Regenerate the tables of docs/benchmarks.md from benchmark output files.

    python benchmarks/train_speed.py --algos ippo madqn qmix --out benchmarks/results/train_speed.txt
    python benchmarks/tables.py

A results file holds the command that made it (``# command: ...``, written by ``--out``) and
the benchmark's ``key=value`` lines. Each ``<!-- table: NAME -->`` ... ``<!-- /table -->`` block in
docs/benchmarks.md is replaced by the table of ``benchmarks/results/NAME.txt``: the command, then
one row per line that has the block's first key. Nothing is kept by hand.
"""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
RESULTS = ROOT / "benchmarks" / "results"
BLOCK = re.compile(r"<!-- table: (?P<name>[\w-]+) -->\n.*?<!-- /table -->", re.S)


def read_results(path: Path) -> tuple[str, list[dict[str, str]]]:
    command, rows = "", []
    for line in path.read_text().splitlines():
        if line.startswith("# command:"):
            command = line.split(":", 1)[1].strip()
        elif "=" in line and not line.startswith("#"):
            rows.append(dict(part.split("=", 1) for part in shlex.split(line) if "=" in part))
    return command, rows


def render(name: str) -> str:
    path = RESULTS / f"{name}.txt"
    if not path.exists():
        return f"<!-- table: {name} -->\n(no results yet: `{path.relative_to(ROOT)}`)\n<!-- /table -->"
    command, rows = read_results(path)
    groups: dict[tuple[str, ...], list[dict[str, str]]] = {}
    for row in rows:
        groups.setdefault(tuple(row), []).append(row)
    parts = [f"<!-- table: {name} -->", f"`{command}`:" if command else ""]
    for keys, group in groups.items():
        parts += ["", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        parts += ["| " + " | ".join(r[k] for k in keys) + " |" for r in group]
    return "\n".join([*parts, "<!-- /table -->"])


def main() -> int:
    text = DOC.read_text()
    new = BLOCK.sub(lambda m: render(m.group("name")), text)
    DOC.write_text(new)
    print(f"{DOC.relative_to(ROOT)}: {len(BLOCK.findall(text))} tables regenerated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
