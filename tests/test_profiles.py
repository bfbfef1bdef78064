"""Profiles and the options of the authors' code, each shown on the real simulation."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from test_env_dynamics import ACC, DEC, KEEP, enter

from envs import highway_v0
from envs.highway.scenario import ROAD
from sb3_diffrew.rewards import RewardConfig, make_reward_env
from sb3_diffrew.run import load_config


def departure_steps(env, steps: int) -> list[int]:
    """The steps at which vehicles entered the road."""
    at, seen = [], 0
    for t in range(steps):
        env.step({a: KEEP for a in env.agents})
        if env.stats["inserted"] > seen:
            at += [t] * (env.stats["inserted"] - seen)
            seen = env.stats["inserted"]
    return at


# --- scenario options ---------------------------------------------------------------------
@pytest.mark.parametrize("depart_speed, low, high", [(5.0, 4.5, 5.6), (None, 20.0, 25.0)])
def test_vehicles_enter_at_the_departure_speed(make_env, depart_speed, low, high):
    env = make_env(warmup_steps=0, flow_per_lane=1500.0, depart_speed=depart_speed)
    env.reset(seed=0)
    seen: set[str] = set()
    entry_speeds = []
    for _ in range(40):
        env.step({a: KEEP for a in env.agents})
        for vid, v in zip(env._road["ids"], env._road["v"]):
            if vid not in seen:
                seen.add(vid)
                entry_speeds.append(v)
    assert len(entry_speeds) > 5
    assert low <= np.median(entry_speeds) <= high


def test_periodic_inflow_has_constant_headways_and_poisson_does_not(make_env):
    gaps = {}
    for inflow in ("periodic", "poisson"):
        env = make_env(warmup_steps=0, penetration=0.0, flow_per_lane=600.0, inflow=inflow,
                       objective_probs=(0.0, 1.0, 0.0), backend="traci")
        env.reset(seed=0)
        gaps[inflow] = np.diff(departure_steps(env, 400))
        env.close()
    # 2400 veh/h in one flow: one vehicle every 1.5 s = 15 steps
    assert gaps["periodic"].min() >= 14 and gaps["periodic"].max() <= 16
    assert gaps["poisson"].std() > 5


def test_objective_probabilities_decide_the_objectives(make_env):
    env = make_env(warmup_steps=300, objective_probs=(1.0, 0.0, 0.0))
    env.reset(seed=0)
    goals = {goal for _, goal in env._vinfo.values()}
    assert goals == {0}  # left only


def test_idm_car_following_and_road_speed_reach_sumo(make_env):
    env = make_env(car_following="idm", road_speed=23.0, warmup_steps=0)
    env.reset(seed=0)
    sumo = env._sumo
    assert sumo.vehicletype.getMaxSpeed("hdv") == pytest.approx(30.0)  # Flow's default
    assert sumo.vehicletype.getTau("hdv") == pytest.approx(1.0)
    assert sumo.lane.getMaxSpeed(f"{ROAD}_0") == pytest.approx(23.0)
    env2_speed = highway_v0.parallel_env().config.road_speed
    assert env2_speed is None  # the paper's road: the speed limit


@pytest.mark.parametrize("exits, n_exits", [("all_lanes", 3), ("by_lane", 1)])
def test_exit_layout_connects_lanes_to_exits(make_env, exits, n_exits):
    env = make_env(exits=exits, warmup_steps=0)
    env.reset(seed=0)
    links = env._sumo.lane.getLinks(f"{ROAD}_0")
    assert len({link[0].rsplit("_", 1)[0] for link in links}) == n_exits


def test_sumo_modes_of_cavs_and_hdvs_are_set(make_env):
    env = make_env(cav_speed_mode=25, cav_lc_mode=1, hdv_lc_mode=1, warmup_steps=0, flow_per_lane=0.0)
    env.reset(seed=0)
    ids, *_ = enter(env, (True, "left", 1, 50.0, 10.0), (False, "left", 2, 50.0, 10.0))
    veh = env._sumo.vehicle
    assert veh.getSpeedMode(ids[0]) == 25 and veh.getLaneChangeMode(ids[0]) == 1
    env.step({a: KEEP for a in env.agents})
    assert veh.getLaneChangeMode(ids[1]) == 1


@pytest.mark.parametrize("action, survives", [("teleport", True), ("remove", False)])
def test_collision_action_teleports_or_removes_and_the_slot_ends_as_collision(make_env, action, survives):
    env = make_env(flow_per_lane=0.0, warmup_steps=0, collision_action=action)
    env.reset(seed=0)
    ids, slots, *_ = enter(env, (True, "straight", 1, 80.0, 10.0), (True, "straight", 1, 60.0, 10.0))
    rear = slots[ids[1]]
    outcome = None
    for _ in range(80):
        _, _, term, _, infos = env.step({a: (ACC if a == rear else DEC) for a in env.agents})
        if term.get(rear):
            outcome = infos[rear]["exit"]
            break
    assert outcome == "collision"
    known = set(env._sumo.vehicle.getIDList()) | set(env._sumo.simulation.getStartingTeleportIDList())
    assert (ids[1] in known) == survives


def test_start_waits_for_the_cavs_the_authors_waited_for(make_env):
    env = make_env(warmup_steps=0, warmup_min_cavs=2)
    env.reset(seed=0)
    assert sum(cav for cav, _ in env._vinfo.values()) >= 2


def test_periodic_restart_starts_a_new_simulation(make_env):
    env = make_env(restart_every=2, episode_steps=10, warmup_steps=10)
    env.reset(seed=0)
    times = []
    for _ in range(3):
        for _ in range(10):
            env.step({a: KEEP for a in env.agents})
        times.append(env._sumo.simulation.getTime())
        env.reset()
    assert env.stats["periodic_restarts"] == 1
    assert env._sumo.simulation.getTime() < times[1]  # the third episode began in a new SUMO


def test_jam_removal_removes_slow_vehicles_when_enough_cavs_hold_slots(make_env):
    env = make_env(flow_per_lane=0.0, warmup_steps=0, jam_removal_cavs=1)
    env.reset(seed=0)
    ids, slots, *_ = enter(env, (True, "left", 1, 50.0, 3.0), (True, "left", 2, 80.0, 3.0))
    exits = {}
    for _ in range(30):
        _, _, term, _, infos = env.step({a: DEC for a in env.agents})
        exits.update({a: infos[a]["exit"] for a, t in term.items() if t})
        if exits:
            break
    assert "stalled" in exits.values() and env.stats["jam_removed"] >= 1


def test_half_agents_at_full_penetration_reproduces_the_authors_p1(make_env):
    base = dict(penetration=1.0, warmup_steps=400, n_slots=40)
    full = make_env(**base)
    full.reset(seed=0)
    half = make_env(**base, full_penetration_half_agents=True, backend="traci")
    half.reset(seed=0)
    share = sum(cav for cav, _ in half._vinfo.values()) / max(1, len(half._vinfo))
    assert all(cav for cav, _ in full._vinfo.values())
    assert 0.3 < share < 0.7


# --- reward options -----------------------------------------------------------------------
def reward_after(env_kwargs: dict, reward_kwargs: dict, vehicles, make_env, action=KEEP):
    base = make_env(flow_per_lane=0.0, warmup_steps=0, **env_kwargs)
    env = make_reward_env(base, "dr", RewardConfig(**reward_kwargs))
    env.reset(seed=0)
    for v in vehicles:
        base.add_vehicle(*v)
    env.step({})
    _, rewards, _, _, infos = env.step({a: action for a in base.agents})
    agent = next(iter(infos))
    return infos[agent]["reward_components"], base


def test_headway_safety_fires_below_10_m_and_not_above(make_env):
    base = make_env(flow_per_lane=0.0, warmup_steps=0)
    env = make_reward_env(base, "dr", RewardConfig(dr_safety="headway"))
    env.reset(seed=0)
    base.add_vehicle(True, "straight", 1, 90.0, 4.0)   # slow leader
    base.add_vehicle(True, "straight", 1, 50.0, 14.0)  # closing in at 10 m/s
    env.step({})
    seen, seen_front = set(), set()
    for _ in range(40):
        _, _, _, _, infos = env.step({a: KEEP for a in base.agents})
        rec = base.step_record
        if not len(rec["slots"]):
            break
        close = int(np.sum(rec["gap"] < 10.0))  # bumper to bumper: Flow's get_headway
        safety = infos[next(iter(infos))]["reward_components"]["safety"]
        assert safety == -5.0 * close
        seen.add(close > 0)
        seen_front.add(bool(np.any((rec["gap"] < 10.0) & (rec["gap"] + base.config.cav_length >= 10.0))))
    assert seen == {True, False}  # it fired once the rear CAV's bumper came within 10 m, not before
    assert True in seen_front  # and at bumper gaps of 5-10 m, which front to front < 10 m missed


@pytest.mark.parametrize("x, pays", [(230.0, True), (150.0, False)])
def test_zone_arrival_is_paid_per_step_in_the_last_30_m_only(make_env, x, pays):
    comps, _ = reward_after({}, {"dr_arrival_mode": "zone"}, [(True, "right", 0, x, 10.0)], make_env)
    assert comps["arrival"] == (30.0 if pays else 0.0)


RIGHT = 1  # lat 0 (right) x 3 + lon 1 (keep)


@pytest.mark.parametrize("lane_rule, pays", [("post", True), ("pre", False)])
def test_zone_arrival_pre_step_lane_does_not_pay_the_step_that_enters_the_target(make_env, lane_rule, pays):
    """The authors' zone checks the lane the CAV drove in (before the step): changing into the
    target lane inside the zone pays from the next step on, not on the change itself."""
    comps, base = reward_after({}, {"dr_arrival_mode": "zone", "dr_arrival_lane": lane_rule},
                               [(True, "right", 1, 230.0, 10.0)], make_env, action=RIGHT)
    rec = base.step_record
    assert rec["lane_prev"][0] == 1 and rec["lane"][0] == 0  # the change happened
    assert comps["arrival"] == (30.0 if pays else 0.0)


@pytest.mark.parametrize("lane_rule, pays", [("post", True), ("pre", False)])
def test_zone_arrival_pre_step_lane_pays_nothing_on_the_exit_step(make_env, lane_rule, pays):
    base = make_env(flow_per_lane=0.0, warmup_steps=0)
    env = make_reward_env(base, "dr", RewardConfig(dr_arrival_mode="zone", dr_arrival_lane=lane_rule))
    env.reset(seed=0)
    base.add_vehicle(True, "right", 0, 240.0, 20.0)
    env.step({})
    for _ in range(20):
        _, _, _, _, infos = env.step({a: KEEP for a in base.agents})
        rec = base.step_record
        if len(rec["slots"]) and rec["exit"][0] == "success":
            assert infos[next(iter(infos))]["reward_components"]["arrival"] == (30.0 if pays else 0.0)
            return
    raise AssertionError("the CAV never left the road")


def test_flow_sum_over_30_and_n_plus_1_normalisation_follow_the_authors(make_env):
    cars = [(True, "straight", 1, 40.0, 10.0), (True, "straight", 2, 120.0, 20.0)]
    paper, base = reward_after({}, {}, cars, make_env, action=ACC)
    road_v = base.step_record["road_v"]
    assert paper["flow"] == pytest.approx(np.mean(road_v) / 25.0)
    assert paper["action"] == pytest.approx(10.0)  # both accelerate: mean 1
    authors, base = reward_after({}, {"dr_flow": "sum", "dr_flow_norm": 30.0, "dr_norm": "n+1"},
                                 cars, make_env, action=ACC)
    assert authors["flow"] == pytest.approx(np.sum(base.step_record["road_v"]) / 30.0)
    assert authors["action"] == pytest.approx(10.0 * 2 / 3)  # sum 2 / (n + 1)


@pytest.mark.parametrize("speed, pays", [(19.5, True), (16.0, False)])
def test_keeping_speed_pays_above_18_m_s(make_env, speed, pays):
    comps, _ = reward_after({"speed_limit": 25.0}, {}, [(True, "straight", 1, 40.0, speed)], make_env)
    assert comps["action"] == (10.0 if pays else 0.0)


# --- profile resolution -----------------------------------------------------------------
def test_authors_profile_resolves_into_config_and_flags_override_it(tmp_path):
    from sb3_diffrew.cli import train

    assert train.main(["--profile", "authors", "--algo", "qmix", "--episodes", "1", "--run-dir",
                       str(tmp_path), "--run-name", "a", "--flow-per-lane", "200",
                       "--set", "reward.dr_headway=12", "--no-progress"]) == 0
    cfg = yaml.safe_load((tmp_path / "a" / "config.yaml").read_text())
    assert cfg["profile"] == "authors" and cfg["n_seats"] == 25
    assert cfg["env"]["depart_speed"] == 5.0 and cfg["env"]["inflow"] == "periodic"
    assert cfg["env"]["flow_per_lane"] == 200.0  # the flag beats the profile's 340
    assert cfg["reward_config"]["dr_safety"] == "headway" and cfg["reward_config"]["dr_headway"] == 12.0
    assert cfg["hyperparams"]["learning_rate"] == 5e-4 and cfg["hyperparams"]["local_q_l1"] == 0.1


def test_a_run_is_evaluated_under_the_other_profile(tmp_path):
    from sb3_diffrew.cli import evaluate, train

    assert train.main(["--profile", "authors", "--episodes", "1", "--run-dir", str(tmp_path),
                       "--run-name", "a", "--eval-every", "0", "--no-progress"]) == 0
    assert evaluate.main([str(tmp_path / "a"), "--profile", "paper", "--trials", "1", "--episodes", "1",
                          "--no-reference", "--no-progress"]) == 0
    row = (tmp_path / "a" / "eval" / "greedy_paper_p0.5_f250" / "metrics.csv").read_text()
    # trained under authors (its setting: the profile and what the run changes), run in paper
    assert '"authors + episodes=1, eval_every=0",paper,' in row and ",250.0," in row
    assert not (tmp_path / "a" / "eval" / "greedy_authors_p0.5_f340").exists()  # its own: untouched


def test_parallel_env_takes_a_profile_and_keywords_on_top():
    env = highway_v0.parallel_env(profile="authors", penetration=0.25)
    assert env.config.inflow == "periodic" and env.config.n_slots == 25 and env.config.penetration == 0.25
    with pytest.raises(ValueError, match="allowed are"):
        highway_v0.parallel_env(profile="text")


def test_a_run_folder_from_before_the_profiles_reads_as_what_it_ran(tmp_path):
    old = {"algo": "mappo", "reward": "dr", "env": {"penetration": 0.5},
           "reward_config": {"dr_high_speed": 0.8}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = load_config(tmp_path)
    assert cfg.profile == "paper" and cfg.scenario.depart_speed is None  # SUMO's "max"
    settings = cfg.reward_settings
    assert settings.dr_keep_speed == pytest.approx(20.0) and settings.dr_keep_speed_on == "prev"


# --- QMIX options of the authors' code ----------------------------------------------------
@pytest.fixture(scope="module")
def real_qmix_batch():
    """A QMIX model and a batch of episodes collected on the real highway."""
    import torch as th

    from envs.highway.config import HighwayConfig
    from sb3_diffrew.algos.qmix import QMIX
    from sb3_diffrew.vec.vec_env import make_vec_env

    venv = make_vec_env(HighwayConfig(episode_steps=20, penetration=1.0), "dr", n_seats=4,
                        with_state=True, env_in_learner=True)
    model = QMIX("QMIXPolicy", venv, seed=0, batch_size=2, learning_starts_episodes=100, buffer_size=4)
    model.learn(total_timesteps=3 * 20 * 4)
    sample = model.replay_buffer.sample(2)
    venv.close()
    return model, {k: th.as_tensor(v) for k, v in sample.items()}


def qmix_like(model, **options):
    from sb3_diffrew.algos.qmix import QMIX

    other = QMIX("QMIXPolicy", None, dims=model.dims, seed=0, buffer_size=4, **options)
    other.policy.load_state_dict(model.policy.state_dict(), strict=False)
    return other


def test_zero_state_makes_the_mixer_ignore_the_state(real_qmix_batch):
    import torch as th

    model, batch = real_qmix_batch
    other_state = dict(batch, state=batch["state"] + 5.0 * th.randn_like(batch["state"]))
    assert model.loss(other_state).item() != pytest.approx(model.loss(batch).item())
    zero = qmix_like(model, zero_state=True)
    assert zero.loss(other_state).item() == pytest.approx(zero.loss(batch).item())


def test_mix_empty_seats_lets_empty_slots_reach_the_mixer(real_qmix_batch):
    import torch as th

    model, batch = real_qmix_batch
    assert (~batch["active"]).any()  # the real episodes have empty slots
    noisy = batch["obs"].clone()
    noisy[~batch["active"]] = 10.0 * th.randn_like(noisy[~batch["active"]])
    changed = dict(batch, obs=noisy)
    assert model.loss(changed).item() == pytest.approx(model.loss(batch).item())
    padded = qmix_like(model, mix_empty_seats=True)
    assert padded.loss(changed).item() != pytest.approx(padded.loss(batch).item())


def test_local_q_l1_adds_a_local_head_pulled_towards_zero(real_qmix_batch):
    import torch as th

    model, batch = real_qmix_batch
    with_head = qmix_like(model, local_q_l1=0.1)
    assert with_head.policy.agent.local is not None and model.policy.agent.local is None
    with th.no_grad():
        for agent in (with_head.policy.agent, with_head.policy.target_agent):
            agent.local.weight.zero_()
            agent.local.bias.zero_()
    assert with_head.loss(batch).item() == pytest.approx(model.loss(batch).item())  # zero head: no term
    with th.no_grad():
        with_head.policy.agent.local.bias.fill_(10.0)  # |local| = 10 on every action
    full = with_head.loss(batch).item()
    with_head.local_q_l1 = 0.0  # the same Q-values without the L1 term
    assert full - with_head.loss(batch).item() == pytest.approx(0.1 * 10.0, abs=0.01)


def test_position_seat_order_sorts_the_seats_by_position_every_step():
    from envs.highway.config import HighwayConfig
    from sb3_diffrew.vec.seats import SeatedEnv

    env = SeatedEnv(HighwayConfig(penetration=1.0, warmup_steps=150), "dr", n_seats=8,
                        seat_order="position")
    try:
        env.reset(seed=0)
        for _ in range(30):
            env.step(np.full(env.n_seats, KEEP))
            seated = [a for a in env._occupant if a is not None]
            xs = [env.base._x[k] for k in seated]  # seats hold slots
            assert len(seated) >= 2 and xs == sorted(xs)
            assert env._occupant[: len(seated)] == seated  # the lowest seats, no holes
    finally:
        env.close()


@pytest.mark.parametrize("penetration, seats", [(0.25, 8), (0.5, 8), (0.75, 20), (1.0, 20)])
def test_default_seats_follow_the_penetration(penetration, seats):
    from sb3_diffrew.cli import train

    args, _ = train.parse_args(["--penetration", str(penetration)])
    assert train.build_config(args).n_seats == seats
    args, _ = train.parse_args(["--penetration", str(penetration), "--n-seats", "4"])
    assert train.build_config(args).n_seats == 4  # an explicit flag wins


def test_every_default_is_the_papers_or_listed_with_its_source():
    """Each HighwayConfig, RewardConfig, run and algorithm default has a source, and every one
    that is not the paper's text (nor a mere execution setting) is named in docs/profiles.md."""
    import dataclasses
    from pathlib import Path

    from envs.highway.config import HighwayConfig
    from sb3_diffrew.algos import ALGO_NAMES, default_hyperparams, hyperparam_sources
    from sb3_diffrew.rewards import RewardConfig
    from sb3_diffrew.run import RunConfig
    from sb3_diffrew.sources import SOURCE_KINDS, documented_name
    from sb3_diffrew.sources import SOURCES as SETTING_SOURCES

    SOURCES = {**SETTING_SOURCES, **hyperparam_sources()}

    keys = {f"env.{f.name}" for f in dataclasses.fields(HighwayConfig)}
    keys |= {f"reward.{f.name}" for f in dataclasses.fields(RewardConfig)}
    keys |= {f"run.{f.name}" for f in dataclasses.fields(RunConfig)
             if f.name not in ("env", "reward_config", "hyperparams", "schedule")}
    keys |= {f"{algo}.{hp}" for algo in ALGO_NAMES for hp in default_hyperparams(algo)}
    assert sorted(keys - set(SOURCES)) == []  # a new default must say where it comes from
    assert sorted(set(SOURCES) - keys) == []
    assert set(SOURCES.values()) <= set(SOURCE_KINDS)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "profiles.md").read_text()
    missing = sorted(k for k, kind in SOURCES.items()
                     if kind not in ("paper", "tooling") and documented_name(k) not in doc)
    assert missing == []
