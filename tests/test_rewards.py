"""GR, CR and DR: the equations checked numerically, and each wrapper on the real env."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_diffrew.rewards import (
    RewardCentering,
    RewardConfig,
    make_reward_env,
    position_reward,
    potential,
)

L, SIGMA, ZETA = 250.0, 60.0, 1.0
LEFT_BAND, STRAIGHT_BAND, RIGHT_BAND = (3, 3), (1, 2), (0, 0)


def f(x, y, lo, hi):
    return potential(x, y, lo, hi, L, SIGMA, ZETA)


def test_position_reward_is_the_directional_derivative_of_the_potential():
    rng = np.random.default_rng(0)
    n = 2000
    x = rng.uniform(0, 250, n)
    lo = rng.integers(0, 4, n).astype(float)
    hi = lo + rng.integers(0, 2, n)
    y = rng.uniform(-0.5, 3.5, n)
    away = (np.abs(y - lo) > 0.05) & (np.abs(y - hi) > 0.05) & ~((y > lo) & (y < hi))
    x, y, lo, hi = x[away], y[away], lo[away], hi[away]
    vx, vy = rng.uniform(0, 25, len(x)), rng.uniform(-1, 1, len(x))
    h = 1e-6
    numeric = (f(x + h * vx, y + h * vy, lo, hi) - f(x - h * vx, y - h * vy, lo, hi)) / (2 * h)
    exact = position_reward(x, y, vx, vy, lo, hi, L, SIGMA, ZETA)
    np.testing.assert_allclose(exact, numeric, rtol=1e-6, atol=1e-12)


def test_one_cav_position_reward_is_the_vectorised_one_to_the_last_bit():
    """DR computes each CAV's r_p in Python floats (position_reward_one); it must give the
    vectorised position_reward's values exactly, in every lateral case and parameter set."""
    from sb3_diffrew.rewards.potential import position_reward_one

    rng = np.random.default_rng(0)
    n = 20_000
    x, lane = rng.uniform(-5.0, 260.0, n), rng.integers(0, 4, n)
    v_x, v_y = rng.uniform(0.0, 25.0, n), rng.integers(-1, 2, n)
    bands = np.array([LEFT_BAND, STRAIGHT_BAND, RIGHT_BAND], dtype=np.float64)[rng.integers(0, 3, n)]
    for length, sigma, zeta in ((L, SIGMA, ZETA), (230.0, 45.5, 0.3), (250.0, 60.0, 0.0)):
        vectorised = position_reward(x, lane, v_x, v_y, bands[:, 0], bands[:, 1], length, sigma, zeta)
        one = [position_reward_one(*args, length, sigma, zeta) for args in zip(
            x.tolist(), lane.tolist(), v_x.tolist(), v_y.tolist(), bands[:, 0].tolist(),
            bands[:, 1].tolist())]
        assert np.array_equal(vectorised, np.array(one))


def test_forward_motion_is_rewarded_more_near_the_end_of_the_road():
    # df/dx = f (l - x) / sigma^2 grows up to x = l - sigma (190 m), then falls to 0 at l.
    x = np.linspace(0.0, L - SIGMA, 20)
    r = position_reward(x, 0, 20.0, 0, *RIGHT_BAND)
    assert np.all(r > 0) and np.all(np.diff(r) > 0)
    near_end, near_entry = position_reward(np.array([240.0, 50.0]), 0, 20.0, 0, *RIGHT_BAND)
    assert near_end > 10 * near_entry


@pytest.mark.parametrize("lane, v_y, band, sign", [
    (0, +1, LEFT_BAND, +1),     # toward the leftmost target lane
    (2, -1, LEFT_BAND, -1),     # away from it
    (3, -1, RIGHT_BAND, +1),    # toward the rightmost
    (0, +1, STRAIGHT_BAND, +1),  # into the middle band
    (3, +0, LEFT_BAND, 0),
])
def test_lane_change_toward_target_is_positive_away_negative(lane, v_y, band, sign):
    r = position_reward(150.0, lane, 0.0, v_y, *band)
    assert np.sign(r) == sign


@pytest.mark.parametrize("lane, v_y, band", [
    (3, -1, LEFT_BAND), (0, +1, RIGHT_BAND), (1, -1, STRAIGHT_BAND), (2, +1, STRAIGHT_BAND),
    (1, +1, STRAIGHT_BAND),
])
def test_any_lane_change_at_a_target_lane_is_penalised(lane, v_y, band):
    assert position_reward(150.0, lane, 0.0, v_y, *band) < 0


def test_constant_added_to_the_potential_leaves_position_reward_unchanged():
    # r_p depends on grad f only: compare finite-difference gradients of f and f + c.
    x, y, vx, vy = 120.0, 1.3, 15.0, 0.4
    h = 1e-5
    for c in (0.0, 5.0, -100.0):
        g = ((f(x + h * vx, y + h * vy, 0, 0) + c) - (f(x - h * vx, y - h * vy, 0, 0) + c)) / (2 * h)
        assert g == pytest.approx(float(position_reward(x, y, vx, vy, 0, 0)), rel=1e-6)


