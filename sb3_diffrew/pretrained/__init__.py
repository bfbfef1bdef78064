"""Trained drivers that ship with the package, to evaluate or stress right after installing.

    python evaluate.py --pretrained driver          # or: sb3-diffrew evaluate --pretrained driver

``driver`` is the main job's ``best`` model (IPPO + DR at 50 % with ``configs/driver.yaml``,
seed 0; its ``README.md`` is the model card). A pretrained model is copied into
``runs/pretrained_<name>/`` before it is used, so its evaluation tables are written there,
never into the installed package.
"""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

PRETRAINED = ("driver",)
FILES = ("config.yaml", "best.safetensors", "best.json", "README.md")


def packaged(name: str) -> Path:
    if name not in PRETRAINED:
        raise ValueError(f"--pretrained {name!r} is unknown: allowed are {PRETRAINED}")
    return Path(str(resources.files("sb3_diffrew.pretrained").joinpath(name)))


def materialise(name: str, run_dir: Path = Path("runs")) -> Path:
    """``runs/pretrained_<name>/``, a run folder holding the packaged model (copied in when it is
    missing or differs), ready for ``evaluate.py`` and the stress matrix."""
    source, target = packaged(name), Path(run_dir) / f"pretrained_{name}"
    target.mkdir(parents=True, exist_ok=True)
    for file in FILES:
        here = target / file
        if not here.exists() or here.read_bytes() != (source / file).read_bytes():
            shutil.copyfile(source / file, here)
    return target
