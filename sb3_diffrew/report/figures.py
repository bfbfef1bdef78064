"""Figure 3 from ``progress.csv``: one panel per (algorithm, penetration), episodes on a log
axis, the seeds' mean with a 95 % confidence band (Student t over seeds).

Returns: DR on the left axis, GR and CR on the right one (their returns are not on one
scale; the paper does the same). Success rate and collisions per CAV: one axis for all three
rewards, since those compare across rewards."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats  # noqa: E402

from .collect import Collected  # noqa: E402
from .stats import smoothed  # noqa: E402

COLOURS = {"gr": "tab:blue", "cr": "tab:orange", "dr": "tab:green"}
LABELS = {"team_return": "team return", "base_return": "team return (CR bias-corrected)",
          "success_rate": "success rate (%)",
          "collisions_per_cav": "collisions per CAV"}
MAX_POINTS = 400  # log-spaced episodes drawn per curve
BOUNDS = {"success_rate": (0.0, 100.0), "collisions_per_cav": (0.0, np.inf)}


def band(curves: list[pd.Series]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    frame = pd.concat(curves, axis=1).sort_index()
    picks = np.unique(np.geomspace(1, len(frame), min(MAX_POINTS, len(frame))).astype(int) - 1)
    frame = frame.iloc[picks]
    mean = frame.mean(axis=1).to_numpy()
    n = frame.notna().sum(axis=1).to_numpy()
    sem = frame.std(axis=1, ddof=1).to_numpy() / np.sqrt(np.maximum(n, 1))
    half = np.where(n > 1, stats.t.ppf(0.975, np.maximum(n - 1, 1)) * sem, 0.0)
    return frame.index.to_numpy(), mean, mean - half, mean + half


def _draw(ax, data: Collected, algo: str, pen: float, reward: str, column: str, window: int) -> bool:
    curves = [smoothed(c.set_index("episode")[column], window)
              for (a, p, r, _), c in data.curves.items() if (a, p, r) == (algo, pen, reward)]
    if not curves:
        return False
    x, mean, lo, hi = band(curves)
    low, high = BOUNDS.get(column, (-np.inf, np.inf))  # a band never leaves the metric's range
    lo, hi = np.clip(lo, low, high), np.clip(hi, low, high)
    seeds = f"{len(curves)} seed" + ("" if len(curves) == 1 else "s")
    ax.plot(x, mean, color=COLOURS.get(reward), label=f"{reward.upper()} ({seeds})")
    ax.fill_between(x, lo, hi, color=COLOURS.get(reward), alpha=0.2, linewidth=0)
    return True


def figure(data: Collected, column: str, out: Path, window: int) -> Path:
    panels = sorted({(a, p) for a, p, _, _ in data.curves})
    algos = sorted({a for a, _ in panels})
    pens = sorted({p for _, p in panels})
    fig, axes = plt.subplots(len(algos), len(pens), figsize=(4.2 * len(pens), 3.2 * len(algos)),
                             squeeze=False)
    for i, algo in enumerate(algos):
        for j, pen in enumerate(pens):
            ax = axes[i][j]
            ax.set_xscale("log")
            ax.set_title(f"{algo.upper()}, penetration {pen:g}")
            if column in ("team_return", "base_return"):
                right = ax.twinx()
                drawn = [_draw(ax, data, algo, pen, "dr", column, window),
                         *(_draw(right, data, algo, pen, r, column, window) for r in ("gr", "cr"))]
                ax.set_ylabel("DR return", color=COLOURS["dr"])
                right.set_ylabel("GR / CR return")
                handles = ax.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
            else:
                drawn = [_draw(ax, data, algo, pen, r, column, window) for r in ("gr", "cr", "dr")]
                ax.set_ylabel(LABELS[column])
                handles = ax.get_legend_handles_labels()[0]
            if not any(drawn):
                ax.text(0.5, 0.5, "no runs", ha="center", transform=ax.transAxes)
            elif handles:
                ax.legend(handles=handles, fontsize=7, loc="best")
            ax.set_xlabel("episode")
    fig.suptitle(f"Training {LABELS[column]}\nmean over seeds, 95 % CI, rolling mean of {window} episodes",
                 fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
