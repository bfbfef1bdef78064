"""Aggregates over seeds x trials, interval estimates over seeds, and the tests of the claims.

A seed's trials evaluate one trained model, so they are not independent replicates of the
experiment: every interval here is over seeds, each seed summarised by the mean of its
trials (``seed_values``).

- mean +- std: over every (seed, trial) value of a cell, as the paper's Tables 3-5;
- the cell's 95 % interval: Student t over its seed means (none with fewer than 2 seeds);
- a comparison (DR - GR, DR - CR): the difference of seed means with a 95 % Welch interval;
  its verdict is ``supported`` (the interval excludes 0 on DR's side), ``contradicted`` (on the
  other side), ``undecided`` (it includes 0) or ``untestable`` (fewer than 2 seeds a side, or
  nothing to compare); ``tests/test_report_stats.py`` checks the coverage on known truths;
- the paper's statistic: per seed, mean +- std over its trials (the paper's ± is 3 trials of
  one "optimal model");
- convergence: per seed, the first episode at which the smoothed training success (a full
  window of episodes: no partial windows at the start; episodes where no CAV ended skipped)
  reaches a common threshold, and 90 % of the run's own final level;
- stability: per seed, the standard deviation of the smoothed training success over the last
  half of training around its linear trend (a rising curve is not "unstable").
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pandas as pd

from ..algos import entry
from .collect import CELL_KEYS, Collected

# The paper's four columns (its LC. Freq. values fit lane changes per CAV-step, Eq. 28, not its
# header's "times/min"), then ours beside them: per CAV-minute and collisions per CAV.
TABLE_METRICS = ["avg_speed", "min_gap", "lc_per_step", "success_rate", "lc_freq", "collisions_per_cav"]
PAPER_METRIC = {"lc_per_step": "lc_freq", "lc_freq": None, "collisions_per_cav": None}
HIGHER_IS_BETTER = {"avg_speed": True, "min_gap": True, "lc_per_step": False, "lc_freq": False,
                    "success_rate": True, "collisions_per_cav": False}


def paper_tables() -> pd.DataFrame:
    """The paper's Tables 3-5 (algo, penetration, reward, metric, mean, std), as published."""
    with resources.files("sb3_diffrew.data").joinpath("paper_tables.csv").open() as fh:
        return pd.read_csv(fh)


def paper_algo(algo: str) -> str | None:
    """The paper's algorithm whose values ``algo``'s rows stand beside (None: none)."""
    e = entry(algo)
    return algo if e.paper_table is not None else e.beside_paper


def seed_values(cell: pd.DataFrame, metric: str) -> np.ndarray:
    """One value per seed: the mean of its finite trials (seeds without one are left out)."""
    per_seed = cell.groupby("seed")[metric].mean()
    values = per_seed.to_numpy(dtype=float)
    return values[np.isfinite(values)]


