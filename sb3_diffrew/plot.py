"""Figure 3-style training curves from the runs' TensorBoard logs.

    python -m sb3_diffrew.plot runs/* --out curves.png [--smooth 20]

One panel per (algorithm, penetration); one line per reward: the mean team return over the
seeds against episodes (log x axis), the band spanning the seeds' min and max. DR has its own
(left) y axis, GR and CR share the right one; CR's return is drawn with its centering added
back, so it compares with GR, as in the paper.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from .run import find_run_dir, load_config  # noqa: E402

TAG = "charts/base_return"  # team return, CR's with its centering added back (as the paper)
COLOURS = {"gr": "tab:blue", "cr": "tab:orange", "dr": "tab:green"}


def read_curve(run_dir: Path, tag: str = TAG) -> pd.Series:
    acc = EventAccumulator(str(Path(run_dir) / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags().get("scalars", []):
        raise ValueError(f"{run_dir} has no TensorBoard scalar {tag!r}")
    events = acc.Scalars(tag)
    series = pd.Series([e.value for e in events], index=[e.step for e in events], dtype=float)
    return series[~series.index.duplicated(keep="last")].sort_index()


def group_runs(paths: list[Path]) -> dict[tuple[str, float], dict[str, list[pd.Series]]]:
    groups: dict[tuple[str, float], dict[str, list[pd.Series]]] = defaultdict(lambda: defaultdict(list))
    for path in paths:
        run_dir = find_run_dir(path)
        cfg = load_config(run_dir)
        groups[(cfg.algo, cfg.scenario.penetration)][cfg.reward].append(read_curve(run_dir))
    return groups


def _band(curves: list[pd.Series], smooth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    frame = pd.concat(curves, axis=1).sort_index().interpolate(limit_area="inside")
    frame = frame.rolling(smooth, min_periods=1).mean()
    return frame.index.to_numpy(), frame.mean(axis=1).to_numpy(), frame.min(axis=1).to_numpy(), \
        frame.max(axis=1).to_numpy()


def plot_runs(paths: list[Path], out: Path, smooth: int = 20) -> Path:
    groups = group_runs(paths)
    keys = sorted(groups)
    fig, axes = plt.subplots(1, len(keys), figsize=(5.5 * len(keys), 4), squeeze=False)
    for ax_dr, key in zip(axes[0], keys):
        ax_other = ax_dr.twinx()
        for reward, curves in sorted(groups[key].items()):
            ax = ax_dr if reward == "dr" else ax_other
            x, mean, low, high = _band(curves, smooth)
            seeds = f"{len(curves)} seed" + ("" if len(curves) == 1 else "s")
            ax.plot(x, mean, color=COLOURS.get(reward), label=f"{reward.upper()} ({seeds})")
            ax.fill_between(x, low, high, color=COLOURS.get(reward), alpha=0.2)
        ax_dr.set_xscale("log")
        ax_dr.set_xlabel("episode")
        ax_dr.set_ylabel("DR team return")
        ax_other.set_ylabel("GR / CR team return")
        ax_dr.set_title(f"{key[0].upper()}, penetration {100 * key[1]:.0f}%")
        lines = ax_dr.get_legend_handles_labels()
        more = ax_other.get_legend_handles_labels()
        ax_dr.legend(lines[0] + more[0], lines[1] + more[1], loc="lower right")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--out", type=Path, default=Path("training_curves.png"))
    p.add_argument("--smooth", type=int, default=20, help="rolling mean window in episodes")
    args = p.parse_args(argv)
    print(plot_runs(args.runs, args.out, args.smooth))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
