"""CR's centering: one estimate in the learner process for all env copies, saved and
restored exactly with the checkpoints."""

from __future__ import annotations

import json
import math

import numpy as np
from test_training import run_train

import train
from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import default_hyperparams, make_algo_env
from sb3_diffrew.centering import VecRewardCentering
from sb3_diffrew.rewards import RewardCentering, RewardConfig


def test_all_copies_feed_one_estimate_in_the_learner():
    cfg = RewardConfig(cr_beta=0.05)
    hp = {**default_hyperparams("mappo"), "normalize_reward": False}  # the centered rewards bare
    venv = make_algo_env("mappo", hp, HighwayConfig(penetration=1.0), "cr", cfg, n_envs=2, n_seats=8)
    assert isinstance(venv, VecRewardCentering)
    reference = RewardCentering(cfg.cr_mode, cfg.cr_beta, cfg.cr_offset, cfg.cr_initial)
    rng = np.random.default_rng(0)
    venv.seed(0)
    venv.reset()
    fed = np.zeros(2)
    try:
        for _ in range(200):
            masks = venv.action_masks()
            _, rewards, _, _ = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            team, acted = venv.venv.team_rewards()
            for c, reward in enumerate(team):  # copy 0 then copy 1, as the wrapper does
                if not math.isnan(reward):
                    centered = reference(reward)
                    fed[c] += 1
                    assert np.allclose(rewards[c * 8:(c + 1) * 8][acted[c * 8:(c + 1) * 8]], centered)
    finally:
        venv.close()
    assert (fed > 0).all()  # both copies' rewards reached the one estimate
    assert venv.get_reward_state() == reference.state_dict()
    assert venv.get_reward_state()["updates"] == fed.sum()


def test_the_estimate_round_trips_exactly_through_save_and_resume(tmp_path):
    run = run_train(tmp_path, "mappo", "cr", episodes=2, extra=["--n-envs", "2"])
    side = json.loads(sorted((run / "checkpoints").glob("ep_*.json"))[-1].read_text())
    assert side["reward_state"]["updates"] > 0
    assert train.main(["--resume", str(run), "--no-progress"]) == 0  # nothing left to train
    after = json.loads((run / "final.json").read_text())
    assert after["reward_state"] == side["reward_state"]
    venv = make_algo_env("mappo", default_hyperparams("mappo"), HighwayConfig(), "cr",
                         RewardConfig(), reward_state=side["reward_state"], training=False)
    try:
        assert venv.get_reward_state() == side["reward_state"]
    finally:
        venv.close()


def test_mappo_return_scaling_shrinks_rewards_and_round_trips_through_resume(tmp_path):
    run = run_train(tmp_path, "mappo", "dr", episodes=2)
    side = json.loads(sorted((run / "checkpoints").glob("ep_*.json"))[-1].read_text())
    scaling = side["return_scaling"]
    assert scaling["count"] > 0 and scaling["var"] > 1.0  # DR's raw returns are large
    assert train.main(["--resume", str(run), "--no-progress"]) == 0
    assert json.loads((run / "final.json").read_text())["return_scaling"] == scaling
    venv = make_algo_env("mappo", default_hyperparams("mappo"), HighwayConfig(penetration=1.0),
                         "dr", RewardConfig())
    try:
        venv.seed(0)
        venv.reset()
        seen = []
        for _ in range(200):
            _, rewards, _, _ = venv.step(np.full(venv.num_envs, 4))
            seen.append(np.abs(rewards).max())
        assert max(seen) <= 10.0  # scaled and clipped as SB3's VecNormalize does
    finally:
        venv.close()
