"""The paper's claims (its results section), each judged per cell from intervals over seeds.

A cell is (algorithm, penetration). In each cell a claim is ``supported`` (the 95 % interval
of every difference it needs excludes 0 on the claim's side), ``contradicted`` (the interval
of one difference excludes 0 on the other side), ``undecided`` (an interval includes 0) or
``untestable`` (fewer than 2 seeds a side, or, for convergence, no seed of either reward
reaching the level). A claim's verdict is the count of its cells in each of the four, never
a tally of point estimates; every verdict says what it was computed on.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pandas as pd

from .collect import Collected
from .stats import (
    VERDICTS,
    comparison_table,
    convergence_episodes,
    difference_interval,
    judged,
    stability,
)

COLUMNS = ["claim", "verdict", *VERDICTS, "computed_on", "evidence"]
EVALUATED_CLAIMS = {  # the paper's words for each metric DR is said to improve
    "avg_speed": "traffic efficiency: higher Avg. Speed",
    "min_gap": "safety: larger Min. Gap",
    "lc_per_step": "action rationality: fewer lane changes (LC. Freq., Eq. 28)",
    "success_rate": "task completion: higher Succ. Rate",
    "collisions_per_cav": "(ours) fewer collisions per CAV",
}


def cell_verdict(verdicts: list[str]) -> str:
    """One cell's verdict from its comparisons' (each DR against one other reward)."""
    if not verdicts or "untestable" in verdicts:
        return "untestable"
    if "contradicted" in verdicts:
        return "contradicted"
    return "supported" if all(v == "supported" for v in verdicts) else "undecided"


def summary_line(cell_verdicts: list[str]) -> str:
    counts = Counter(cell_verdicts)
    if not cell_verdicts:
        return "untestable: no cell has what it needs"
    return ", ".join(f"{counts[v]} {v}" for v in VERDICTS if counts[v]) + f" of {len(cell_verdicts)} cells"


def _row(claim: str, cells: dict[str, str], computed_on: str, notes: list[str]) -> dict:
    counts = Counter(cells.values())
    return {"claim": claim, "verdict": summary_line(list(cells.values())),
            **{v: counts[v] for v in VERDICTS}, "computed_on": computed_on,
            "evidence": "; ".join(notes) or "needs the cells of the rewards compared"}


def _fmt(diff: float, lo: float, hi: float, digits: int) -> str:
    if math.isnan(lo):
        return f"{diff:+.{digits}f} (no interval)"
    return f"{diff:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"


def evaluated_claim(comparisons: pd.DataFrame, metric: str, computed_on: str) -> dict:
    """DR better than GR and than CR on ``metric`` in each cell."""
    rows = comparisons[comparisons["metric"] == metric]
    cells, notes = {}, []
    for (algo, pen), group in rows.groupby(["algo", "penetration"]) if len(rows) else []:
        verdicts = group["verdict"].tolist() if set(group["comparison"]) == {"dr-gr", "dr-cr"} else []
        cells[f"{algo} {pen:g}"] = cell_verdict(verdicts)
        d = 4 if metric in ("lc_per_step", "collisions_per_cav") else 2
        notes.append(f"{algo} {pen:g}: " + ", ".join(
            f"{c.upper().replace('-', ' - ')} {_fmt(x, lo, hi, d)} ({s} seeds)"
            for c, x, lo, hi, s in group[["comparison", "difference", "ci_low", "ci_high", "seeds"]]
            .itertuples(index=False)))
    return _row(f"DR beats GR and CR on {EVALUATED_CLAIMS[metric]}", cells, computed_on, notes)


def _per_seed(table: pd.DataFrame, column: str) -> dict[tuple[str, float], dict[str, np.ndarray]]:
    out: dict = {}
    for (algo, pen, reward), group in table.groupby(["algo", "penetration", "reward"]) if len(table) else []:
        out.setdefault((algo, float(pen)), {})[reward] = group[column].to_numpy(dtype=float)
    return out


def _curve_claim(claim: str, table: pd.DataFrame, column: str, lower_is_better: bool, first: str,
                 others: tuple[str, ...], computed_on: str, digits: int = 0,
                 censor: dict[tuple[str, float, str], float] | None = None) -> dict:
    """``first``'s per-seed ``column`` against each of ``others`` in each cell. ``censor``: the
    budget of runs whose value is NaN because the level was never reached, counted as at
    least that budget; where neither side ever reaches it the comparison is untestable."""
    cells, notes = {}, []
    for (algo, pen), by in sorted(_per_seed(table, column).items()):
        if first not in by or not set(others) <= set(by):
            continue
        verdicts, parts = [], []
        for other in others:
            x, y = by[first].copy(), by[other].copy()
            if censor is not None:
                if np.isnan(x).all() and np.isnan(y).all():
                    verdicts.append("untestable")
                    parts.append(f"{first.upper()} - {other.upper()}: neither reaches it")
                    continue
                x[np.isnan(x)] = censor.get((algo, pen, first), math.nan)
                y[np.isnan(y)] = censor.get((algo, pen, other), math.nan)
            diff, lo, hi = difference_interval(x, y)
            verdict = judged(lo, hi, not lower_is_better)
            if censor is not None and verdict == "supported" and np.isnan(by[first]).any():
                verdict = "undecided"  # a censored seed of DR's own: its time is only a bound
            verdicts.append(verdict)
            parts.append(f"{first.upper()} - {other.upper()} {_fmt(diff, lo, hi, digits)}")
        cells[f"{algo} {pen:g}"] = cell_verdict(verdicts)
        notes.append(f"{algo} {pen:g}: " + ", ".join(parts))
    return _row(claim, cells, computed_on, notes)


def _budgets(data: Collected) -> dict[tuple[str, float, str], float]:
    """Per (algo, penetration, reward): the shortest training budget among its seeds."""
    out: dict = {}
    for (algo, pen, reward, _seed), progress in data.curves.items():
        last = float(progress["episode"].max())
        out[algo, float(pen), reward] = min(out.get((algo, float(pen), reward), math.inf), last)
    return out


def converges_faster(data: Collected, window: int, threshold: float) -> list[dict]:
    table = convergence_episodes(data, window, threshold)
    on = f"training curves (smoothed over {window} episodes), per seed"
    return [
        _curve_claim(f"DR converges faster: episodes until the smoothed training success reaches "
                     f"{threshold:g} % (the same level for every cell; never = at least the budget)",
                     table, "episodes_to_threshold", True, "dr", ("gr", "cr"), on, censor=_budgets(data)),
        _curve_claim("DR converges faster: episodes until the smoothed training success reaches 90 % of "
                     "its own final level", table, "episodes_to_90pct_final", True, "dr", ("gr", "cr"), on),
    ]


def dr_more_stable(data: Collected, window: int) -> dict:
    return _curve_claim("DR improves training stability: lower detrended variability of the smoothed "
                        "training success over the last half of training (std around its linear trend)",
                        stability(data, window), "variability", True, "dr", ("gr", "cr"),
                        f"training curves (smoothed over {window} episodes), per seed", digits=2)


def late_return(data: Collected, after: int = 20_000) -> pd.DataFrame:
    """Per run: the mean bias-corrected training return after episode ``after`` (the paper's
    "later training stages"), or over the last half where a run is shorter."""
    rows = []
    for (algo, pen, reward, seed), progress in sorted(data.curves.items(), key=lambda kv: kv[0]):
        column = "base_return" if "base_return" in progress else "team_return"
        late = progress[progress["episode"] > after]
        if not len(late):
            late = progress.iloc[len(progress) // 2:]
        rows.append({"algo": algo, "penetration": pen, "reward": reward, "seed": seed,
                     "late_return": float(late[column].mean()), "from_episode": int(late["episode"].min())})
    return pd.DataFrame(rows, columns=["algo", "penetration", "reward", "seed", "late_return",
                                       "from_episode"])


def cr_above_gr_later(data: Collected, after: int = 20_000, source: str = "") -> dict:
    """``source``: where the curves come from when they are not the grid's (the long runs)."""
    table = late_return(data, after)
    start = sorted(set(table["from_episode"])) if len(table) else []
    on = (f"{source}training curves, mean bias-corrected return from episode {after} on (runs shorter "
          f"than that: their last half; first episodes used: {', '.join(map(str, start)) or 'none'})")
    return _curve_claim("CR's return is above GR's in the later training stages", table, "late_return",
                        False, "cr", ("gr",), on, digits=1)


