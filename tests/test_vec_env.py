"""The slot vector env: flags at episode ends and exits, masks reaching the algorithms,
empty slots kept out of policy gradients and replay."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnvWrapper

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import build_model, default_hyperparams
from sb3_diffrew.common.masks import active_rows
from sb3_diffrew.vec.stack import MaskInObservation
from sb3_diffrew.vec.vec_env import make_vec_env

CFG = HighwayConfig(penetration=1.0, warmup_steps=100)


@pytest.fixture
def venv():
    env = make_vec_env(CFG, "dr", n_envs=1)
    env.seed(0)
    yield env
    env.close()


def random_legal(masks, rng):
    return np.array([rng.choice(np.flatnonzero(m)) for m in masks])


def test_truncation_at_episode_end_and_termination_at_exit_under_the_vehicle_horizon():
    venv = make_vec_env(CFG, "dr", n_envs=1, horizon="vehicle")
    venv.seed(0)
    try:
        _check_ends(venv)
    finally:
        venv.close()


def _check_ends(venv):
    rng = np.random.default_rng(0)
    venv.reset()
    exits = 0
    for t in range(1, CFG.episode_steps + 1):
        _, _, dones, infos = venv.step(random_legal(venv.action_masks(), rng))
        truncated = np.array([i.get("TimeLimit.truncated", False) for i in infos])
        if t < CFG.episode_steps:
            assert not truncated.any()  # a vehicle leaving is a terminal step, not a time limit
            exits += int(dones.sum())
            for i in np.flatnonzero(dones):
                assert "exit" in infos[i]
        else:
            assert dones.all()
            assert truncated[[("exit" not in i) for i in infos]].all()
            assert all("terminal_observation" in i for i in infos)
            assert "episode_metrics" in infos[0]
    assert exits > 0


class LegalActionChecker(VecEnvWrapper):
    """Fails the run if an action that the masks forbid is ever sent to the env."""

    def __init__(self, venv):
        super().__init__(venv)
        self.n_seats, self.episode_steps, self.checked, self.occupied = venv.n_seats, venv.episode_steps, 0, 0

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions):
        masks = self.venv.action_masks()
        assert masks[np.arange(len(actions)), actions].all(), "a masked action was taken"
        self.checked += len(actions)
        self.occupied += int(active_rows(masks).sum())
        self.venv.step_async(actions)

    def step_wait(self):
        return self.venv.step_wait()

    def has_attr(self, name):
        return self.venv.has_attr(name)

    def env_method(self, name, *args, indices=None, **kwargs):
        return self.venv.env_method(name, *args, indices=indices, **kwargs)


@pytest.mark.parametrize("algo", ["ippo", "madqn"])
def test_masks_reach_the_algorithm_and_empty_slots_do_not_train(venv, algo):
    hp = default_hyperparams(algo)
    if algo == "ippo":
        hp.update(episodes_per_update=1, batch_size=64, n_epochs=1)
    else:
        hp.update(learning_starts_episodes=0.5, exploration_fraction=0.1)
    checked = LegalActionChecker(venv)
    algo_env = checked if algo == "ippo" else MaskInObservation(checked)  # as make_algo_env does
    model = build_model(algo, algo_env, hp, CFG.episode_steps, venv.n_seats, seed=0, device="cpu")
    model.learn(total_timesteps=2 * CFG.episode_steps * venv.num_envs)
    assert checked.checked > 0
    if algo == "ippo":
        buf = model.rollout_buffer
        batches = list(buf.get(64))
        samples = sum(len(b.actions) for b in batches)
        masks = np.concatenate([b.action_masks.numpy() for b in batches])
        assert active_rows(masks).all()  # only occupied slots reach the policy update
        assert 0 < samples < buf.buffer_size * buf.n_envs
        assert 0 < buf.active_share < 1
    else:
        rb = model.replay_buffer
        n = rb.size()
        assert n == checked.occupied  # every occupied decision, and nothing else
        assert 0 < n < model.num_timesteps  # far fewer than all slot-steps
        obs_dim = venv.observation_space.shape[0]
        assert np.abs(rb.observations[:n, 0, :obs_dim]).sum(axis=1).min() > 0  # no empty slot
        assert (rb.next_observations[:n, 0, obs_dim:].sum(axis=1) >= 1).all()  # next masks stored


def test_no_one_sample_minibatch_reaches_maskable_ppo():
    # sb3-contrib's MaskablePPO turns a one-sample minibatch into NaN advantages.
    import torch as th
    from gymnasium import spaces

    from sb3_diffrew.algos.mappo import ActiveSeatRolloutBuffer

    buf = ActiveSeatRolloutBuffer(5, spaces.Box(-1, 1, (3,)), spaces.Discrete(9), n_envs=2)
    for _ in range(5):  # 10 occupied samples; batches of 3 would leave a lone remainder
        buf.add(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros(2), np.zeros(2, bool),
                th.zeros(2), th.zeros(2), action_masks=np.ones((2, 9), bool))
    buf.compute_returns_and_advantage(th.zeros(2), np.zeros(2, bool))
    sizes = [len(b.actions) for b in buf.get(3)]
    assert sum(sizes) == 10 and min(sizes) >= 2


def test_rollout_with_one_occupied_sample_gives_no_one_sample_minibatch():
    # Found in a sweep: an episode in which a single CAV decided once crashed MAPPO (NaN logits).
    import torch as th
    from gymnasium import spaces

    from sb3_diffrew.algos.mappo import ActiveSeatRolloutBuffer

    buf = ActiveSeatRolloutBuffer(5, spaces.Box(-1, 1, (3,)), spaces.Discrete(9), n_envs=2)
    for step in range(5):
        masks = np.zeros((2, 9), bool)
        masks[1, :] = step == 3  # one occupied sample in the whole rollout
        buf.add(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros(2), np.zeros(2, bool),
                th.zeros(2), th.zeros(2), action_masks=masks)
    buf.compute_returns_and_advantage(th.zeros(2), np.zeros(2, bool))
    sizes = [len(b.actions) for b in buf.get(256)]
    assert sizes == [2]


def test_central_critic_actor_ignores_the_state_and_critic_reads_it():
    import torch as th
    from gymnasium import spaces

    from sb3_diffrew.algos.central_critic import CentralCriticPolicy

    obs_dim, state_dim = 5, 7
    policy = CentralCriticPolicy(spaces.Box(-1, 1, (obs_dim + state_dim,)), spaces.Discrete(9),
                                 lambda _: 1e-3, net_arch=[16, 16], actor_dim=obs_dim)
    x = th.randn(4, obs_dim + state_dim)
    y = x.clone()
    y[:, obs_dim:] += 5.0  # another global state, same own observations
    logits = [policy.get_distribution(v).distribution.logits for v in (x, y)]
    assert th.allclose(*logits)
    assert not th.allclose(policy.predict_values(x), policy.predict_values(y))


def test_a_seat_step_crosses_the_pipe_unchanged():
    # The worker sends its per-seat arrays packed into one buffer: they must arrive as they were.
    import json
    import pickle
    from multiprocessing.reduction import ForkingPickler

    from sb3_diffrew.vec.seats import SeatedEnv

    env = SeatedEnv(HighwayConfig(penetration=1.0, warmup_steps=100, episode_steps=30), "dr",
                        n_seats=8, with_state=True)
    try:
        out, rng = env.reset(seed=0), np.random.default_rng(0)
        for _ in range(35):  # through an episode's end (terminal observations, a summary)
            out = env.step(random_legal(out.masks, rng))
            back = pickle.loads(ForkingPickler.dumps(out))
            for name in ("obs", "rewards", "terminated", "truncated", "masks", "state", "acted"):
                sent, got = getattr(out, name), getattr(back, name)
                assert got.dtype == sent.dtype and np.array_equal(got, sent), name
            assert back.exits == out.exits
            assert json.dumps(back.summary, sort_keys=True) == json.dumps(out.summary, sort_keys=True)
            assert back.terminal_obs.keys() == out.terminal_obs.keys()
            assert np.isnan(back.team_reward) == np.isnan(out.team_reward)
    finally:
        env.close()


def test_copy_zero_in_this_process_simulates_what_a_worker_does():
    # train.py steps copy 0 in the learner process by default: same seed, same run.
    def rollout(env_in_learner: bool):
        env = make_vec_env(CFG, "dr", n_envs=2, env_in_learner=env_in_learner)
        env.seed(3)
        out = [env.reset()]
        try:
            for t in range(40):
                masks = env.action_masks()
                actions = np.array([np.flatnonzero(m)[t % m.sum()] for m in masks])
                obs, rewards, dones, _ = env.step(actions)
                out += [obs, rewards, dones]
        finally:
            env.close()
        return out

    here, workers = rollout(True), rollout(False)
    assert all(np.array_equal(a, b) for a, b in zip(here, workers))


@pytest.mark.parametrize("env_in_learner", [True, False])
def test_stepping_the_copies_in_groups_returns_the_whole_step_and_refuses_misuse(env_in_learner):
    """MAPPO's pipelined rollouts send and receive groups of copies; step_wait still returns
    every copy's step, the same as stepping all copies at once. Sending a copy that is still
    stepping, or receiving its next step before step_wait returned the last, is refused."""
    def rollout(grouped: bool):
        env = make_vec_env(CFG, "dr", n_envs=3, env_in_learner=env_in_learner)
        env.seed(5)
        out = [env.reset()]
        try:
            groups = env.copy_groups()
            # the workers, then copy 0 in this process; all in workers: two halves
            assert groups == ([[1, 2], [0]] if env_in_learner else [[0, 1], [2]])
            for t in range(30):
                masks = env.action_masks()
                actions = np.array([np.flatnonzero(m)[t % m.sum()] for m in masks])
                if not grouped:
                    out += list(env.step(actions)[:3])
                    continue
                for copies in groups:
                    env.send_copies(copies, actions[env.seat_rows(copies)])
                obs, masks_1 = env.receive_copies(groups[0])
                assert np.array_equal(masks_1, env.action_masks()[env.seat_rows(groups[0])])
                step = env.step_wait()
                assert np.array_equal(obs, step[0][env.seat_rows(groups[0])])
                out += list(step[:3])
            env.send_copies(groups[0], np.full(len(env.seat_rows(groups[0])), 4))
            with pytest.raises(RuntimeError, match="while stepping"):
                env.send_copies(groups[0], np.full(len(env.seat_rows(groups[0])), 4))
            env.receive_copies(groups[0])
            with pytest.raises(RuntimeError, match="not sent this step"):
                env.step_wait()  # the other group was never sent this step's actions
            with pytest.raises(RuntimeError, match="was not sent a step"):
                env.receive_copies(groups[1])
            with pytest.raises(RuntimeError, match="before step_wait"):
                env.send_copies(groups[0], np.full(len(env.seat_rows(groups[0])), 4))
                env.receive_copies(groups[0])
        finally:
            env.close()
        return out

    grouped, whole = rollout(True), rollout(False)
    assert all(np.array_equal(a, b) for a, b in zip(grouped, whole, strict=True))


@pytest.mark.parametrize("env_in_learner", [True, False])
def test_reset_drains_a_group_sent_again_before_step_wait(env_in_learner):
    """A rollout interrupted after a group was received and sent its next step: reset()
    drops that step too, so no stale reply is left in a pipe and the copies run on as a
    fresh VecEnv with the same seed does."""
    def run(interrupted: bool):
        env = make_vec_env(CFG, "dr", n_envs=3, env_in_learner=env_in_learner)
        try:
            env.reset()
            if interrupted:
                groups, keep = env.copy_groups(), np.full(env.num_envs, 4)
                for copies in groups:
                    env.send_copies(copies, keep[env.seat_rows(copies)])
                env.receive_copies(groups[0])
                env.send_copies(groups[0], keep[env.seat_rows(groups[0])])  # in flight again
            env.seed(7)
            out = [env.reset()]
            for _ in range(10):
                out += list(env.step(np.full(env.num_envs, 4))[:3])
            return out
        finally:
            env.close()

    assert all(np.array_equal(a, b) for a, b in zip(run(True), run(False), strict=True))
