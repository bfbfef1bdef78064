"""The report's judgement: convergence, stability and verdicts, on training curves whose
answer is known."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from sb3_diffrew.report.claims import cell_verdict, converges_faster, dr_more_stable, summary_line
from sb3_diffrew.report.collect import Collected
from sb3_diffrew.report.stats import (
    cell_table,
    comparison_table,
    convergence_episodes,
    detrended_variability,
    difference_interval,
    judged,
    mean_interval,
    seed_values,
    smoothed,
)


def curves(success_by_reward: dict[str, list[np.ndarray]]) -> Collected:
    data = {}
    for reward, seeds in success_by_reward.items():
        for seed, success in enumerate(seeds):
            data["ippo", 0.5, reward, seed] = pd.DataFrame({
                "episode": np.arange(1, len(success) + 1), "success_rate": success,
                "team_return": success, "collisions_per_cav": 0.0})
    return Collected(pd.DataFrame(), data, pd.DataFrame(columns=["algo", "penetration", "reward", "seed"]))


def ramp(reach_at: int, n: int = 400, top: float = 80.0) -> np.ndarray:
    return np.minimum(top, top * np.arange(1, n + 1) / reach_at)


def test_a_full_window_is_needed_so_a_lucky_first_episode_is_no_convergence():
    lucky = np.r_[100.0, np.zeros(99)]
    assert math.isnan(smoothed(pd.Series(lucky), 10).iloc[0])
    table = convergence_episodes(curves({"dr": [lucky]}), window=10, threshold=60.0)
    assert math.isnan(table["episodes_to_threshold"].iloc[0])


def test_episodes_without_a_success_value_do_not_blank_the_smoothed_curve():
    """At 25 % penetration a third of the episodes end no CAV (success NaN): the curve is the
    mean of the episodes that have a value, so the run's convergence can still be timed."""
    success = pd.Series(np.where(np.arange(200) % 3 == 0, np.nan, 80.0))
    curve = smoothed(success, 10)
    assert curve.iloc[:9].isna().all() and (curve.iloc[9:] == 80.0).all()
    assert math.isnan(smoothed(pd.Series(np.r_[np.full(6, np.nan), 90.0, np.full(3, np.nan)]), 10).iloc[-1])
    table = convergence_episodes(curves({"dr": [success.to_numpy()]}), window=10, threshold=60.0)
    assert table["episodes_to_threshold"].iloc[0] == 10


def test_convergence_is_timed_to_a_common_level_and_to_the_runs_own_final_level():
    # DR reaches 60 % at 150, GR at 300; CR plateaus at 40 % (never 60 %) but fast (90 % of it at 45)
    data = curves({"dr": [ramp(200), ramp(200)], "gr": [ramp(400), ramp(400)],
                   "cr": [ramp(50, top=40.0), ramp(50, top=40.0)]})
    table = convergence_episodes(data, window=1, threshold=60.0).set_index(["reward", "seed"])
    assert table.loc[("dr", 0), "episodes_to_threshold"] == 150
    assert table.loc[("gr", 0), "episodes_to_threshold"] == 300
    assert math.isnan(table.loc[("cr", 0), "episodes_to_threshold"])
    assert table.loc[("cr", 0), "episodes_to_90pct_final"] == 45
    common, own = converges_faster(data, window=1, threshold=60.0)
    # identical seeds: a zero-width interval, 150 against 300 and against CR's "never" (>= 400)
    assert common["verdict"] == "1 supported of 1 cells"
    assert own["verdict"] == "1 contradicted of 1 cells"  # CR is quicker to its own plateau


