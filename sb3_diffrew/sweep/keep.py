"""Keep a sweep's results where a fresh clone finds them: finished cells' compact files, and an
interrupted cell's newest checkpoint, so a later ``sweep.py`` (on this machine or another)
skips the one and resumes the other instead of starting it again.

    python -m sb3_diffrew.sweep.keep SRC_SWEEP DEST_SWEEP [--carry-limit-mb 16]

``SRC_SWEEP`` is a sweep folder being worked on (``sweeps/<name>``), ``DEST_SWEEP`` the same
sweep's folder in the repository (e.g. ``results/paper-grid``). For each cell of ``SRC``:

- finished (``cell_done.json``): its folder without what only training needs (checkpoints,
  TensorBoard, forks, videos, the replay buffer, the lock) is copied over the kept one, and a
  checkpoint carried earlier is removed;
- interrupted, with a checkpoint: the same compact files and its newest checkpoint (model and
  ``.json``) are carried, replacing an older carried one. ``train.py --resume`` trims
  ``progress.csv`` and the evaluations back to that checkpoint and sets aside a newer ``best``,
  so the carried folder resumes as the source would have. A cell whose algorithm learns from a
  replay buffer (MADQN; QMIX and VDN, whose sweep cells save it with ``--save-replay``) is
  carried only with the buffer, compressed, within ``--carry-limit-mb`` (a resume without it
  would be another run); otherwise it restarts.

The carried checkpoints are under ``checkpoints/``, which the repository's ``.gitignore``
leaves out for runs in progress: the command prints them for ``git add -f``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from ..algos import entry
from ..common.safe_files import write_inside
from ..persistence import REPLAY_FILE, compressed_replay
from ..run import CHECKPOINT_DIR, CONFIG_FILE, checkpoints, load_config
from .cells import DONE_FILE

# QMIX's 550 episodes at 50 % compress to about 11 MB
CARRY_LIMIT_MB = 16.0
# what only a training in progress needs, never kept
SKIPPED = {CHECKPOINT_DIR, "tb", "forks", "videos", REPLAY_FILE, ".lock"}


def _copy_compact(src: Path, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for item in src.iterdir():
        if item.name in SKIPPED or item.is_symlink():
            continue
        target = dest / item.name
        if item.is_dir():
            shutil.copytree(item, target, dirs_exist_ok=True, symlinks=False)
        else:
            shutil.copy2(item, target)


def keep_cell(src: Path, dest: Path, carry_limit_mb: float = CARRY_LIMIT_MB) -> tuple[str, list[Path]]:
    """Keep one cell folder ``src`` as ``dest``: (what was done, the checkpoint files carried)."""
    if (src / DONE_FILE).exists():
        _copy_compact(src, dest)
        shutil.rmtree(dest / CHECKPOINT_DIR, ignore_errors=True)  # a carry of its unfinished past
        (dest / REPLAY_FILE).unlink(missing_ok=True)
        return "kept", []
    newest = checkpoints(src)[-1] if (src / CONFIG_FILE).exists() and checkpoints(src) else None
    if newest is None:
        return "not started (no checkpoint yet)", []
    replay = src / REPLAY_FILE
    if entry(load_config(src).algo).replay_bytes is not None and not replay.exists():
        return "left to restart: its replay buffer is not saved with its checkpoints", []
    packed = compressed_replay(replay) if replay.exists() else None
    if packed is not None and len(packed) > carry_limit_mb * 2**20:
        return (f"left to restart: its replay buffer ({len(packed) / 2**20:.0f} MB compressed) is over "
                f"--carry-limit-mb {carry_limit_mb:g}"), []
    _copy_compact(src, dest)
    carried = dest / CHECKPOINT_DIR
    shutil.rmtree(carried, ignore_errors=True)
    carried.mkdir()
    targets = [carried / newest.name, carried / newest.with_suffix(".json").name]
    for path in (newest, newest.with_suffix(".json")):
        shutil.copy2(path, carried / path.name)
    if packed is not None:  # the buffer belongs to the newest checkpoint
        write_inside(dest, REPLAY_FILE, packed)
        targets.append(dest / REPLAY_FILE)
    return f"carried at {newest.stem}", targets


def keep_sweep(src: Path, dest: Path, carry_limit_mb: float = CARRY_LIMIT_MB) -> list[Path]:
    """Every cell of sweep ``src`` into sweep ``dest``; the sweep's ``sweep.yaml`` too. Returns the
    carried checkpoint files."""
    runs = src / "runs"
    if not runs.is_dir():
        raise FileNotFoundError(f"{src} is not a sweep folder: it has no runs/")
    if src.resolve() == dest.resolve():
        raise ValueError(f"{src} is already where it is kept")
    dest.mkdir(parents=True, exist_ok=True)
    if (src / "sweep.yaml").exists():
        shutil.copy2(src / "sweep.yaml", dest / "sweep.yaml")
    carried: list[Path] = []
    for cell in sorted(p for p in runs.iterdir() if p.is_dir() and not p.is_symlink()):
        what, files = keep_cell(cell, dest / "runs" / cell.name, carry_limit_mb)
        print(f"{cell.name}: {what}")
        carried += files
    return carried


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.sweep.keep", description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path, help="the sweep folder being worked on")
    p.add_argument("dest", type=Path, help="the same sweep's folder in the repository")
    p.add_argument("--carry-limit-mb", type=float, default=CARRY_LIMIT_MB,
                   help="the largest replay buffer carried with an interrupted cell (MB, compressed)")
    args = p.parse_args(argv)
    try:
        carried = keep_sweep(args.src, args.dest, args.carry_limit_mb)
    except (FileNotFoundError, ValueError) as err:
        p.error(str(err))
    for path in carried:
        print(f"carried: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
