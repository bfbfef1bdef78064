"""Seats: the learner's rows follow the vehicles, without changing what the algorithms learn."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from matrix_game import TwoStepVecEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecFrameStack

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos.mappo import MAPPO
from sb3_diffrew.vec.seats import SeatedEnv


def drive(env: SeatedEnv, steps: int):
    """Keep speed and lane for ``steps`` decisions; yields each step's output and occupants."""
    out = env.reset(seed=0)
    for _ in range(steps):
        before = list(env._occupant)
        out = env.step(np.full(env.n_seats, 4))
        yield out, before, list(env._occupant)


def test_a_seat_changes_vehicle_only_through_an_empty_decision():
    # Entering at full speed, "keep" vehicles leave within the run, so seats get reused.
    env = SeatedEnv(HighwayConfig(penetration=1.0, warmup_steps=100, depart_speed=None), "dr", n_seats=8)
    reused = 0
    try:
        for out, before, after in drive(env, 400):
            for seat, (a, b) in enumerate(zip(before, after)):
                assert a is None or b is None or a == b, f"seat {seat} went from {a} to {b} directly"
                if a is not None and b is None and not out.truncated[seat]:
                    assert out.terminated[seat] or out.truncated[seat]
                    assert not out.masks[seat].sum() > 1  # empty: one legal action
            reused += sum(a is None and b is not None for a, b in zip(before, after))
            live = {env.base.agent_name_mapping[a] for a in env.base.agents}
            assert set(env._seat_of) <= live  # seats are keyed by slot
    finally:
        env.close()
    assert reused > 8  # seats are reused within episodes, not one vehicle per seat


def test_cavs_without_a_seat_are_counted_and_kept_in_lane():
    env = SeatedEnv(HighwayConfig(penetration=1.0, warmup_steps=100), "dr", n_seats=1)
    summaries = []
    try:
        for out, _, _ in drive(env, 2 * env.base.config.episode_steps):
            if out.summary is not None:
                summaries.append(out.summary)
            unseated = {env.base.agent_name_mapping[a] for a in env.base.agents} - set(env._seat_of)
            rec = env.base.step_record
            for k, action in zip(rec["slots"].tolist(), rec["action"]):
                if k in unseated:
                    assert action == 4
    finally:
        env.close()
    assert len(summaries) == 2
    assert all(0 < s["unseated_share"] < 1 for s in summaries)


def _fill(model: MAPPO, columns: list[int], data: dict[str, np.ndarray]) -> None:
    """Put the same two vehicles' transitions into ``columns`` of the model's rollout buffer;
    every other column is an empty seat (zero observation, one legal action)."""
    buf, n = model.rollout_buffer, model.n_envs
    for t in range(buf.buffer_size):
        obs = np.zeros((n, 3), np.float32)
        masks = np.tile([True, False], (n, 1))
        actions, rewards, starts = np.zeros(n, np.int64), np.zeros(n, np.float32), np.zeros(n, bool)
        obs[columns], masks[columns] = data["obs"][t], True
        actions[columns], rewards[columns] = data["actions"][t], data["rewards"][t]
        starts[columns] = t == 0
        with th.no_grad():
            obs_t = th.as_tensor(obs)
            values = model.policy.predict_values(obs_t).flatten()
            _, log_prob, _ = model.policy.evaluate_actions(obs_t, th.as_tensor(actions), masks)
        buf.add(obs, actions[:, None], rewards, starts, values, log_prob, action_masks=masks)
    last = np.zeros((n, 3), np.float32)
    last[columns] = data["last_obs"]
    with th.no_grad():
        buf.compute_returns_and_advantage(model.policy.predict_values(th.as_tensor(last)).flatten(),
                                          np.zeros(n, bool))


def test_seat_layout_gives_the_same_ppo_update_as_the_padded_layout():
    rng = np.random.default_rng(0)
    t_len = 6
    data = {"obs": rng.normal(size=(t_len, 2, 3)).astype(np.float32),
            "actions": rng.integers(0, 2, (t_len, 2)), "rewards": rng.normal(size=(t_len, 2)),
            "last_obs": rng.normal(size=(2, 3)).astype(np.float32)}
    models = []
    for copies, columns in ((8, [3, 9]), (4, [0, 1])):  # 16 padded slots vs 8 seats
        model = MAPPO("MlpPolicy", TwoStepVecEnv(copies), n_steps=t_len, batch_size=1000,
                      n_epochs=1, learning_rate=1e-2, seed=0, device="cpu")
        model.set_logger(configure(None, []))
        if models:
            model.policy.load_state_dict(models[0].policy.state_dict())
        _fill(model, columns, data)
        models.append(model)
    before = [p.detach().clone() for p in models[0].policy.parameters()]
    for model in models:
        model.train()
    padded, seated = (list(m.policy.parameters()) for m in models)
    assert any(not th.allclose(b, p) for b, p in zip(before, padded))  # the update did something
    for p, s in zip(padded, seated):
        assert th.allclose(p, s, atol=1e-6)


