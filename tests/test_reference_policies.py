"""Reference policies (keep, random, SUMO's own driver) and stochastic evaluation, through
the same protocol and table as trained runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
from test_training import run_train

from envs.highway.config import HighwayConfig
from envs.highway.scenario import EXIT_EDGES, ROAD
from sb3_diffrew.cli import evaluate
from sb3_diffrew.evaluation import evaluate_reference


def test_sumo_driven_cavs_change_lanes_by_themselves_and_ignore_actions(make_env):
    env = make_env(penetration=1.0, cav_control="sumo", warmup_steps=100)
    env.reset(seed=0)
    changes = 0
    for _ in range(300):
        env.step({a: 8 for a in env.agents})  # "accelerate, go left": ignored
        changes += int(np.count_nonzero(env.step_record["lane_change_cmd"]))
        assert (env.step_record["lane_change"] == env.step_record["lane_change_cmd"]).all()
    assert changes > 0


def _drive_alone(make_env, task: str, objective: str, lane: int, x: float, speed: float, steps: int):
    env = make_env(flow_per_lane=0.0, warmup_steps=0, cav_control="sumo", sumo_task=task)
    env.reset(seed=0)
    vid = env.add_vehicle(True, objective, lane, x, speed)
    env.step({})
    # a scripted vehicle starts on its lane's exit; traffic's CAVs start on their objective's
    env._sumo.vehicle.setRoute(vid, [ROAD, EXIT_EDGES[objective]])
    speeds, exits = [], []
    for _ in range(steps):
        env.step({})
        rec = env.step_record
        if len(rec["slots"]):
            speeds.append(float(rec["v"][0]))
            exits += [e for e in rec["exit"] if e]
    return np.array(speeds), exits


def test_sumo_reference_on_the_learned_cavs_task_leaves_from_a_wrong_lane(make_env):
    """The end-of-road rule of learned CAVs: 20 m before the end in the rightmost lane, a CAV
    bound left leaves as a wrong-lane exit rather than wait at the lane's end for a gap."""
    _, same = _drive_alone(make_env, "same", "left", 0, 225.0, 8.0, 100)
    _, own = _drive_alone(make_env, "own_route", "left", 0, 225.0, 8.0, 100)
    assert same == ["wrong_lane"]
    assert "wrong_lane" not in own


def test_sumo_reference_accelerates_within_the_action_space(make_env):
    speeds, _ = _drive_alone(make_env, "same", "right", 0, 0.0, 5.0, 40)
    own, _ = _drive_alone(make_env, "own_route", "right", 0, 0.0, 5.0, 40)
    assert np.diff(speeds).max() <= 2.0 * 0.1 + 1e-6  # acc_step x step length
    assert np.diff(own).max() > 0.25  # SUMO's own 2.6 m/s^2


def test_sumo_reference_succeeds_far_more_often_than_keeping_the_lane():
    cfg = HighwayConfig(penetration=1.0)
    keep = evaluate_reference("keep", cfg, trials=1, episodes=4, show_progress=False)
    sumo = evaluate_reference("sumo", cfg, trials=1, episodes=4, show_progress=False)
    assert keep["lc_freq_mean"] == 0.0
    assert sumo["success_rate_mean"] > keep["success_rate_mean"] + 30.0, (keep, sumo)


def test_every_run_evaluation_carries_keep_and_sumo_rows_and_says_greedy_or_stochastic(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--stochastic",
                          "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "Stochastic evaluation" in out and "sumo" in out and "keep" in out
    table = pd.read_csv(run / "eval" / "stochastic_paper_p1_f250" / "metrics.csv")  # its setting
    assert table["mode"].tolist() == ["stochastic", "stochastic", "reference", "reference"]
    assert table["algo"].tolist() == ["ippo", "ippo", "keep", "sumo"]
    assert table["model"].fillna("").tolist() == ["best", "final", "", ""]  # both models, said so


def test_reference_policies_need_no_run_folder(capsys):
    assert evaluate.main(["--policy", "random", "--trials", "1", "--episodes", "1",
                          "--penetration", "0.25", "--no-progress"]) == 0
    assert "random" in capsys.readouterr().out
    try:
        evaluate.main(["--no-progress"])  # neither a run nor a policy
    except SystemExit as stop:
        assert stop.code == 2
    else:
        raise AssertionError("evaluate.py without runs or --policy must exit 2")