def difference_interval(x: np.ndarray, y: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """mean(x) - mean(y) with a Welch t interval (seeds of two cells are independent runs);
    NaN bounds where a side has fewer than 2 seeds."""
    from scipy import stats as st

    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if not len(x) or not len(y):
        return math.nan, math.nan, math.nan
    diff = float(x.mean() - y.mean())
    if len(x) < 2 or len(y) < 2:
        return diff, math.nan, math.nan
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = math.sqrt(vx + vy)
    if se == 0.0:
        return diff, diff, diff
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    half = float(st.t.ppf(0.5 + level / 2, df) * se)
    return diff, diff - half, diff + half


VERDICTS = ("supported", "contradicted", "undecided", "untestable")


def judged(lo: float, hi: float, higher_is_better: bool) -> str:
    """A comparison's verdict from the interval of (DR - other) (module docstring)."""
    if math.isnan(lo) or math.isnan(hi):
        return "untestable"
    if (lo > 0) if higher_is_better else (hi < 0):
        return "supported"
    if (hi < 0) if higher_is_better else (lo > 0):
        return "contradicted"
    return "undecided"


CELL_COLUMNS = ["algo", "penetration", "reward", "metric", "seeds", "values", "mean", "std", "seed_mean",
                "ci_low", "ci_high", "paper_mean", "paper_std", "no_leader", "per_seed", "paper_outside_ci"]


def cell_table(data: Collected) -> pd.DataFrame:
    """One row per (algo, penetration, reward, metric): ours beside the paper's."""
    paper = paper_tables().set_index([*CELL_KEYS, "metric"])
    rows = []
    for (algo, pen, reward), cell in data.trials.groupby(CELL_KEYS):
        for metric in TABLE_METRICS:
            if metric not in cell.columns:  # evaluations from before the column existed
                continue
            values = cell[metric].to_numpy(dtype=float)
            seed_mean, lo, hi = mean_interval(seed_values(cell, metric))
            key = (paper_algo(algo), float(pen), reward, PAPER_METRIC.get(metric, metric))
            paper_mean = float(paper.loc[key, "mean"]) if key in paper.index else math.nan
            paper_std = float(paper.loc[key, "std"]) if key in paper.index else math.nan
            per_seed = cell.groupby("seed")[metric].agg(["mean", "std"])
            no_leader = ""
            if metric == "min_gap" and "episodes_without_leader" in cell.columns:
                # Eq. 27 averages over episodes with a CAV behind a leader: say how many had none
                missing, total = cell["episodes_without_leader"].sum(), cell["episodes"].sum()
                no_leader = f"{missing:.0f} of {total:.0f} episodes without a CAV-leader pair"
            rows.append({"algo": algo, "penetration": float(pen), "reward": reward, "metric": metric,
                         "seeds": int(cell["seed"].nunique()), "values": int(np.isfinite(values).sum()),
                         "mean": float(np.nanmean(values)) if np.isfinite(values).any() else math.nan,
                         "std": float(np.nanstd(values)) if np.isfinite(values).any() else math.nan,
                         "seed_mean": seed_mean, "ci_low": lo, "ci_high": hi,
                         "paper_mean": paper_mean, "paper_std": paper_std,
                         "no_leader": no_leader,
                         "per_seed": "; ".join(f"s{seed}: {m:.4g}±{0.0 if math.isnan(sd) else sd:.2g}"
                                               for seed, (m, sd) in per_seed.iterrows()),
                         "paper_outside_ci": bool(np.isfinite(paper_mean) and np.isfinite(lo)
                                                  and not lo <= paper_mean <= hi)})
    return pd.DataFrame(rows, columns=CELL_COLUMNS)


COMPARISON_COLUMNS = ["algo", "penetration", "metric", "comparison", "difference", "ci_low", "ci_high",
                      "seeds", "verdict"]


def comparison_table(data: Collected) -> pd.DataFrame:
    """DR - GR and DR - CR per (algo, penetration, metric): the difference of seed means with
    its 95 % Welch interval, the seeds each side has, and the verdict."""
    rows: list[dict] = []
    if not len(data.trials):
        return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)
    for (algo, pen), group in data.trials.groupby(["algo", "penetration"]):
        by_reward = dict(list(group.groupby("reward")))
        if "dr" not in by_reward:
            continue
        for metric in TABLE_METRICS:
            if metric not in group.columns:
                continue
            dr = seed_values(by_reward["dr"], metric)
            for other in ("gr", "cr"):
                if other not in by_reward:
                    continue
                x = seed_values(by_reward[other], metric)
                diff, lo, hi = difference_interval(dr, x)
                rows.append({"algo": algo, "penetration": float(pen), "metric": metric,
                             "comparison": f"dr-{other}", "difference": diff, "ci_low": lo, "ci_high": hi,
                             "seeds": f"{len(dr)} vs {len(x)}",
                             "verdict": judged(lo, hi, HIGHER_IS_BETTER[metric])})
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