def test_sumo_restart_on_the_last_step_of_an_episode_frees_the_lost_vehicles_seats():
    # Found in a sweep: the lost vehicles kept their seats over the episode boundary
    # (at the time limit seats are kept) and the next observation raised KeyError.
    import pytest

    env = SeatedEnv(HighwayConfig(penetration=1.0, warmup_steps=100, episode_steps=30), "dr", n_seats=8)
    try:
        env.reset(seed=0)
        for _ in range(29):
            env.step(np.full(env.n_seats, 4))
        assert env._seat_of  # CAVs are seated when SUMO dies
        env.base._sumo.close()
        with pytest.warns(RuntimeWarning, match="restarting"):
            out = env.step(np.full(env.n_seats, 4))
        assert set(env._seat_of) <= {env.base.agent_name_mapping[a] for a in env.base.agents}
        assert out.truncated.all()
        env.step(np.full(env.n_seats, 4))  # the new simulation goes on
    finally:
        env.close()


def test_cavs_without_a_slot_are_counted_in_the_episode_summary():
    env = SeatedEnv(HighwayConfig(penetration=1.0, n_slots=2, episode_steps=60, flow_per_lane=600.0),
                        "dr", n_seats=2)
    try:
        env.reset(seed=0)
        summary = None
        while summary is None:
            summary = env.step(np.full(env.n_seats, 4)).summary
        assert 0.0 < summary["uncontrolled_share"] <= 1.0
    finally:
        env.close()


def test_lean_policy_gives_sb3_contribs_values_log_probs_and_entropy():
    from gymnasium import spaces
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    from sb3_diffrew.algos.mappo import SeatPolicy

    obs_space, act_space = spaces.Box(-np.inf, np.inf, (7,), np.float32), spaces.Discrete(9)
    lean = SeatPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[16])
    reference = MaskableActorCriticPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[16])
    reference.load_state_dict(lean.state_dict())
    g = th.Generator().manual_seed(0)
    obs = th.randn(64, 7, generator=g)
    masks = th.rand(64, 9, generator=g) > 0.4
    masks[:, 4] = True
    actions = th.multinomial(masks.float(), 1, generator=g).squeeze(-1)  # legal actions
    for ours, theirs in zip(lean.evaluate_actions(obs, actions, masks),
                            reference.evaluate_actions(obs, actions, masks)):
        assert th.allclose(ours, theirs, atol=1e-6)
    _, values, log_prob = lean(obs, deterministic=True, action_masks=masks)
    greedy = reference.get_distribution(obs, action_masks=masks.numpy()).get_actions(deterministic=True)
    assert th.equal(lean(obs, deterministic=True, action_masks=masks)[0], greedy)
    ref_values, ref_log_prob, _ = reference.evaluate_actions(obs, greedy, masks)
    assert th.allclose(values, ref_values, atol=1e-6) and th.allclose(log_prob, ref_log_prob, atol=1e-6)


def test_numpy_rollout_step_samples_the_policys_distribution_with_its_values_and_log_probs():
    from gymnasium import spaces

    from sb3_diffrew.algos.mappo import SeatPolicy

    obs_space, act_space = spaces.Box(-np.inf, np.inf, (7,), np.float32), spaces.Discrete(9)
    policy = SeatPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[16, 16])
    policy.refresh_numpy_nets()
    assert policy._numpy_nets is not None  # the NumPy path, not the fallback, is under test
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 7)).astype(np.float32)
    masks = rng.random((64, 9)) > 0.4
    masks[:, 4] = True
    th.manual_seed(0)
    actions, values, log_prob = policy.rollout_step(obs, masks)
    assert masks[np.arange(64), actions].all()
    ref_values, ref_log_prob, _ = policy.evaluate_actions(th.as_tensor(obs), th.as_tensor(actions),
                                                          th.as_tensor(masks))
    assert th.allclose(values, ref_values, atol=1e-5) and th.allclose(log_prob, ref_log_prob, atol=1e-5)
    # One row drawn 20,000 times: the frequencies are the masked softmax's probabilities.
    row = np.repeat(obs[:1], 20_000, axis=0)
    drawn = policy.rollout_step(row, np.repeat(masks[:1], 20_000, axis=0))[0]
    with th.no_grad():
        dist = policy.get_distribution(th.as_tensor(obs[:1]), action_masks=masks[:1])
    probs = dist.distribution.probs[0].numpy()
    freq = np.bincount(drawn, minlength=9) / len(drawn)
    assert np.abs(freq - probs).max() < 0.015 and freq[~masks[0]].sum() == 0
    # The same torch seed gives the same draws.
    th.manual_seed(1)
    first = policy.rollout_step(obs, masks)[0]
    th.manual_seed(1)
    assert np.array_equal(first, policy.rollout_step(obs, masks)[0])
    # After an optimiser step, refreshed (as every rollout does) the NumPy nets follow it.
    policy.optimizer.zero_grad()
    policy.evaluate_actions(th.as_tensor(obs), th.as_tensor(actions), th.as_tensor(masks))[0].sum().backward()
    policy.optimizer.step()
    policy.refresh_numpy_nets()
    new_values = policy.rollout_step(obs, masks)[1]
    assert th.allclose(new_values, policy.predict_values(th.as_tensor(obs)).detach(), atol=1e-5)
    assert not th.allclose(new_values, values, atol=1e-4)


