"""The merging zone (``envs/merge_v0.py``), a second scenario through the env seam: ramp CAVs
must leave the acceleration lane before the merge point, where one that did not is taken off
as ``wrong_lane``; SUMO's driver merges them; the rewards read the mainline as their target."""

from __future__ import annotations

import pytest
import yaml
from pettingzoo.test import parallel_api_test

from envs import merge_v0
from envs.merge.config import MergeConfig
from envs.registry import scenario, scenario_of
from sb3_diffrew.rewards import make_reward_env

FAST = {"warmup_steps": 100}


def _outcomes(env, steps: int, action=4) -> dict[tuple[str, str], int]:
    """(exit, origin) -> CAVs, origin read from the vehicle id (``cav_right_0``: the ramp)."""
    counts: dict[tuple[str, str], int] = {}
    for _ in range(steps):
        _, _, _, truncs, infos = env.step({a: action(a) if callable(action) else action for a in env.agents})
        for info in infos.values():
            if "exit" in info:
                key = (info["exit"], "ramp" if "_right_" in info["vehicle"] else "mainline")
                counts[key] = counts.get(key, 0) + 1
        if truncs and all(truncs.values()):
            env.reset()
    return counts


def test_the_merge_is_a_registered_scenario_with_the_highways_sizes():
    entry = scenario("merge-v0")
    config = entry.config("paper")
    assert isinstance(config, MergeConfig) and scenario_of(config) is entry
    assert config.n_lanes == 5 and config.target_lanes["right"] == (1, 2, 3, 4)
    assert entry.obs_dim(config) == 50 and entry.state_dim(config, 8) == 8 * 11 + 5 + 1


def test_a_merge_runs_folder_name_starts_with_its_scenario():
    from sb3_diffrew.run import RunConfig, default_run_name

    assert default_run_name(RunConfig(env_id="merge-v0")).startswith("merge-v0_mappo_dr_p0.5_s0_")
    assert default_run_name(RunConfig()).startswith("mappo_dr_p0.5_s0_")


@pytest.mark.parametrize("values, message", [
    ({"ramp_flow": -1.0}, "ramp_flow=-1.0 is out of range"),
    ({"objective_probs": (1 / 3, 1 / 3, 1 / 3)}, "every mainline vehicle goes straight on"),
    ({"exits": "all_lanes"}, "the merging zone has one exit"),
])
def test_a_merge_config_outside_the_scenario_is_refused_naming_it(values, message):
    with pytest.raises(ValueError, match=message):
        MergeConfig(**values)


def test_the_merge_env_passes_pettingzoos_parallel_api_test():
    env = merge_v0.parallel_env(penetration=1.0, **FAST)
    parallel_api_test(env, num_cycles=300)
    env.close()


def test_keeping_lane_misses_every_merge_and_sumos_driver_makes_them():
    """Under ``keep`` a ramp CAV reaches the merge point in lane 0 and leaves as wrong_lane
    (no collision with the CAVs behind it: it is taken off); SUMO's driver merges them."""
    keep = merge_v0.parallel_env(penetration=1.0, **FAST)
    keep.reset(seed=5)
    kept = _outcomes(keep, 1200)
    keep.close()
    assert kept.get(("wrong_lane", "ramp"), 0) >= 4
    assert kept.get(("wrong_lane", "mainline"), 0) == 0 and kept.get(("success", "mainline"), 0) >= 10
    assert sum(n for (outcome, _), n in kept.items() if outcome == "collision") <= 1
    sumo = merge_v0.parallel_env(penetration=1.0, cav_control="sumo", **FAST)
    sumo.reset(seed=5)
    driven = _outcomes(sumo, 1200)
    sumo.close()
    assert driven.get(("success", "ramp"), 0) >= 4 and not driven.get(("wrong_lane", "ramp"))


def test_a_ramp_cav_that_changes_left_merges_and_its_record_names_the_ramp():
    env = merge_v0.parallel_env(penetration=0.0, ramp_flow=0.0, flow_per_lane=0.0, **FAST)
    env.reset(seed=1)
    env.add_vehicle(cav=True, objective="right", lane=0, x=20.0, speed=15.0)
    env.step({})
    (agent,) = env.agents
    record = None
    exits = {}
    for _ in range(200):  # left once, then keep speed and lane
        _, _, _, _, infos = env.step({agent: 7 if record is None else 4} if env.agents else {})
        record = record or env.step_record
        exits.update({a: i["exit"] for a, i in infos.items() if "exit" in i})
        if exits:
            break
    env.close()
    assert record["goal"][0] == 2 and record["lane_prev"][0] == 0  # objective "right": the ramp
    assert exits == {agent: "success"}


def test_drs_potential_pays_a_ramp_cavs_step_into_the_mainline():
    """The mainline is a ramp CAV's target band: a step from the acceleration lane into it pays
    DR more than holding lane 0 at the same speed, and the record says it is now in target
    (what GR's intention term and arrival reward read)."""
    paid, in_target = {}, {}
    for action in (4, 7):  # hold, left
        env = make_reward_env(merge_v0.parallel_env(penetration=0.0, ramp_flow=0.0, flow_per_lane=0.0,
                                                    **FAST), "dr")
        env.reset(seed=1)
        env.unwrapped.add_vehicle(cav=True, objective="right", lane=0, x=50.0, speed=15.0)
        env.step({})
        (agent,) = env.agents
        _, rewards, _, _, _ = env.step({agent: action})
        paid[action], in_target[action] = rewards[agent], bool(env.unwrapped.step_record["in_target"][0])
        env.close()
    assert paid[7] > paid[4] and in_target == {4: False, 7: True}


def test_train_and_evaluate_run_on_the_merge_and_name_it(tmp_path):
    from sb3_diffrew.cli import evaluate, train

    argv = ["--env", "merge-v0", "--algo", "mappo", "--episodes", "2", "--run-dir", str(tmp_path),
            "--run-name", "merge", "--eval-every", "0", "--no-progress", "--set", "env.warmup_steps=50"]
    assert train.main(argv) == 0
    run = tmp_path / "merge"
    assert yaml.safe_load((run / "config.yaml").read_text())["env_id"] == "merge-v0"
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress"]) == 0
    assert list((run / "eval").rglob("*.csv"))


def test_a_merge_frame_ends_the_acceleration_lane_with_a_barrier():
    from envs.highway import render as rd

    env = merge_v0.parallel_env(penetration=0.5, render_mode="rgb_array", **FAST)
    env.reset(seed=2)
    env.step({a: 4 for a in env.agents})
    frame = env.render()
    env.close()
    scene = rd.Scene(250.0, 5, {}, [], [], [], [])
    road_end = rd.LEFT + int(250.0 * rd.PX_PER_M)
    lane0, lane1 = rd._lane_top(scene, 0) + rd.LANE_PX // 2, rd._lane_top(scene, 1) + rd.LANE_PX // 2
    assert tuple(frame[lane0, road_end]) == rd.BARRIER  # the lane does not go on
    assert tuple(frame[lane1, road_end + 4]) == rd.GOAL_COLOURS[1]  # the mainline's exit


def test_reference_drivers_alone_drive_the_scenario_evaluate_names(capsys):
    from sb3_diffrew.cli import evaluate

    assert evaluate.main(["--policy", "keep", "--env", "merge-v0", "--trials", "1", "--episodes", "1",
                          "--no-progress"]) == 0
    assert "keep" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:  # a run drives its own scenario
        evaluate.main(["latest", "--env", "merge-v0"])
    assert stop.value.code == 2 and "a run is evaluated in its own scenario" in capsys.readouterr().err
