"""CR's centering: one estimate in the learner process for all env copies, saved and
restored exactly with the checkpoints."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_training import run_train

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import default_hyperparams, make_algo_env
from sb3_diffrew.cli import train
from sb3_diffrew.rewards import RewardCentering, RewardConfig
from sb3_diffrew.vec.centering import VecRewardCentering


def test_all_copies_feed_one_estimate_in_the_learner():
    cfg = RewardConfig(cr_mode="simple", cr_beta=0.05)
    hp = {**default_hyperparams("ippo"), "normalize_reward": False}  # the centered rewards bare
    venv = make_algo_env("ippo", hp, HighwayConfig(penetration=1.0), "cr", cfg, n_envs=2, n_seats=8)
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


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cr_is_gr_minus_one_r_bar_on_every_team_step_with_any_number_of_copies(n_envs):
    """The paper's CR (oracle) as a shift: on every step where the team is paid, every copy's
    centered reward is its GR minus the same r_bar, the one held before the step (an episode
    that ends in the step moves r_bar only after every copy is centered), and r_bar becomes
    the mean GR per step of the last ``cr_window`` finished episodes of all copies."""
    cfg = RewardConfig(cr_mode="oracle", cr_window=3)
    hp = {**default_hyperparams("ippo"), "normalize_reward": False}
    venv = make_algo_env("ippo", hp, HighwayConfig(penetration=1.0, episode_steps=20), "cr", cfg,
                         n_envs=n_envs, n_seats=8)
    rng = np.random.default_rng(0)
    venv.seed(0)
    venv.reset()
    running, finished = [[0.0, 0] for _ in range(n_envs)], []
    shifted = 0
    try:
        for _ in range(80):  # 4 episodes of every copy
            r_bar = venv.get_reward_state()["r_bar"]
            masks = venv.action_masks()
            _, rewards, _, _ = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            team, acted = venv.venv.team_rewards()
            for c, reward in enumerate(team):
                if not math.isnan(reward):
                    rows = slice(c * 8, (c + 1) * 8)
                    assert np.allclose(rewards[rows][acted[rows]], np.float32(reward - r_bar))
                    shifted += int(r_bar != 0.0)
                    running[c][0] += reward
                    running[c][1] += 1
            for c in np.flatnonzero(venv.venv.episode_ends()).tolist():
                if running[c][1]:
                    finished = [*finished, tuple(running[c])][-3:]
                running[c] = [0.0, 0]
            if finished:
                expected = sum(t for t, _ in finished) / sum(n for _, n in finished)
                assert math.isclose(venv.get_reward_state()["r_bar"], expected, rel_tol=1e-12)
    finally:
        venv.close()
    assert len(finished) == 3 and shifted > 0


def test_the_estimate_round_trips_exactly_through_save_and_resume(tmp_path):
    run = run_train(tmp_path, "ippo", "cr", episodes=2, extra=["--n-envs", "2"])
    side = json.loads(sorted((run / "checkpoints").glob("ep_*.json"))[-1].read_text())
    assert side["reward_state"]["updates"] > 0
    assert train.main(["--resume", str(run), "--no-progress"]) == 0  # nothing left to train
    after = json.loads((run / "final.json").read_text())
    assert after["reward_state"] == side["reward_state"]
    venv = make_algo_env("ippo", default_hyperparams("ippo"), HighwayConfig(), "cr",
                         RewardConfig(), reward_state=side["reward_state"], training=False)
    try:
        assert venv.get_reward_state() == side["reward_state"]
    finally:
        venv.close()


def test_mappo_return_scaling_shrinks_rewards_and_round_trips_through_resume(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    side = json.loads(sorted((run / "checkpoints").glob("ep_*.json"))[-1].read_text())
    scaling = side["return_scaling"]
    assert scaling["count"] > 0 and scaling["var"] > 1.0  # DR's raw returns are large
    assert train.main(["--resume", str(run), "--no-progress"]) == 0
    assert json.loads((run / "final.json").read_text())["return_scaling"] == scaling
    venv = make_algo_env("ippo", default_hyperparams("ippo"), HighwayConfig(penetration=1.0),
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


def test_return_scaling_gives_sb3s_vecnormalize_rewards_and_statistics():
    """VecReturnScaling's lean step_wait (no observation copies) against SB3's VecNormalize
    with norm_obs=False on the same seeded run: the same rewards, flags, observations,
    terminal observations and running statistics."""
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_diffrew.vec.centering import VecReturnScaling
    from sb3_diffrew.vec.vec_env import make_vec_env

    cfg = HighwayConfig(penetration=0.5, episode_steps=40)
    ours = VecReturnScaling(make_vec_env(cfg, "dr", n_envs=1, n_seats=4), gamma=0.98)
    sb3 = VecNormalize(make_vec_env(cfg, "dr", n_envs=1, n_seats=4), norm_obs=False,
                       norm_reward=True, gamma=0.98)
    try:
        for venv in (ours, sb3):
            venv.seed(2)
            venv.reset()
        rng, ends, largest = np.random.default_rng(0), 0, 0.0
        for _ in range(120):
            masks = ours.venv.action_masks()
            actions = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
            a, b = ours.step(actions), sb3.step(actions)
            largest = max(largest, float(np.abs(a[1]).max()))
            for x, y in zip(a[:3], b[:3]):
                assert np.array_equal(x, y) and x.dtype == y.dtype
            for info_a, info_b in zip(a[3], b[3]):
                assert info_a.keys() == info_b.keys()
                if "terminal_observation" in info_a:
                    ends += 1
                    assert np.array_equal(info_a["terminal_observation"], info_b["terminal_observation"])
        assert ends and largest > 0.1  # episode ends and real rewards were compared
        assert (ours.ret_rms.mean, ours.ret_rms.var, ours.ret_rms.count) == \
            (sb3.ret_rms.mean, sb3.ret_rms.var, sb3.ret_rms.count)
    finally:
        ours.close()
        sb3.close()


def test_episode_ends_travel_as_data_and_the_centering_never_mutates_the_envs_summary():
    """Control reads ``episode_ends()`` (a copy's episode ended with the last step), not the
    presence of a logging dict; CR's wrapper hands on a new summary with its centering and
    leaves the one it was given as it was."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class Probe(VecEnvWrapper):  # records what the env below hands up, untouched by the centering
        seen: list = []

        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            out = self.venv.step_wait()
            Probe.seen.append((out[3], self.venv.episode_ends()))
            return out

    from sb3_diffrew.vec.vec_env import make_vec_env

    base = make_vec_env(HighwayConfig(penetration=1.0, episode_steps=10), "gr", RewardConfig(), n_envs=1,
                        n_seats=8, env_in_learner=True)
    venv = VecRewardCentering(Probe(base), RewardConfig())
    rng = np.random.default_rng(0)
    venv.seed(0)
    venv.reset()
    try:
        for _ in range(20):
            masks = venv.action_masks()
            _, _, _, infos = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            given, ends = Probe.seen[-1]
            assert bool(ends[0]) == ("episode_metrics" in given[0])  # the data and the summary agree
            if ends[0]:
                assert "centering" in infos[0]["episode_metrics"]["components"]
                assert "centering" not in given[0]["episode_metrics"]["components"]  # not mutated
    finally:
        venv.close()
    assert sum(bool(e[0]) for _, e in Probe.seen) == 2  # 20 steps: two 10-step episodes