def test_centering_removes_a_constant_offset_and_tracks_the_mean():
    rng = np.random.default_rng(1)
    stream = rng.normal(2.0, 1.0, 20000)
    plain, shifted = RewardCentering("simple", beta=1e-2), RewardCentering("simple", beta=1e-2)
    out_plain = np.array([plain(r) for r in stream])
    out_shifted = np.array([shifted(r + 50.0) for r in stream])
    np.testing.assert_allclose(out_plain[-5000:], out_shifted[-5000:], atol=1e-6)
    assert plain.r_bar == pytest.approx(2.0, abs=0.3)
    assert shifted.r_bar == pytest.approx(52.0, abs=0.3)
    fixed = RewardCentering(mode="fixed", offset=3.0)
    assert fixed(5.0) == 2.0 and fixed.r_bar == 3.0


def test_oracle_centering_is_shift_invariant_after_its_first_episodes():
    """Oracle CR subtracts the last episodes' average reward: a constant added to every reward
    leaves the centered stream unchanged once the window has filled."""
    rng = np.random.default_rng(2)
    stream = rng.normal(2.0, 1.0, 180 * 30)
    plain, shifted = RewardCentering("oracle", window=5), RewardCentering("oracle", window=5)
    out_plain, out_shifted = [], []
    for t, r in enumerate(stream):
        out_plain.append(plain(r))
        out_shifted.append(shifted(r + 50.0))
        if t % 180 == 179:
            plain.end_episode()
            shifted.end_episode()
    np.testing.assert_allclose(out_plain[180:], out_shifted[180:], atol=1e-9)
    assert plain.r_bar == pytest.approx(stream[-5 * 180:].mean())
    restored = RewardCentering("oracle", window=5)
    restored.load_state_dict(plain.state_dict())
    restored(1.0), plain(1.0)
    restored.end_episode(), plain.end_episode()
    assert restored.r_bar == plain.r_bar  # the window itself is saved, not just its mean


def test_centering_state_round_trips():
    a = RewardCentering("simple", beta=0.1)
    for r in (1.0, 2.0, 3.0):
        a(r)
    b = RewardCentering("simple", beta=0.1)
    b.load_state_dict(a.state_dict())
    assert b(4.0) == a(4.0)


@pytest.mark.parametrize("name", ["gr", "cr", "dr"])
def test_reward_on_the_real_env_is_finite_shared_and_adds_up(make_env, name):
    env = make_reward_env(make_env(penetration=1.0), name)
    rng = np.random.default_rng(0)
    _, infos = env.reset(seed=3)
    seen = 0
    for _ in range(400):
        if not env.agents and env.unwrapped.episode_step >= 180:
            _, infos = env.reset()
        acting = list(env.agents)
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in acting}
        _, rewards, _, _, infos = env.step(actions)
        if not acting:
            continue
        values = {rewards[a] for a in acting}
        assert len(values) == 1
        value = values.pop()
        assert np.isfinite(value)
        comps = infos[acting[0]]["reward_components"]
        assert sum(comps.values()) == pytest.approx(value)
        seen += 1
    assert seen > 100


def test_cr_estimate_is_part_of_the_wrapper_state(make_env):
    env = make_reward_env(make_env(penetration=1.0), "cr")
    env.reset(seed=3)
    for _ in range(180):  # one episode: oracle centering moves at its end
        env.step({a: 4 for a in env.agents})
    state = env.get_reward_state()
    assert state["updates"] > 0 and state["r_bar"] != 0.0


def test_user_callable_reward(make_env):
    env = make_reward_env(make_env(penetration=1.0), lambda rec, cfg: {"n": len(rec["slots"])})
    env.reset(seed=3)
    acting = list(env.agents)
    _, rewards, *_ = env.step({a: 4 for a in acting})
    assert all(rewards[a] == len(acting) for a in acting)


def test_unknown_reward_name_lists_the_known_ones(make_env):
    with pytest.raises(ValueError, match=r"\['cr', 'dr', 'gr'\]"):
        make_reward_env(make_env(), "xr")


