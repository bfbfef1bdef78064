"""A hyperparameter search over one cell: Ray Tune's Optuna searcher over any ``--set`` key.

    python sweep.py --search optuna --trials 20 --algos ippo --rewards dr --penetrations 0.5 \\
        --seeds 0 --episodes 1000 --set-space learning_rate=1e-4:1e-3:log \\
        --set-space ent_coef=0:0.05 --name tune_ippo

Each trial is a cell run like the grid's (``train.py``, then ``evaluate.py`` on its ``best``),
in ``<sweep>/runs/<cell>_<trial>/``, with the sampled values as ``--set`` items; its objective
is the greedy success rate of that evaluation (maximised). A dimension is ``KEY=LOW:HIGH``
(uniform; integers if both bounds are) or ``KEY=LOW:HIGH:log`` (log-uniform). The Optuna
sampler is seeded by the cell's seed. Afterwards the sweep folder holds ``search.csv`` (every
finished trial: its values and its evaluation) and ``best_config.yaml``, the best trial's
resolved ``config.yaml``, which ``train.py --config`` reads back. Running the same command
again adds ``--trials`` more trials (a new Optuna study; the best is chosen over all of them).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..common.safe_files import load_yaml_file, write_inside
from .cells import DONE_FILE, SEARCH_VALUES, SweepSpec

SEARCHERS = ("grid", "optuna")
SEARCH_FILE = "search.csv"
BEST_CONFIG = "best_config.yaml"
OBJECTIVE = "success_rate"  # of the greedy evaluation of the trial's best model, maximised


@dataclass(frozen=True)
class Dimension:
    key: str
    low: float
    high: float
    log: bool = False
    integer: bool = False

    def tune_domain(self):
        from ray import tune

        if self.integer:
            return (tune.lograndint if self.log else tune.randint)(int(self.low), int(self.high) + 1)
        return (tune.loguniform if self.log else tune.uniform)(self.low, self.high)


def _number(text: str, item: str) -> tuple[float, bool]:
    try:
        return int(text), True
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--set-space {item!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"--set-space {item!r}: bounds must be finite")
    return value, False


def parse_space(items: list[str]) -> list[Dimension]:
    """``KEY=LOW:HIGH[:log]`` items as dimensions; ValueError naming what is wrong."""
    dims: list[Dimension] = []
    for item in items:
        key, sep, bounds = item.partition("=")
        parts = bounds.split(":")
        if not sep or not key or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "log"):
            raise ValueError(f"--set-space {item!r}: give KEY=LOW:HIGH or KEY=LOW:HIGH:log")
        (low, low_int), (high, high_int) = _number(parts[0], item), _number(parts[1], item)
        log = len(parts) == 3
        if not low < high:
            raise ValueError(f"--set-space {item!r}: LOW must be below HIGH")
        if log and low <= 0:
            raise ValueError(f"--set-space {item!r}: a log scale needs LOW > 0")
        if key in {d.key for d in dims}:
            raise ValueError(f"--set-space names {key!r} twice")
        dims.append(Dimension(key, low, high, log, low_int and high_int))
    return dims


def trial_runs(folder: Path, spec: SweepSpec) -> list[Path]:
    """The search's finished trial folders (a ``cell_done.json``), oldest first."""
    cell = spec.cells()[0].name
    runs = [p.parent for p in (folder / "runs").glob(f"{cell}_*/{DONE_FILE}")]
    return sorted(runs, key=lambda run: (run / DONE_FILE).stat().st_mtime)


def record_results(folder: Path, spec: SweepSpec, dims: list[Dimension]) -> Path | None:
    """``search.csv`` over every finished trial and ``best_config.yaml`` (the best trial's
    ``config.yaml``); the best trial's folder, None before any finished."""
    rows, best, best_score = [], None, -math.inf
    for run in trial_runs(folder, spec):
        done = json.loads((run / DONE_FILE).read_text())
        values = json.loads((run / SEARCH_VALUES).read_text()) if (run / SEARCH_VALUES).exists() else {}
        score = float(done["metrics"].get(OBJECTIVE, math.nan))
        rows.append({"trial": run.name, **{d.key: values.get(d.key) for d in dims},
                     **{k: done["metrics"].get(k) for k in ("success_rate", "collisions_per_cav", "lc_freq",
                                                           "avg_speed")}})
        if math.isfinite(score) and score > best_score:
            best, best_score = run, score
    if not rows:
        return None
    text = io.StringIO()
    writer = csv.DictWriter(text, list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    write_inside(folder, SEARCH_FILE, text.getvalue())
    if best is not None:
        load_yaml_file(best / "config.yaml")  # a regular, well-formed file before it is copied
        write_inside(folder, BEST_CONFIG, (best / "config.yaml").read_text())
    return best