def test_reordered_rollout_loop_stores_what_sb3_contribs_loop_stores():
    """MAPPO stores a step while the workers step the next one; with the torch forward (the
    NumPy pass samples differently), its buffer equals sb3-contrib's, time-limit bootstrap
    and episode starts included."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_diffrew.vec.vec_env import make_vec_env

    buffers = []
    for loop in (MAPPO.collect_rollouts, MaskablePPO.collect_rollouts):
        env = make_vec_env(HighwayConfig(penetration=0.5, episode_steps=15), "dr", n_envs=1,
                           n_seats=4, env_in_learner=True)
        try:
            model = MAPPO("MlpPolicy", env, n_steps=40, batch_size=16, seed=3, device="cpu")
            model.policy.refresh_numpy_nets = lambda: None  # the torch forward, as sb3-contrib's
            model.set_logger(configure(None, []))
            total, callback = model._setup_learn(40, CallbackList([]))
            loop(model, env, callback, model.rollout_buffer, 40)
            buf = model.rollout_buffer
            buffers.append({k: getattr(buf, k).copy() for k in (
                "observations", "actions", "rewards", "episode_starts", "values", "log_probs",
                "advantages", "returns", "action_masks")} | {"steps": model.num_timesteps})
        finally:
            env.close()
    ours, theirs = buffers
    assert ours["episode_starts"][1:].any()  # an episode's end lies inside the rollout
    for key in ours:
        assert np.array_equal(ours[key], theirs[key]) or np.allclose(ours[key], theirs[key], atol=1e-6), key


def test_numpy_rollout_step_of_the_central_critic_reads_the_actors_part_only():
    from gymnasium import spaces

    from sb3_diffrew.algos.central_critic import CentralCriticPolicy

    policy = CentralCriticPolicy(spaces.Box(-np.inf, np.inf, (7,), np.float32), spaces.Discrete(9),
                                 lambda _: 1e-3, net_arch=[16], actor_dim=4)
    policy.refresh_numpy_nets()
    assert policy._numpy_nets is not None
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(32, 7)).astype(np.float32)
    masks = rng.random((32, 9)) > 0.4
    masks[:, 4] = True
    actions, values, log_prob = policy.rollout_step(obs, masks)
    ref_values, ref_log_prob, _ = policy.evaluate_actions(th.as_tensor(obs), th.as_tensor(actions),
                                                          th.as_tensor(masks))
    assert th.allclose(values, ref_values, atol=1e-5) and th.allclose(log_prob, ref_log_prob, atol=1e-5)


@pytest.mark.parametrize("algo", ["ippo", "mappo"])
def test_pipelined_rollout_stores_what_the_step_by_step_loop_stores(algo):
    """With four copies in two groups of 16 seats (the policy acts for one while the other
    steps), two rollouts with an update between them, through the reward scaling and CR's
    centering (and MAPPO's appended global state), are the ones the step-by-step loop
    collects: the same draws, values, log-probabilities, buffer and time-limit bootstraps,
    bit for bit."""
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_diffrew.algos import build_model, default_hyperparams, make_algo_env
    from sb3_diffrew.vec.pipelining import pipeline_groups

    hp = {**default_hyperparams(algo), "episodes_per_update": 8, "batch_size": 64}
    buffers = []
    for pipelined in (True, False):
        env = make_algo_env(algo, hp, HighwayConfig(penetration=0.5, episode_steps=45), "cr",
                            None, n_envs=4, n_seats=8, env_in_learner=True)
        try:
            assert pipeline_groups(env) == [[1, 2], [3, 0]]  # the workers first, copy 0 here
            model = build_model(algo, env, hp, 45, 8, seed=3, device="cpu")
            model.pipeline_rollouts = pipelined
            base, sends = env.unwrapped, []

            def counted(copies, actions, send=base.send_copies, sends=sends):
                sends.append(copies)
                send(copies, actions)

            base.send_copies = counted
            model.set_logger(configure(None, []))
            _, callback = model._setup_learn(10**6, CallbackList([]))
            for _ in range(2):
                model.collect_rollouts(env, callback, model.rollout_buffer, 90)
                buf = model.rollout_buffer
                buffers.append({k: getattr(buf, k).copy() for k in (
                    "observations", "actions", "rewards", "episode_starts", "values", "log_probs",
                    "advantages", "returns", "action_masks")}
                    | {"steps": model.num_timesteps, "last_obs": model._last_obs.copy()})
                model.train()
            assert len(sends) == 180 * (2 if pipelined else 1)  # two groups a step, or all at once
        finally:
            env.close()
    pipelined, stepwise = buffers[:2], buffers[2:]
    assert pipelined[0]["episode_starts"][1:].any()  # episode ends lie inside the rollout
    assert len(np.unique(pipelined[1]["actions"])) > 3  # the policy's draws, not one action
    for i, (ours, theirs) in enumerate(zip(pipelined, stepwise)):
        for key in ours:
            assert np.array_equal(ours[key], theirs[key]), (i, key)


def test_a_callback_stopping_a_pipelined_rollout_leaves_no_step_in_flight():
    """A callback that stops training mid-rollout: the pipelined loop drops the step in
    flight, so the VecEnv steps on normally afterwards (nothing stale left in the pipes)."""
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

    from sb3_diffrew.algos import build_model, default_hyperparams, make_algo_env

    hp = {**default_hyperparams("ippo"), "episodes_per_update": 9, "batch_size": 16}
    env = make_algo_env("ippo", hp, HighwayConfig(penetration=0.5, episode_steps=15), "dr",
                        None, n_envs=3, n_seats=4, env_in_learner=True)
    try:
        model = build_model("ippo", env, hp, 15, 4, seed=0, device="cpu")
        model.learn(10_000, callback=StopTrainingOnMaxEpisodes(max_episodes=2))
        assert model.num_timesteps < 45 * 12  # stopped inside the first rollout
        assert not env.unwrapped._in_flight  # the dropped step was received
        obs = env.reset()
        for _ in range(20):
            obs, _, _, _ = env.step(np.full(env.num_envs, 4))
        assert obs.shape == (12, 50)
    finally:
        env.close()


def test_rollouts_pipeline_only_through_wrappers_that_keep_or_view_the_observations():
    """Reward-only wrappers (return scaling, CR's centering) and the central critic's appended
    global state (it gives a group's observations) let rollouts pipeline; a wrapper that does
    neither makes them go step by step; one copy has nothing to pipeline with."""
    from sb3_diffrew.algos import default_hyperparams, make_algo_env
    from sb3_diffrew.vec.pipelining import pipeline_groups

    cfg = HighwayConfig(penetration=0.5, episode_steps=15)
    for algo, n_envs, reward, pipelined in (("mappo", 2, "dr", True), ("ippo", 2, "cr", True),
                                            ("ippo", 1, "dr", False)):
        env = make_algo_env(algo, default_hyperparams(algo), cfg, reward, None, n_envs=n_envs, n_seats=4,
                            env_in_learner=True)
        try:
            assert (pipeline_groups(env) is not None) == pipelined, (algo, n_envs, reward)
            assert pipeline_groups(VecFrameStack(env, 2)) is None  # stacks observations
        finally:
            env.close()


def test_seat_settings_are_checked_when_made_and_have_one_set_of_defaults():
    import inspect

    from sb3_diffrew.run import RunConfig
    from sb3_diffrew.vec.seats import SeatConfig
    from sb3_diffrew.vec.stack import build_vec_stack
    from sb3_diffrew.vec.vec_env import SeatVecEnv, make_vec_env

    for bad in ({"n_seats": 0}, {"n_seats": True}, {"decision_interval": 0}, {"seat_order": "random"},
                {"horizon": "forever"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SeatConfig(**bad)
    with pytest.raises(ValueError, match=r"1..n_slots \(25\)"):
        SeatConfig(n_seats=26).for_env(HighwayConfig())
    with pytest.raises(ValueError, match="divides episode_steps"):
        SeatConfig(decision_interval=7).for_env(HighwayConfig())
    defaults = SeatConfig()
    assert RunConfig().seats == defaults
    for target in (SeatedEnv, SeatVecEnv, make_vec_env, build_vec_stack):
        params = inspect.signature(target).parameters
        for name in ("n_seats", "decision_interval", "seat_order", "horizon"):
            assert params[name].default == getattr(defaults, name), (target, name)
