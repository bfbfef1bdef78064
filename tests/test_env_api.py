"""The highway env against PettingZoo's own API and seeding tests, pickling and bad input."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs import highway_v0


def test_parallel_api_test_passes(make_env):
    parallel_api_test(make_env(penetration=1.0), num_cycles=400)


def test_parallel_api_test_passes_at_low_penetration(make_env):
    parallel_api_test(make_env(penetration=0.25), num_cycles=400)


def test_parallel_seed_test_passes_over_traci():
    # Two simulations at once: libsumo allows one per process, TraCI many.
    parallel_seed_test(lambda: highway_v0.parallel_env(penetration=1.0, backend="traci"),
                       num_cycles=100)


def rollout(env, seed, steps=300):
    rng = np.random.default_rng(123)
    obs, _ = env.reset(seed=seed)
    trace = [sorted((a, o.tobytes()) for a, o in obs.items())]
    for _ in range(steps):
        if not env.agents and env.episode_step >= env.config.episode_steps:
            env.reset()
        obs, *_ = env.step({a: int(rng.integers(9)) for a in env.agents})
        trace.append(sorted((a, o.tobytes()) for a, o in obs.items()))
    return trace, dict(env.stats)


def test_same_seed_same_trajectory_other_seed_other_traffic(make_env):
    env = make_env(penetration=0.75)
    first, stats1 = rollout(env, seed=5)
    second, stats2 = rollout(env, seed=5)
    other, _ = rollout(env, seed=6)
    assert first == second
    assert first != other


def test_env_pickles_before_and_after_reset(make_env):
    env = make_env()
    pickle.loads(pickle.dumps(env))
    env.reset(seed=1)
    clone = pickle.loads(pickle.dumps(env))
    assert clone._sumo is None


def test_step_with_no_agents_is_valid_and_episode_ends_only_by_truncation(make_env):
    env = make_env(penetration=0.0)
    env.reset(seed=2)
    assert env.agents == []
    for t in range(env.config.episode_steps):
        out = env.step({})
        assert all(len(d) == 0 for d in out)
        assert env.episode_step == t + 1


def test_reset_without_seed_continues_the_simulation(make_env):
    env = make_env(penetration=1.0)
    env.reset(seed=3)
    while env.episode_step < env.config.episode_steps:
        env.step({a: 4 for a in env.agents})
    held = {k: v for k, v in enumerate(env._slot_vid) if v is not None}
    obs, _ = env.reset()
    assert set(obs) == {env.possible_agents[k] for k in held}
    assert {k: v for k, v in enumerate(env._slot_vid) if v is not None} == held


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"penetration": 1.5}, "penetration"),
        ({"penetration": -0.1}, "penetration"),
        ({"flow_per_lane": -1}, "flow_per_lane"),
        ({"n_slots": 0}, "n_slots"),
        ({"backend": "carla"}, "backend"),
        ({"render_mode": "video"}, "render_mode"),
    ],
)
def test_bad_config_raises_a_clear_value_error(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        highway_v0.parallel_env(**kwargs)


def test_action_outside_the_space_raises(make_env):
    env = make_env(penetration=1.0)
    env.reset(seed=4)
    while not env.agents:
        env.step({})
    for bad in (9, -1, 2.5, "left"):
        with pytest.raises(ValueError, match="Discrete"):
            env.step({env.agents[0]: bad})


def test_sumo_closed_under_the_env_is_restarted_with_one_warning(make_env):
    import libsumo

    env = make_env(penetration=1.0)
    env.reset(seed=7)
    before = list(env.agents)
    assert before
    libsumo.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = env.step({a: 4 for a in env.agents})
        libsumo.close()
        env.step({a: 4 for a in env.agents})
    assert sum("restarting" in str(w.message) for w in caught) == 1
    assert env.stats["sumo_restarts"] == 2
    assert all(out[3][a] for a in before)  # the lost vehicles' slots were truncated
    assert not set(before) & set(env.agents)  # and not revived in this episode
    for _ in range(50):
        env.step({a: 4 for a in env.agents})


def test_rgb_array_render_draws_the_road(make_env):
    env = make_env(render_mode="rgb_array", penetration=1.0)
    env.reset(seed=1)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # road, lanes and vehicles


def test_aec_env_runs(make_env):
    aec = highway_v0.env(penetration=1.0)
    aec.reset(seed=0)
    seen = set()
    for agent in aec.agent_iter(200):
        _, _, term, trunc, _ = aec.last()
        seen.add(agent)
        aec.step(None if term or trunc else 4)
    aec.close()
    assert seen and seen <= set(aec.possible_agents)


def test_action_masks_match_the_infos(make_env):
    env = make_env(penetration=1.0)
    _, infos = env.reset(seed=5)
    for _ in range(30):
        masks = env.action_masks()
        assert set(masks) == set(env.agents)
        for agent, mask in masks.items():
            assert (mask == infos[agent]["action_mask"]).all()
        *_, infos = env.step({a: 4 for a in env.agents})


def test_step_by_slot_is_the_pettingzoo_step_without_its_dicts():
    """The vector layer steps the env by slot; the same actions give the same simulation,
    step record, observations, masks and endings as the PettingZoo step."""
    from envs.highway.config import HighwayConfig
    from envs.highway.highway import HighwayEnv

    def run(by_slot: bool) -> list:
        env = HighwayEnv(HighwayConfig(penetration=0.75, episode_steps=60))
        rng, seen = np.random.default_rng(1), []
        try:
            _, infos = env.reset(seed=2)
            for _ in range(150):
                if not env.agents:
                    _, infos = env.reset()
                masks = env.action_masks()
                actions = {a: int(rng.choice(np.flatnonzero(m))) for a, m in masks.items()}
                if by_slot:
                    out = env.step_slots({env.agent_name_mapping[a]: v for a, v in actions.items()})
                    step = {env.possible_agents[k]: (
                        out.obs_of(k).tolist(), bool(out.exits.get(k)),
                        out.truncate_all or out.exits.get(k) == "", out.exits.get(k, ""))
                        for k in out.acting}
                    step |= {env.possible_agents[k]: (out.obs_of(k).tolist(), False, False, "")
                             for k in out.entered}
                else:
                    obs, _, terms, truncs, infos = env.step(actions)
                    step = {a: (obs[a].tolist(), terms[a], truncs[a], infos[a].get("exit", ""))
                            for a in obs}
                record = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                          for k, v in env.step_record.items()}
                seen.append((step, record, sorted(env.agents)))
        finally:
            env.close()
        return seen

    pettingzoo, slots = run(False), run(True)
    assert any(s[0] and any(e for *_, e in s[0].values()) for s in pettingzoo)  # vehicles left
    assert repr(pettingzoo) == repr(slots)  # exact floats, NaN gaps included