@pytest.mark.parametrize("kwargs, needle", [
    ({"dr_sigma": -1.0}, "dr_sigma"), ({"cr_beta": 0.0}, "cr_beta"),
    ({"cr_mode": "adaptive"}, "cr_mode"), ({"dr_omega": (1, 2)}, "dr_omega"),
])
def test_bad_reward_config_raises(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        RewardConfig(**kwargs)


def test_per_cav_credit_pays_each_cav_its_own_terms_and_averages_to_the_team_components(empty_road):
    base = empty_road
    env = make_reward_env(base, "dr", RewardConfig(dr_team=False))
    for lane, x in ((1, 40.0), (2, 120.0)):  # both straight: in a target lane already
        base.add_vehicle(True, "straight", lane, x, 15.0)
    env.step({})
    slow, fast = base.agents
    _, rewards, _, _, infos = env.step({slow: 3, fast: 5})  # decelerate vs accelerate
    assert rewards[fast] > rewards[slow]  # r_a is 1 only for the accelerating CAV
    components = infos[fast]["reward_components"]
    assert np.mean([rewards[slow], rewards[fast]]) == pytest.approx(sum(components.values()))
    team = make_reward_env(base, "dr")
    _, shared, _, _, _ = team.step({slow: 3, fast: 5})
    assert shared[slow] == shared[fast]  # the paper's team reward


@pytest.mark.parametrize("team", [True, False])
def test_lane_change_cost_charges_each_change_and_is_absent_in_the_papers_dr(empty_road, team):
    base = empty_road
    cost = 20.0
    env = make_reward_env(base, "dr", RewardConfig(lane_change_cost=cost, dr_team=team))
    for lane, x in ((1, 40.0), (2, 120.0)):
        base.add_vehicle(True, "straight", lane, x, 15.0)
    env.step({})
    mover, holder = base.agents
    _, rewards, _, _, infos = env.step({mover: 1, holder: 4})  # a change to the right vs hold
    components = infos[mover]["reward_components"]
    assert components["lane_change_cost"] == pytest.approx(-cost / 2)  # one change over two CAVs
    assert np.mean([rewards[mover], rewards[holder]]) == pytest.approx(sum(components.values()))
    paper = make_reward_env(base, "dr")
    _, _, _, _, infos = paper.step({mover: 4, holder: 4})
    assert "lane_change_cost" not in infos[mover]["reward_components"]


def test_lane_change_cost_not_toward_charges_only_changes_that_gain_nothing(empty_road):
    """``not_toward`` must leave the changes a CAV needs free (a right-exit CAV moving right)
    and charge those that leave a target lane (a straight CAV moving from lane 1 to 0)."""
    base = empty_road
    cost = 20.0
    env = make_reward_env(base, "dr", RewardConfig(lane_change_cost=cost,
                                                   lane_change_cost_on="not_toward"))
    base.add_vehicle(True, "right", 1, 40.0, 15.0)
    base.add_vehicle(True, "straight", 1, 120.0, 15.0)
    env.step({})
    needed, leaving = base.agents
    _, _, _, _, infos = env.step({needed: 1, leaving: 1})  # both change to the right
    assert base.step_record["lane_change"].tolist() == [-1, -1]
    assert infos[needed]["reward_components"]["lane_change_cost"] == pytest.approx(-cost / 2)  # one of two
    everything = make_reward_env(base, "dr", RewardConfig(lane_change_cost=cost))
    _, _, _, _, infos = everything.step({needed: 7, leaving: 7})  # both back to the left
    assert infos[needed]["reward_components"]["lane_change_cost"] == pytest.approx(-cost)
    with pytest.raises(ValueError, match="lane_change_cost_on"):
        RewardConfig(lane_change_cost_on="toward")


def test_negative_lane_change_cost_is_refused():
    with pytest.raises(ValueError, match="lane_change_cost"):
        RewardConfig(lane_change_cost=-1.0)


@pytest.mark.parametrize("reward", ["gr", "cr", "dr", "examples.my_reward:speed_and_arrival"])
def test_the_lane_change_cost_is_one_option_for_every_reward(empty_road, reward):
    """One change of two acting CAVs costs every reward the same ``cost / 2`` (GR, CR before its
    centering, DR, a user's reward), and the paper's rewards (cost 0) are unchanged by it."""
    base = empty_road
    cost = 20.0
    for lane, x in ((1, 40.0), (2, 120.0)):
        base.add_vehicle(True, "straight", lane, x, 15.0)
    base.step({})
    mover, holder = base.agents
    costed = make_reward_env(base, reward, RewardConfig(lane_change_cost=cost))
    _, rewards, _, _, infos = costed.step({mover: 1, holder: 4})
    components = infos[mover]["reward_components"]
    assert components["lane_change_cost"] == pytest.approx(-cost / 2)
    assert rewards[mover] == pytest.approx(sum(components.values()))
    plain = make_reward_env(base, reward)
    _, _, _, _, infos = plain.step({mover: 4, holder: 4})
    assert "lane_change_cost" not in infos[mover]["reward_components"]


def test_the_old_name_of_the_lane_change_cost_reads_as_the_new_one():
    assert RewardConfig.from_dict({"dr_lane_change_cost": 300.0}).lane_change_cost == 300.0
    with pytest.raises(ValueError, match="both dr_lane_change_cost"):
        RewardConfig.from_dict({"dr_lane_change_cost": 300.0, "lane_change_cost": 100.0})
