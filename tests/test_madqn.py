"""MADQN on SB3's own DQN.train: the masks travel in the observation, so the TD target's max
runs over the next state's legal actions only, and greedy actions are legal."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from matrix_game import make_vec
from stable_baselines3.common.logger import configure

from sb3_diffrew.algos.madqn import MADQN
from sb3_diffrew.vec.stack import MaskInObservation, masks_in


def madqn() -> MADQN:
    model = MADQN("MlpPolicy", MaskInObservation(make_vec(copies=1)), learning_starts=0,
                  batch_size=8, buffer_size=100, policy_kwargs={"net_arch": [16]}, seed=0)
    model.set_logger(configure(None, []))
    return model


def fill(model: MADQN, next_mask: list[float]) -> None:
    """Transitions of two occupied seats whose next state allows ``next_mask``."""
    rng = np.random.default_rng(0)
    for _ in range(16):
        obs = np.concatenate([rng.normal(size=(2, 3)), np.ones((2, 2))], axis=1).astype(np.float32)
        nxt = np.concatenate([rng.normal(size=(2, 3)), np.tile(next_mask, (2, 1))], axis=1)
        model.replay_buffer.add(obs, nxt.astype(np.float32), np.array([[1], [0]]),
                                np.array([1.0, -1.0]), np.array([False, False]), [{}, {}])


def weights_after_one_update(next_mask: list[float], bump: float) -> list[th.Tensor]:
    model = madqn()
    fill(model, next_mask)
    with th.no_grad():  # make action 0 look best to the target network
        model.q_net_target.q_net[-1].bias[0] += bump
    np.random.seed(0)  # the same minibatch
    model.train(gradient_steps=1, batch_size=8)
    return [p.detach().clone() for p in model.q_net.parameters()]


def test_td_target_ignores_an_illegal_next_action():
    base = weights_after_one_update([0.0, 1.0], bump=0.0)
    bumped = weights_after_one_update([0.0, 1.0], bump=1e4)
    assert all(th.equal(a, b) for a, b in zip(base, bumped))
    # the same bump on a legal action changes the update: the check can fail
    legal = weights_after_one_update([1.0, 1.0], bump=1e4)
    assert not all(th.equal(a, b) for a, b in zip(weights_after_one_update([1.0, 1.0], 0.0), legal))


@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_never_picks_a_masked_action(deterministic):
    model = madqn()
    model.exploration_rate = 1.0
    rng = np.random.default_rng(1)
    for _ in range(100):
        masks = rng.random((2, 2)) > 0.5
        masks[np.arange(2), rng.integers(0, 2, 2)] = True
        obs = np.concatenate([rng.normal(size=(2, 3)), masks], axis=1).astype(np.float32)
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert masks_in(obs, 2)[np.arange(2), actions].all()


def test_exploration_draws_uniformly_among_the_legal_actions():
    from sb3_diffrew.common.masks import random_legal_actions

    np.random.seed(0)
    masks = np.zeros((40_000, 9), dtype=bool)
    masks[:, [0, 4, 7]] = True
    counts = np.bincount(random_legal_actions(masks), minlength=9) / len(masks)
    assert counts[[0, 4, 7]] == pytest.approx([1 / 3] * 3, abs=0.01)
    assert counts.sum() == pytest.approx(counts[[0, 4, 7]].sum())  # nothing illegal


def test_batched_replay_add_writes_what_sb3s_add_writes_row_by_row():
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    from sb3_diffrew.algos.madqn import ActiveSeatReplayBuffer

    n_act, dim = 3, 4 + 3
    obs_space, act_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32), spaces.Discrete(n_act)
    ours = ActiveSeatReplayBuffer(7, obs_space, act_space, device="cpu")
    reference = ReplayBuffer(7, obs_space, act_space, device="cpu", n_envs=1)
    rng = np.random.default_rng(0)
    for _ in range(6):  # 6 x up to 4 occupied seats: the 7-row buffer wraps around
        obs = rng.normal(size=(4, dim)).astype(np.float32)
        occupied = rng.random(4) < 0.7
        obs[:, -n_act:] = np.where(occupied[:, None], 1.0, np.eye(n_act)[1])  # empty: one action
        next_obs = rng.normal(size=(4, dim)).astype(np.float32)
        actions, rewards = rng.integers(0, n_act, 4), rng.normal(size=4).astype(np.float32)
        dones = rng.random(4) < 0.3
        infos = [{"TimeLimit.truncated": bool(d and rng.random() < 0.5)} for d in dones]
        ours.add(obs, next_obs, actions, rewards, dones, infos)
        for i in np.flatnonzero(occupied):
            reference.add(obs[i:i + 1], next_obs[i:i + 1], actions[i:i + 1], rewards[i:i + 1],
                          dones[i:i + 1], [infos[i]])
    assert (ours.pos, ours.full) == (reference.pos, reference.full) and ours.full
    for name in ActiveSeatReplayBuffer.ARRAYS:
        assert np.array_equal(getattr(ours, name), getattr(reference, name)), name


def test_numpy_greedy_actions_are_the_q_networks_legal_argmax():
    from gymnasium import spaces

    from sb3_diffrew.algos.madqn import MaskedDQNPolicy

    n_act, dim = 9, 12 + 9
    policy = MaskedDQNPolicy(spaces.Box(-np.inf, np.inf, (dim,), np.float32), spaces.Discrete(n_act),
                             lambda _: 1e-3, net_arch=[16, 16])
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(200, dim)).astype(np.float32)
    masks = rng.random((200, n_act)) < 0.5
    masks[:, 4] = True
    obs[:, -n_act:] = masks
    greedy = policy.greedy_actions(obs)
    assert np.array_equal(greedy, policy.predict(obs, deterministic=True)[0])
    assert masks[np.arange(200), greedy].all()


def test_madqn_trains_with_its_rewards_scaled(tmp_path):
    """normalize_reward for MADQN (beyond the paper): SB3's DQN stores what the VecNormalize it
    finds calls the original observations, so the scaling sits above the masks in the
    observation and the replay buffer keeps the masks."""
    from test_training import run_train

    run = run_train(tmp_path, "madqn", "dr", episodes=2, extra=["--set", "normalize_reward=true"])
    assert "normalize_reward: true" in (run / "config.yaml").read_text()
    assert (run / "final.safetensors").exists()