def test_a_rising_curve_is_not_unstable_but_an_oscillating_one_is():
    x = np.arange(400, dtype=float)
    rising = pd.Series(0.2 * x)
    wobbly = pd.Series(40.0 + 10.0 * np.sin(x / 10.0))
    assert detrended_variability(rising) < 1e-9
    assert detrended_variability(wobbly) > 5.0
    data = curves({"dr": [0.2 * x], "gr": [40.0 + 10.0 * np.sin(x / 10.0)], "cr": [0.1 * x + np.sin(x)]})
    # one seed a reward: no interval, so no verdict either way
    assert dr_more_stable(data, window=1)["verdict"] == "1 untestable of 1 cells"
    wobbles = [10.0 * np.sin(x / 10.0), 10.2 * np.sin(x / 10.0)]
    two = curves({"dr": [0.2 * x, 0.2 * x + 1], "gr": [40.0 + w for w in wobbles],
                  "cr": [0.1 * x + w / 2 for w in wobbles]})
    assert dr_more_stable(two, window=1)["verdict"] == "1 supported of 1 cells"


def test_verdicts_are_counts_of_four_kinds_and_ties_are_not_losses():
    assert judged(0.5, 2.0, True) == "supported" and judged(-2.0, -0.5, True) == "contradicted"
    assert judged(-1.0, 1.0, True) == "undecided"  # a tie, or too few seeds to tell: not a loss
    assert judged(-2.0, -0.5, False) == "supported"  # lower is better (lane changes, collisions)
    assert judged(math.nan, math.nan, True) == "untestable"
    assert cell_verdict(["supported", "undecided"]) == "undecided"
    assert cell_verdict(["supported", "contradicted"]) == "contradicted"
    assert cell_verdict(["supported", "untestable"]) == "untestable"
    assert summary_line(["supported"] * 11 + ["undecided"]) == "11 supported, 1 undecided of 12 cells"


def trials_frame(rng, truth: dict[str, float], seeds: int, trials: int = 3, seed_sd: float = 5.0,
                 trial_sd: float = 3.0) -> pd.DataFrame:
    """Evaluations of known truths: each seed's model has its own level around the reward's
    truth (seed_sd), and its trials scatter around that level (trial_sd)."""
    rows = []
    for reward, mu in truth.items():
        for seed in range(seeds):
            level = mu + rng.normal(0.0, seed_sd)
            for trial in range(trials):
                rows.append({"algo": "mappo", "penetration": 0.5, "reward": reward, "seed": seed,
                             "trial": trial, "success_rate": level + rng.normal(0.0, trial_sd),
                             "run": f"{seed}"})
    return pd.DataFrame(rows)


def test_the_nominal_95_percent_interval_covers_the_truth_93_to_97_percent_of_the_time():
    """3 seeds x 3 trials of known truths, 2000 times: the cell's interval over seeds covers the
    reward's truth, and the interval of DR - GR covers the true difference, 93-97 % of the time
    (resampling trials as if they were seeds gave 68 %)."""
    rng = np.random.default_rng(0)
    truth = {"dr": 80.0, "gr": 50.0}
    cell_hits = diff_hits = 0
    sims = 2000
    for _ in range(sims):
        frame = trials_frame(rng, truth, seeds=3)
        _, lo, hi = mean_interval(seed_values(frame[frame["reward"] == "dr"], "success_rate"))
        cell_hits += lo <= truth["dr"] <= hi
        _, lo, hi = difference_interval(seed_values(frame[frame["reward"] == "dr"], "success_rate"),
                                        seed_values(frame[frame["reward"] == "gr"], "success_rate"))
        diff_hits += lo <= truth["dr"] - truth["gr"] <= hi
    assert 0.93 <= cell_hits / sims <= 0.97
    assert 0.93 <= diff_hits / sims <= 0.97


def test_one_seed_gives_no_interval_no_mismatch_mark_and_no_verdict():
    rng = np.random.default_rng(1)
    frame = trials_frame(rng, {"dr": 80.0, "gr": 50.0, "cr": 40.0}, seeds=1)
    grid = frame[["algo", "penetration", "reward", "seed"]].drop_duplicates()
    data = Collected(frame, {}, grid, protocol={(3, 50)})
    cells = cell_table(data)
    success = cells[cells["metric"] == "success_rate"]
    assert success["ci_low"].isna().all() and not success["paper_outside_ci"].any()
    verdicts = comparison_table(data)
    assert set(verdicts[verdicts["metric"] == "success_rate"]["verdict"]) == {"untestable"}
