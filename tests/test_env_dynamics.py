"""Observations, actions, outcomes and vehicle accounting, on hand-placed vehicles in real SUMO."""

from __future__ import annotations

import numpy as np
import pytest

from envs.highway.observation import N_OWN

KEEP, ACC, DEC, LEFT, RIGHT = 4, 5, 3, 7, 1


def enter(env, *vehicles):
    """Add vehicles (cav, objective, lane, x, speed) and step once so they enter."""
    ids = [env.add_vehicle(*v) for v in vehicles]
    obs, *_ , infos = env.step({a: KEEP for a in env.agents})
    slots = {vid: env.possible_agents[env._vid_slot[vid]] for vid in ids if vid in env._vid_slot}
    return ids, slots, obs, infos


def test_own_features_and_neighbour_rows_match_hand_placed_vehicles(empty_road):
    env = empty_road
    ids, slots, obs, _ = enter(
        env,
        (True, "left", 1, 100.0, 10.0),    # ego: lane 1, x=100
        (False, "right", 1, 130.0, 10.0),  # ahead, same lane
        (False, "straight", 2, 90.0, 10.0),  # behind, left lane
        (True, "left", 0, 160.0, 10.0),    # ahead, right lane
        (False, "left", 3, 110.0, 10.0),   # two lanes away: not a neighbour
    )
    ego = slots[ids[0]]
    o = obs[ego]
    cfg = env.config
    x0 = env._x[env.agent_name_mapping[ego]]
    assert o[0] == pytest.approx(x0 / cfg.road_length, abs=1e-5)
    assert o[1] == pytest.approx(1 / 3)
    assert o[3] == 1.0 and list(o[4:7]) == [1.0, 0.0, 0.0]
    # gaps ahead (bumper to bumper, /100): left lane has nobody ahead -> 1; same lane 30 - 5 m;
    # right lane 60 - 5 m (all move at the same speed, so the spacing holds after one step).
    assert o[7] == pytest.approx(1.0)
    assert o[8] == pytest.approx(0.25, abs=1e-3)
    assert o[9] == pytest.approx(0.55, abs=1e-3)
    rows = o[N_OWN:].reshape(cfg.max_neighbours, 5)
    # nearest first by |dx|: left-lane HDV (-10 m), same-lane HDV (+30 m), right-lane CAV (+60 m)
    np.testing.assert_allclose(rows[0], [-0.1, 1, 0, -1, 1], atol=1e-3)
    np.testing.assert_allclose(rows[1], [0.3, 0, 0, -1, 1], atol=1e-3)
    np.testing.assert_allclose(rows[2], [0.6, -1, 0, 0, 0], atol=1e-3)
    assert not rows[3:].any()


def test_accelerate_adds_a_dt_and_saturates_at_the_limit(empty_road):
    env = empty_road
    ids, slots, *_ = enter(env, (True, "straight", 1, 20.0, 10.0), (True, "straight", 2, 20.0, 25.0))
    slow, fast = slots[ids[0]], slots[ids[1]]
    env.step({slow: ACC, fast: ACC})
    rec = env.step_record
    k = {env.possible_agents[s]: i for i, s in enumerate(rec["slots"])}
    assert rec["v"][k[slow]] == pytest.approx(10.0 + 2.0 * 0.1)
    assert rec["v"][k[fast]] == pytest.approx(25.0)
    env.step({slow: DEC, fast: KEEP})
    assert env.step_record["v"][k[slow]] == pytest.approx(10.0)


def test_left_at_the_leftmost_lane_holds_and_encoding_is_documented(empty_road):
    env = empty_road
    ids, slots, _, infos = enter(env, (True, "left", 3, 50.0, 10.0), (True, "right", 1, 50.0, 10.0))
    top, mid = slots[ids[0]], slots[ids[1]]
    mask = infos[top]["action_mask"]
    assert not mask[6:9].any() and mask[0:6].all()  # a = 3*lat + lon, lat 2 = left
    env.step({top: LEFT, mid: RIGHT})
    rec = env.step_record
    k = {env.possible_agents[s]: i for i, s in enumerate(rec["slots"])}
    assert rec["lane"][k[top]] == 3 and rec["lane_change_cmd"][k[top]] == 0
    assert rec["lane"][k[mid]] == 0 and rec["lane_change"][k[mid]] == -1


