"""Learning checks (slow): IPPO (the paper's settings and the driver recipe), MADQN and QMIX +
DR at 50 % learn to change lanes, and their greedy policies beat the keep-lane reference by
far; IPPO's and MADQN's without colliding or weaving."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from envs.highway.config import HighwayConfig
from sb3_diffrew.cli import train
from sb3_diffrew.evaluation import evaluate_reference, evaluate_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_ippo_dr_greedy_policy_beats_keeping_the_lane(tmp_path):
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


@pytest.mark.slow
def test_the_driver_recipe_drives_like_sumos_driver_without_colliding(tmp_path):
    # Half the main job's budget (about 2 minutes alone here, 4.6 beside two runs): the
    # recipe's safe speed, decision interval, entry guard and yield, the decay over 2500.
    argv = ["--config", str(ROOT / "configs" / "driver.yaml"), "--episodes", "2500",
            "--set", "ent_coef_decay_episodes=2500", "--run-dir", str(tmp_path), "--run-name", "learn",
            "--no-progress"]
    assert train.main(argv) == 0
    trained = evaluate_run(tmp_path / "learn", trials=3, episodes=30, seed=500, show_progress=False)
    run_config = yaml.safe_load((tmp_path / "learn" / "config.yaml").read_text())
    scenario = HighwayConfig.from_dict(run_config["env"])  # keep drives the run's scenario
    keep = evaluate_reference("keep", scenario, trials=3, episodes=30, seed=500, show_progress=False)
    assert trained["success_rate_mean"] >= keep["success_rate_mean"] + 45.0, (trained, keep)
    assert 0.0 < trained["lc_freq_mean"] <= 15.0, trained  # SUMO's driver: about 5 per CAV-minute
    assert trained["collisions_per_cav_mean"] <= 0.02, trained


@pytest.mark.slow
def test_madqn_dr_with_a_lane_change_cost_drives_without_weaving(tmp_path):
    # 800 episodes: about 6 minutes here. Without the cost the greedy policy weaves (117-183
    # lane changes per CAV-minute, docs/learning.md); SUMO's driver makes about 5.
    argv = ["--algo", "madqn", "--episodes", "800", "--run-dir", str(tmp_path), "--run-name", "learn",
            "--no-progress", "--set", "normalize_reward=true", "--set", "reward.lane_change_cost=100"]
    assert train.main(argv) == 0
    trained = evaluate_run(tmp_path / "learn", trials=3, episodes=30, seed=500, show_progress=False)
    keep = evaluate_reference("keep", HighwayConfig(penetration=0.5), trials=3, episodes=30,
                              seed=500, show_progress=False)
    assert trained["success_rate_mean"] >= keep["success_rate_mean"] + 30.0, (trained, keep)
    assert 0.0 < trained["lc_freq_mean"] <= 25.0, trained
    assert trained["collisions_per_cav_mean"] <= 0.05


@pytest.mark.slow
def test_qmix_dr_with_a_lane_change_cost_beats_keeping_the_lane(tmp_path):
    # 1000 episodes: 17 minutes here beside two other runs. QMIX takes off later than MADQN
    # (docs/learning.md: 90-96 % greedy by 2000-3000 episodes), so at 1000 the margin is
    # smaller and its collisions are still falling.
    argv = ["--algo", "qmix", "--episodes", "1000", "--run-dir", str(tmp_path), "--run-name", "learn",
            "--no-progress", "--update-threads", "1", "--set", "normalize_reward=true",
            "--set", "reward.lane_change_cost=100"]
    assert train.main(argv) == 0
    trained = evaluate_run(tmp_path / "learn", trials=3, episodes=30, seed=500, show_progress=False)
    keep = evaluate_reference("keep", HighwayConfig(penetration=0.5), trials=3, episodes=30,
                              seed=500, show_progress=False)
    assert trained["success_rate_mean"] >= keep["success_rate_mean"] + 10.0, (trained, keep)
    assert trained["avg_speed_mean"] >= keep["avg_speed_mean"] + 5.0
    assert 0.0 < trained["lc_freq_mean"] <= 25.0, trained
    assert trained["collisions_per_cav_mean"] <= 0.25, trained
