"""The house's floors: data flows config -> env -> reward -> VecEnv -> algorithm -> callbacks ->
run folder, and no module imports one on a higher floor (function-level imports included), so
there is no import circle either. A new module gets a floor here."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {
    "envs": 0, "sb3_diffrew.common": 0, "sb3_diffrew.video": 0, "sb3_diffrew.data": 0,
    "sb3_diffrew.resources": 0, "sb3_diffrew.sources": 0, "sb3_diffrew.pretrained": 0,
    "sb3_diffrew.configs": 0, "sb3_diffrew.trackers": 0,
    "sb3_diffrew": 0,  # the package's root: its version only
    "sb3_diffrew.rewards": 1, "sb3_diffrew.metrics": 1, "sb3_diffrew.profiles": 1,
    "sb3_diffrew.conditions": 1,  # a scenario varied along one axis
    "sb3_diffrew.vec": 3,  # the vector layer: seats, VecEnvs, centering, the stack, pipelining
    "sb3_diffrew.persistence": 4,
    "sb3_diffrew.algos": 6,
    "sb3_diffrew.run": 7,
    "sb3_diffrew.settings": 8,
    "sb3_diffrew.evaluation": 9, "sb3_diffrew.plot": 9, "sb3_diffrew.report": 9, "sb3_diffrew.sweep": 9,
    "sb3_diffrew.callbacks": 10, "sb3_diffrew.export": 10, "sb3_diffrew.replay": 10,
    "sb3_diffrew.training": 11, "sb3_diffrew.stress": 11,  # the stress matrix links failures to replay
    "sb3_diffrew.cli": 12, "sb3_diffrew.__main__": 13,
}


def _unit(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "sb3_diffrew" and len(parts) > 1 else parts[0]


def _imports(path: Path) -> set[str]:
    package = list(path.relative_to(ROOT).with_suffix("").parts)[:-1]  # a module's package
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {t for t in found if t.split(".")[0] in ("envs", "sb3_diffrew")}


def test_no_module_imports_a_higher_floor():
    upward = []
    for path in [*(ROOT / "sb3_diffrew").rglob("*.py"), *(ROOT / "envs").rglob("*.py")]:
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        unit = _unit(".".join(p for p in parts if p != "__init__"))
        assert unit in FLOORS, f"{path}: give {unit} a floor in this test"
        for target in _imports(path):
            other = _unit(target)
            if other != unit and FLOORS[other] >= FLOORS[unit]:
                upward.append(f"{path.relative_to(ROOT)} ({unit}, floor {FLOORS[unit]}) imports "
                              f"{target} (floor {FLOORS[other]})")
    assert not upward, "\n".join(upward)