def test_gap_mask_blocks_a_lane_change_next_to_a_vehicle(empty_road):
    env = empty_road
    ids, slots, _, infos = enter(env, (True, "left", 1, 50.0, 10.0), (False, "left", 2, 53.0, 10.0))
    mask = infos[slots[ids[0]]]["action_mask"]
    assert not mask[6:9].any() and mask[0:3].all()


def test_entry_guard_masks_lane_changes_where_vehicles_are_inserted(make_env):
    """With ``lane_change_entry_guard`` a CAV whose rear is within the guard of the road's
    start may not change lanes (a vehicle inserted beside it during the step is unseen); past
    it, it may."""
    env = make_env(flow_per_lane=0.0, warmup_steps=0, lane_change_entry_guard=6.0)
    env.reset(seed=0)
    ids, slots, _, infos = enter(env, (True, "left", 1, 8.0, 5.0), (True, "left", 1, 60.0, 5.0))
    near, far = (infos[slots[i]]["action_mask"] for i in ids)
    assert not near[6:9].any() and not near[0:3].any() and near[3:6].all()  # rear at 3 m
    assert far.all()
    with pytest.raises(ValueError, match="lane_change_entry_guard"):
        make_env(lane_change_entry_guard=-1.0)


@pytest.mark.parametrize("yield_", [False, True])
def test_lane_change_yield_keeps_two_cavs_from_merging_into_one_lane_side_by_side(make_env, yield_):
    """Two CAVs two lanes apart, side by side, both change into the lane between them: the gap
    mask allows both (nothing is beside either), and SUMO collides them. With
    ``lane_change_yield`` the rear one holds, and the record says it held."""
    env = make_env(flow_per_lane=0.0, warmup_steps=0, lane_change_yield=yield_)
    env.reset(seed=0)
    ids, slots, _, infos = enter(env, (True, "straight", 0, 80.0, 10.0), (True, "straight", 2, 78.0, 10.0))
    front, rear = slots[ids[0]], slots[ids[1]]
    assert infos[front]["action_mask"][LEFT] and infos[rear]["action_mask"][RIGHT]
    _, _, term, _, infos = env.step({front: LEFT, rear: RIGHT})
    if not yield_:
        assert infos[front]["exit"] == infos[rear]["exit"] == "collision"
        return
    assert not term[front] and not term[rear] and env.stats["collided"] == 0
    changed = dict(zip(env.step_record["slots"], env.step_record["lane_change_cmd"]))
    assert changed[env.agent_name_mapping[front]] == 1 and changed[env.agent_name_mapping[rear]] == 0
    assert env._lane[env.agent_name_mapping[front]] == 1 and env._lane[env.agent_name_mapping[rear]] == 2


def drive(env, agent, action, max_steps=400):
    for _ in range(max_steps):
        _, _, term, trunc, infos = env.step({a: action if a == agent else KEEP for a in env.agents})
        if term.get(agent):
            return infos[agent]["exit"]
        if env.episode_step >= env.config.episode_steps:
            env.reset()
    raise AssertionError("vehicle never left")


def test_cav_in_its_target_lane_exits_with_success(empty_road):
    ids, slots, *_ = enter(empty_road, (True, "right", 0, 200.0, 20.0))
    assert drive(empty_road, slots[ids[0]], KEEP) == "success"


def test_cav_driven_to_its_target_lane_exits_with_success(empty_road):
    ids, slots, *_ = enter(empty_road, (True, "left", 1, 100.0, 20.0))
    agent = slots[ids[0]]
    empty_road.step({agent: LEFT})
    empty_road.step({agent: LEFT})
    assert drive(empty_road, agent, KEEP) == "success"


def test_cav_held_in_a_wrong_lane_exits_with_wrong_lane_and_leaves_the_road(empty_road):
    ids, slots, *_ = enter(empty_road, (True, "left", 0, 200.0, 20.0))
    assert drive(empty_road, slots[ids[0]], KEEP) == "wrong_lane"
    assert ids[0] not in empty_road._road["ids"]


def test_forced_collision_is_reported(empty_road):
    ids, slots, *_ = enter(empty_road, (True, "straight", 1, 80.0, 10.0),
                           (True, "straight", 1, 60.0, 10.0))
    front, rear = slots[ids[0]], slots[ids[1]]
    outcomes = {}
    for _ in range(80):
        _, _, term, _, infos = empty_road.step({rear: ACC, front: DEC})
        outcomes.update({a: infos[a]["exit"] for a, t in term.items() if t})
        if len(outcomes) == 2:
            break
    assert outcomes == {rear: "collision", front: "collision"}
    assert empty_road.stats["collided"] >= 2


