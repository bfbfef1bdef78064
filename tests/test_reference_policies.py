"""Reference policies (keep, random, SUMO's own driver) and stochastic evaluation, through
the same protocol and table as trained runs."""

from __future__ import annotations

import numpy as np
import pandas as pd
from test_training import run_train

import evaluate
from envs.highway.config import HighwayConfig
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


def test_sumo_reference_succeeds_far_more_often_than_keeping_the_lane():
    cfg = HighwayConfig(penetration=1.0)
    keep = evaluate_reference("keep", cfg, trials=1, episodes=4, show_progress=False)
    sumo = evaluate_reference("sumo", cfg, trials=1, episodes=4, show_progress=False)
    assert keep["lc_freq_mean"] == 0.0
    assert sumo["success_rate_mean"] > keep["success_rate_mean"] + 30.0, (keep, sumo)


def test_every_run_evaluation_carries_keep_and_sumo_rows_and_says_greedy_or_stochastic(tmp_path, capsys):
    run = run_train(tmp_path, "mappo", "dr", episodes=1)
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--stochastic",
                          "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "Stochastic evaluation" in out and "sumo" in out and "keep" in out
    table = pd.read_csv(run / "eval" / "metrics.csv")
    assert table["mode"].tolist() == ["stochastic", "reference", "reference"]
    assert table["algo"].tolist() == ["mappo", "keep", "sumo"]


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
