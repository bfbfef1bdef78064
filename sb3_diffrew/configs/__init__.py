"""Configuration files that ship with the package, usable by name: ``--config driver``.

``driver`` is the README's main job (IPPO + DR at 50 % trained to drive as SUMO's driver does);
a clone holds the same file as ``configs/driver.yaml`` (a test keeps the two identical).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

BUNDLED = ("driver",)


def bundled_config(name: str) -> Path | None:
    """The packaged file of config ``name`` (``driver`` or ``driver.yaml``), None if it is not one."""
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    if stem not in BUNDLED or "/" in name:
        return None
    return Path(str(resources.files("sb3_diffrew.configs").joinpath(f"{stem}.yaml")))
