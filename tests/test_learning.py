"""A learning check (slow): IPPO + DR at 50 % learns to change lanes, and its greedy policy
beats the keep-lane reference by far, without collisions."""

from __future__ import annotations

import pytest

from envs.highway.config import HighwayConfig
from sb3_diffrew.cli import train
from sb3_diffrew.evaluation import evaluate_reference, evaluate_run


@pytest.mark.slow
def test_mappo_dr_greedy_policy_beats_keeping_the_lane(tmp_path):
    # 1200 episodes: about 2.5 minutes here; the main job trains longer (README).
    argv = ["--algo", "ippo", "--episodes", "1200", "--run-dir", str(tmp_path), "--run-name", "learn",
            "--no-progress"]
    assert train.main(argv) == 0
    # 3 x 30 episodes: with CAVs entering at 5 m/s, `keep` finishes few CAVs per episode, and
    # 3 x 10 gave its success anywhere between about 30 and 55 %.
    trained = evaluate_run(tmp_path / "learn", trials=3, episodes=30, seed=500, show_progress=False)
    keep = evaluate_reference("keep", HighwayConfig(penetration=0.5), trials=3, episodes=30,
                              seed=500, show_progress=False)
    assert trained["success_rate_mean"] >= keep["success_rate_mean"] + 20.0, (trained, keep)
    assert trained["avg_speed_mean"] >= keep["avg_speed_mean"] + 5.0  # it learned to accelerate
    assert trained["lc_freq_mean"] > 0.0
    assert trained["collisions_per_cav_mean"] <= 0.05
