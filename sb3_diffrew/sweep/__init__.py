"""The paper's grid on Ray Tune: one cell (algorithm, reward, penetration, seed) is one
``train.py`` run followed by its ``evaluate.py`` evaluation, each in its own subprocess
(libsumo allows one simulation per process).

``sweeps/<name>/`` holds

- ``sweep.yaml``: what every run of the sweep shares (budget, ``--set``, evaluation protocol,
  env copies); written by the first invocation, checked by every later one;
- ``runs/<algo>_<reward>_p<pen>_s<seed>/``: plain ``train.py`` run folders, each with
  ``eval/`` (``evaluate.py``'s tables and ``trials.csv``) and ``cell_done.json`` once finished;
- ``logs/<cell>.log``: the output of the cell's subprocesses;
- ``ray/``: Tune's experiment state, one experiment per invocation;
- ``failures.csv``: cells that failed after their retries, one line per failure.

Running the same command again resumes the sweep: finished cells are skipped, interrupted
ones continue from their newest checkpoint (``train.py --resume``).
"""

from __future__ import annotations

from .cells import (
    DONE_FILE,
    SPEC_FILE,
    Cell,
    CellCost,
    SweepError,
    SweepSpec,
    cell_minutes,
    cell_status,
    measured_costs,
    record_failures,
    record_spec,
    sweep_dir,
)
from .tune import check_fits, run_sweep

__all__ = ["DONE_FILE", "SPEC_FILE", "Cell", "CellCost", "SweepError", "SweepSpec", "cell_minutes",
           "cell_status", "check_fits", "measured_costs",
           "record_failures", "record_spec", "run_sweep", "sweep_dir"]