def smoothed(series: pd.Series, window: int) -> pd.Series:
    """Rolling mean over ``window`` episodes; NaN until ``window`` episodes have been played, so
    the first noisy episodes never count as a level reached. Episodes without a value (no CAV
    ended in them: common at low penetration) are skipped, a window needing half its episodes
    with one: a full-window rule would blank every window that holds a single such episode."""
    window = max(1, window)
    mean = series.rolling(window, min_periods=max(1, window // 2)).mean()
    mean.iloc[:window - 1] = np.nan
    return mean


def first_reaching(curve: pd.Series, level: float) -> float:
    reached = curve.index[curve.to_numpy() >= level]
    return float(reached[0]) if len(reached) else math.nan


def convergence_episodes(data: Collected, window: int, threshold: float = 60.0) -> pd.DataFrame:
    """Per run (algo, penetration, reward, seed): episodes until the smoothed training success
    first reaches ``threshold`` % (common to every cell), and until it first reaches 90 % of
    its own final level (the mean of its last 10 %); NaN where it never does."""
    rows = []
    for (algo, pen, reward, seed), progress in sorted(data.curves.items(), key=lambda kv: kv[0]):
        curve = smoothed(progress.set_index("episode")["success_rate"], window).dropna()
        if not len(curve):
            continue
        final = float(curve.iloc[-max(1, len(curve) // 10):].mean())
        rows.append({"algo": algo, "penetration": pen, "reward": reward, "seed": seed,
                     "threshold": threshold, "episodes_to_threshold": first_reaching(curve, threshold),
                     "final_success": final, "episodes_to_90pct_final": first_reaching(curve, 0.9 * final)})
    return pd.DataFrame(rows, columns=["algo", "penetration", "reward", "seed", "threshold",
                                       "episodes_to_threshold", "final_success", "episodes_to_90pct_final"])


def detrended_variability(curve: pd.Series) -> float:
    """Std of the last half of a smoothed curve around its least-squares line."""
    tail = curve.iloc[len(curve) // 2:]
    if len(tail) < 3:
        return math.nan
    x, y = tail.index.to_numpy(dtype=float), tail.to_numpy(dtype=float)
    slope, intercept = np.polyfit(x, y, 1)
    return float(np.std(y - (slope * x + intercept), ddof=1))


def stability(data: Collected, window: int, column: str = "success_rate") -> pd.DataFrame:
    """Per run (algo, penetration, reward, seed): the detrended variability of its smoothed
    training ``column`` over the last half of training (lower: more stable)."""
    rows = [{"algo": a, "penetration": p, "reward": r, "seed": s,
             "variability": detrended_variability(smoothed(c.set_index("episode")[column], window).dropna())}
            for (a, p, r, s), c in sorted(data.curves.items(), key=lambda kv: kv[0])]
    return pd.DataFrame(rows, columns=["algo", "penetration", "reward", "seed", "variability"])


def mean_interval(values: np.ndarray) -> tuple[float, float, float]:
    """Mean over seeds with a 95 % Student-t interval (NaN bounds with fewer than 2 seeds)."""
    from scipy import stats as st

    values = values[np.isfinite(values)]
    if not len(values):
        return math.nan, math.nan, math.nan
    mean = float(values.mean())
    if len(values) < 2:
        return mean, math.nan, math.nan
    half = float(st.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values)))
    return mean, mean - half, mean + half


LONG_RUN_COLUMNS = ["algo", "penetration", "reward", "seed", "status", "episodes", "episodes_to_threshold",
                    "final_success", "greedy_success", "greedy_collisions_per_cav"]


def long_run_table(data: Collected, window: int, threshold: float = 60.0,
                   training: tuple[tuple[str, float, str, int], ...] = ()) -> pd.DataFrame:
    """Per long run: its episodes, when its smoothed training success first reached
    ``threshold`` (NaN: never, the question being whether GR and CR take off at all), its final
    training level (so far, for the ``training`` ones: still running), and its evaluated
    model's greedy success and collisions (mean over trials)."""
    timing = convergence_episodes(data, window, threshold)
    budgets = pd.DataFrame([{"algo": a, "penetration": p, "reward": r, "seed": s,
                             "episodes": int(c["episode"].max())} for (a, p, r, s), c in data.curves.items()],
                           columns=["algo", "penetration", "reward", "seed", "episodes"])
    keys = ["algo", "penetration", "reward", "seed"]
    table = budgets.merge(timing.drop(columns=["threshold", "episodes_to_90pct_final"]), on=keys, how="left")
    table["status"] = ["training" if tuple(k) in training else "finished"
                       for k in table[keys].itertuples(index=False)]
    if len(data.trials):
        greedy = (data.trials.groupby(keys)[["success_rate", "collisions_per_cav"]].mean().reset_index()
                  .rename(columns={"success_rate": "greedy_success",
                                   "collisions_per_cav": "greedy_collisions_per_cav"}))
        table = table.merge(greedy, on=keys, how="left")
    order = {"gr": 0, "cr": 1, "dr": 2}
    table = table.reindex(columns=LONG_RUN_COLUMNS)
    return table.sort_values(keys, key=lambda c: c.map(order) if c.name == "reward" else c,
                             ignore_index=True)