def test_standing_cav_is_removed_as_stalled(make_env):
    env = make_env(flow_per_lane=0.0, warmup_steps=0, stall_time=1.0)
    env.reset(seed=0)
    ids, slots, *_ = enter(env, (True, "left", 1, 50.0, 0.0))
    assert drive(env, slots[ids[0]], DEC, max_steps=30) == "stalled"
    for _ in range(5):  # SUMO 1.28 failed the step after a TraCI removal of a subscribed vehicle
        env.step({a: KEEP for a in env.agents})
    assert env.stats["sumo_restarts"] == 0


def test_long_run_accounts_for_every_vehicle_and_slot(make_env):
    env = make_env(penetration=0.75, flow_per_lane=400.0)
    rng = np.random.default_rng(0)
    _, infos = env.reset(seed=11)
    for _ in range(1500):
        if not env.agents and env.episode_step >= env.config.episode_steps:
            _, infos = env.reset()
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
        *_, infos = env.step(actions)
        held = [v for v in env._slot_vid if v is not None]
        assert len(held) == len(set(held))  # no vehicle in two slots
        assert set(held) <= set(env._road["ids"])  # no slot holds a vehicle that left
        s = env.stats
        in_sim = set(env._sumo.vehicle.getIDList())
        assert in_sim == set(env._vinfo)
        assert s["inserted"] == len(in_sim) + s["arrived"] + s["collided"] + s["stalled"]
    exits = sum(env.stats[f"cav_{e}"] for e in ("success", "wrong_lane", "collision", "stalled"))
    assert exits > 30


def test_sensor_noise_perturbs_positions_and_speeds_only_and_never_the_masks():
    """obs_noise_* changes what the policy reads of positions and speeds (own, gaps, neighbours'
    offsets and speed differences), never lanes, types, goals or the action masks; at 0 the
    observation is exactly the noiseless one."""
    import numpy as np

    from envs import highway_v0
    from envs.highway.observation import N_NBR_COLS, N_OWN

    def rollout(**noise):
        env = highway_v0.parallel_env(penetration=1.0, **noise)
        obs, infos = env.reset(seed=3)
        out = []
        try:
            for _ in range(30):
                masks = {a: infos[a]["action_mask"] for a in env.agents}
                out.append(({a: obs[a] for a in env.agents}, masks))
                obs, _, _, _, infos = env.step({a: 4 for a in env.agents})
        finally:
            env.close()
        return out

    exact, zero, noisy = rollout(), rollout(obs_noise_position=0.0, obs_noise_speed=0.0), \
        rollout(obs_noise_position=2.0, obs_noise_speed=1.0)
    differs = 0
    for (o_e, m_e), (o_z, _), (o_n, m_n) in zip(exact, zero, noisy):
        assert o_e.keys() == o_n.keys()
        for a in o_e:
            assert np.array_equal(o_e[a], o_z[a])
            assert np.array_equal(m_e[a], m_n[a])  # the mask is SUMO's gap check, not a sensor
            e, n = o_e[a], o_n[a]
            assert np.array_equal(e[[1, 3, 4, 5, 6]], n[[1, 3, 4, 5, 6]])  # lane, type, goal
            en, nn = e[N_OWN:].reshape(-1, N_NBR_COLS), n[N_OWN:].reshape(-1, N_NBR_COLS)
            assert np.array_equal(en[:, [1, 3, 4]], nn[:, [1, 3, 4]])
            differs += int(not np.array_equal(e, n))
    assert differs > 0


def test_human_drivers_take_the_imperfection_headway_and_assertiveness_given():
    from envs.highway.config import HighwayConfig
    from envs.highway.scenario import _routes_text

    text = _routes_text(HighwayConfig(hdv_sigma=0.9, hdv_tau=1.5, hdv_lc_assertive=2.0))
    hdv = next(line for line in text.splitlines() if 'vType id="hdv"' in line)
    cav = next(line for line in text.splitlines() if 'vType id="cav"' in line)
    assert 'sigma="0.9"' in hdv and 'tau="1.5"' in hdv and 'lcAssertive="2"' in hdv
    assert "sigma=" not in cav
    assert 'sigma=' not in _routes_text(HighwayConfig())  # SUMO's defaults unless asked