def madqn_least_stable(data: Collected, window: int) -> dict:
    """MADQN's per-run variability against each other algorithm's, per penetration."""
    table = stability(data, window).dropna()
    cells, notes = {}, []
    for pen, group in table.groupby("penetration") if len(table) else []:
        by = {a: g["variability"].to_numpy() for a, g in group.groupby("algo")}
        others = [a for a in by if a != "madqn"]
        if "madqn" not in by or not others:
            continue
        verdicts, parts = [], []
        for other in others:
            diff, lo, hi = difference_interval(by["madqn"], by[other])
            verdicts.append(judged(lo, hi, True))
            parts.append(f"MADQN - {other.upper()} {_fmt(diff, lo, hi, 2)}")
        cells[f"p {pen:g}"] = cell_verdict(verdicts)
        notes.append(f"{pen:g}: " + ", ".join(parts))
    return _row("MADQN is the least stable algorithm (detrended variability of the smoothed training "
                "success, all rewards' runs pooled per penetration)", cells,
                f"training curves (smoothed over {window} episodes), per run", notes)


def evaluation_protocol(data: Collected) -> str:
    trials = data.trials
    if not len(trials):
        return "no evaluation"
    protocol = ", ".join(f"{t} trials x {e} episodes" for t, e in sorted(data.protocol))
    return f"greedy evaluations of each seed's model ({protocol}), seed means"


def judge_claims(data: Collected, window: int, threshold: float = 60.0,
                 long: Collected | None = None) -> pd.DataFrame:
    """``long``: the long runs, if any; the claim about the later training stages is judged on
    them (the grid's budget ends before the paper's "later" begins)."""
    comparisons = comparison_table(data)
    on = evaluation_protocol(data)
    late = cr_above_gr_later(data) if long is None else \
        cr_above_gr_later(long, source=f"the long runs' (setting `{long.setting}`) ")
    rows = [*converges_faster(data, window, threshold), dr_more_stable(data, window),
            *(evaluated_claim(comparisons, m, on) for m in EVALUATED_CLAIMS),
            late, madqn_least_stable(data, window)]
    return pd.DataFrame(rows, columns=COLUMNS)
