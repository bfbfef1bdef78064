"""Aggregates over seeds x trials, interval estimates (rliable), and the paper's claims.

- mean +- std: over every (seed, trial) value of a cell, as the paper's Tables 3-5;
- IQM: rliable's interquartile mean of the (seed x trial) matrix, with a 95 % stratified
  bootstrap confidence interval that resamples seeds within each trial index;
- P(DR > X): rliable's probability of improvement on success rate, over the same matrices.
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pandas as pd

from .collect import CELL_KEYS, Collected

TABLE_METRICS = ["avg_speed", "min_gap", "lc_freq", "success_rate"]  # the paper's columns
HIGHER_IS_BETTER = {"avg_speed": True, "min_gap": True, "lc_freq": False, "success_rate": True}


def paper_tables() -> pd.DataFrame:
    """The paper's Tables 3-5 (algo, penetration, reward, metric, mean, std), as published."""
    with resources.files("sb3_diffrew.data").joinpath("paper_tables.csv").open() as fh:
        return pd.read_csv(fh)


def score_matrix(cell: pd.DataFrame, metric: str) -> np.ndarray:
    """(seeds, trials) values of one cell; trials that lack the metric (NaN: no gap observed)
    are dropped, falling back to a one-column matrix of whatever is finite."""
    table = cell.pivot_table(index="seed", columns="trial", values=metric, aggfunc="mean", dropna=False)
    values = table.to_numpy(dtype=float)
    if np.isfinite(values).all():
        return values
    finite = values[np.isfinite(values)]
    return finite.reshape(-1, 1)


def iqm_interval(matrix: np.ndarray, reps: int, seed: int = 0) -> tuple[float, float, float]:
    from rliable import library as rly
    from rliable import metrics

    if matrix.size == 0:
        return math.nan, math.nan, math.nan
    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    point, interval = rly.get_interval_estimates(
        {"x": matrix}, lambda m: np.array([metrics.aggregate_iqm(m)]), reps=reps)
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def cell_table(data: Collected, reps: int = 2000) -> pd.DataFrame:
    """One row per (algo, penetration, reward, metric): ours beside the paper's."""
    paper = paper_tables().set_index([*CELL_KEYS, "metric"])
    rows = []
    for (algo, pen, reward), cell in data.trials.groupby(CELL_KEYS):
        for metric in TABLE_METRICS:
            values = cell[metric].to_numpy(dtype=float)
            matrix = score_matrix(cell, metric)
            iqm, lo, hi = iqm_interval(matrix, reps)
            key = (algo, float(pen), reward, metric)
            paper_mean = float(paper.loc[key, "mean"]) if key in paper.index else math.nan
            paper_std = float(paper.loc[key, "std"]) if key in paper.index else math.nan
            rows.append({"algo": algo, "penetration": float(pen), "reward": reward, "metric": metric,
                         "seeds": int(cell["seed"].nunique()), "values": int(np.isfinite(values).sum()),
                         "mean": float(np.nanmean(values)) if np.isfinite(values).any() else math.nan,
                         "std": float(np.nanstd(values)) if np.isfinite(values).any() else math.nan,
                         "iqm": iqm, "ci_low": lo, "ci_high": hi,
                         "paper_mean": paper_mean, "paper_std": paper_std,
                         "paper_outside_ci": bool(np.isfinite(paper_mean) and np.isfinite(lo)
                                                  and not lo <= paper_mean <= hi)})
    return pd.DataFrame(rows)


def improvement_table(data: Collected, reps: int = 2000) -> pd.DataFrame:
    """P(DR > GR) and P(DR > CR) on success rate, per (algo, penetration), with 95 % CIs."""
    from rliable import library as rly
    from rliable import metrics

    rows = []
    for (algo, pen), group in data.trials.groupby(["algo", "penetration"]):
        by_reward = {r: score_matrix(c, "success_rate") for r, c in group.groupby("reward")}
        for other in ("gr", "cr"):
            if "dr" not in by_reward or other not in by_reward:
                continue
            x, y = by_reward["dr"], by_reward[other]
            if x.shape[1] != y.shape[1]:  # trial counts differ: compare all values as one task
                x, y = x.reshape(-1, 1), y.reshape(-1, 1)
            np.random.seed(0)
            point, interval = rly.get_interval_estimates(
                {"p": (x, y)}, metrics.probability_of_improvement, reps=reps)
            rows.append({"algo": algo, "penetration": float(pen), "comparison": f"dr>{other}",
                         "probability": float(np.squeeze(point["p"])),
                         "ci_low": float(np.squeeze(interval["p"][0])),
                         "ci_high": float(np.squeeze(interval["p"][1]))})
    return pd.DataFrame(rows, columns=["algo", "penetration", "comparison", "probability",
                                       "ci_low", "ci_high"])


def smoothed(series: pd.Series, window: int) -> pd.Series:
    return series.rolling(max(1, window), min_periods=1).mean()


def mean_curve(data: Collected, algo: str, pen: float, reward: str, column: str,
               window: int) -> pd.Series | None:
    """The seeds' mean of the smoothed training curve (episodes as index)."""
    curves = [smoothed(c.set_index("episode")[column], window)
              for (a, p, r, _), c in data.curves.items() if (a, p, r) == (algo, pen, reward)]
    if not curves:
        return None
    return pd.concat(curves, axis=1).mean(axis=1)


def convergence_episodes(data: Collected, window: int) -> pd.DataFrame:
    """Per (algo, penetration, reward): the first episode at which the seeds' mean smoothed
    training success reaches 90 % of the best final success of the three rewards in that cell
    (final: the mean of the last 10 % of episodes); NaN where it never does."""
    rows = []
    cells = {(a, p) for a, p, _, _ in data.curves}
    for algo, pen in sorted(cells):
        curves = {r: mean_curve(data, algo, pen, r, "success_rate", window) for r in ("gr", "cr", "dr")}
        curves = {r: c for r, c in curves.items() if c is not None and len(c)}
        if not curves:
            continue
        finals = {r: float(c.iloc[-max(1, len(c) // 10):].mean()) for r, c in curves.items()}
        target = 0.9 * max(finals.values())
        for reward, curve in curves.items():
            reached = curve.index[curve.to_numpy() >= target]
            rows.append({"algo": algo, "penetration": pen, "reward": reward, "target_success": target,
                         "final_success": finals[reward],
                         "episodes_to_target": float(reached[0]) if len(reached) else math.nan})
    return pd.DataFrame(rows)


def instability(data: Collected, window: int) -> pd.DataFrame:
    """Per algorithm: the std of each run's smoothed training success over the second half of
    its training, averaged over runs (higher: less stable)."""
    rows = []
    for (algo, _, _, _), curve in data.curves.items():
        success = smoothed(curve["success_rate"], window)
        rows.append({"algo": algo, "std": float(success.iloc[len(success) // 2:].std())})
    frame = pd.DataFrame(rows, columns=["algo", "std"])
    return frame.groupby("algo", as_index=False)["std"].mean()
