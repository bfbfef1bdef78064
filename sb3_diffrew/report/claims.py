"""The paper's claims, each judged from the data: supported, partly, not supported, or not
testable (the cells it needs are missing)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .collect import Collected
from .stats import HIGHER_IS_BETTER, convergence_episodes, instability


def _verdict(wins: int, cells: int) -> str:
    if cells == 0:
        return "not testable"
    if wins == cells:
        return "supported"
    return f"partly supported ({wins} of {cells} cells)" if wins * 2 >= cells else \
        f"not supported ({wins} of {cells} cells)"


def converges_faster(data: Collected, window: int) -> dict[str, str]:
    table = convergence_episodes(data, window)
    wins = cells = 0
    notes = []
    for (algo, pen), group in table.groupby(["algo", "penetration"]) if len(table) else []:
        eps = dict(zip(group["reward"], group["episodes_to_target"]))
        if not {"dr", "gr", "cr"} <= set(eps):
            continue
        cells += 1
        dr = eps["dr"]
        others = [eps["gr"], eps["cr"]]
        win = not math.isnan(dr) and all(math.isnan(o) or dr < o for o in others)
        wins += win
        fmt = {r: ("never" if math.isnan(v) else f"{v:.0f}") for r, v in eps.items()}
        notes.append(f"{algo} {pen:g}: DR {fmt['dr']}, GR {fmt['gr']}, CR {fmt['cr']}")
    return {"claim": "DR converges faster than GR and CR (episodes until the training success "
                     "reaches 90 % of the cell's best final success)",
            "verdict": _verdict(wins, cells), "evidence": "; ".join(notes) or "needs GR, CR and DR curves"}


def dr_beats_others(cells: pd.DataFrame, metric: str) -> dict[str, str]:
    better = HIGHER_IS_BETTER[metric]
    wins = n = 0
    notes = []
    rows = cells[cells["metric"] == metric]
    for (algo, pen), group in rows.groupby(["algo", "penetration"]) if len(rows) else []:
        iqm = dict(zip(group["reward"], group["iqm"]))
        if not {"dr", "gr", "cr"} <= set(iqm) or any(np.isnan(v) for v in iqm.values()):
            continue
        n += 1
        dr = iqm["dr"]
        win = all((dr > iqm[o]) if better else (dr < iqm[o]) for o in ("gr", "cr"))
        wins += win
        notes.append(f"{algo} {pen:g}: DR {dr:.2f}, GR {iqm['gr']:.2f}, CR {iqm['cr']:.2f}")
    word = "higher" if better else "lower"
    return {"claim": f"DR beats GR and CR on {metric} ({word} IQM)", "verdict": _verdict(wins, n),
            "evidence": "; ".join(notes) or "needs evaluated GR, CR and DR cells"}


def madqn_least_stable(data: Collected, window: int) -> dict[str, str]:
    table = instability(data, window).dropna()
    claim = ("MADQN is the least stable algorithm (std of the smoothed training success over the "
             "second half of training, mean over runs)")
    if "madqn" not in set(table["algo"]) or len(table) < 2:
        return {"claim": claim, "verdict": "not testable",
                "evidence": "needs training curves of MADQN and another algorithm"}
    evidence = ", ".join(f"{a} {s:.2f}" for a, s in zip(table["algo"], table["std"]))
    top = table.loc[table["std"].idxmax(), "algo"]
    return {"claim": claim, "verdict": "supported" if top == "madqn" else "not supported",
            "evidence": evidence}


def judge_claims(data: Collected, cells: pd.DataFrame, window: int) -> pd.DataFrame:
    rows = [converges_faster(data, window),
            *(dr_beats_others(cells, m) for m in ("success_rate", "min_gap", "lc_freq")),
            madqn_least_stable(data, window)]
    return pd.DataFrame(rows, columns=["claim", "verdict", "evidence"])
