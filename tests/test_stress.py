"""The stress matrix: models and references on the same episodes of each condition, kept row
by row, nothing written into the run folders."""

from __future__ import annotations

import pandas as pd
from test_training import run_train

from sb3_diffrew.stress import main as stress_main


def test_the_stress_matrix_drives_every_model_beside_keep_and_sumo_and_resumes(tmp_path):
    runs = [run_train(tmp_path / f"s{s}", "ippo", "dr", episodes=2, extra=["--seed", str(s)]) for s in (0, 1)]
    before = {run: sorted(p.name for p in run.iterdir()) for run in runs}
    out = tmp_path / "stress"
    argv = [*map(str, runs), "--axis", "noise=0,2", "--axis", "flow_per_lane=250", "--trials", "1",
            "--episodes", "1", "--out", str(out), "--failures", "0"]
    assert stress_main(argv) == 0
    rows = pd.read_csv(out / "stress.csv")
    # 3 conditions x (2 seeds' models + keep + sumo: one reference per scenario, the seeds share it)
    assert len(rows) == 3 * 4
    drivers = set(rows["driver"])
    assert {"keep", "sumo"} < drivers and len(drivers) == 3  # the two seeds are one driver
    assert set(zip(rows["axis"], rows["value"])) == {("noise", 0.0), ("noise", 2.0), ("flow_per_lane", 250.0)}
    text = (out / "stress.md").read_text()
    assert "### noise" in text and "### flow_per_lane" in text and "SUMO's driver succeeds" in text
    assert "Drivers:\n\n- `ippo+dr (" in text  # each driver's setting named
    assert (out / "stress_success.png").stat().st_size > 0 and (out / "stress_collisions.png").exists()
    assert {run: sorted(p.name for p in run.iterdir()) for run in runs} == before  # nothing written there
    kept = sorted((out / "rows").glob("*/*.json"))
    assert len(kept) == 12
    stamps = {p: p.stat().st_mtime_ns for p in kept[1:]}
    kept[0].unlink()  # as if the command had stopped before this row
    assert stress_main(argv) == 0
    assert kept[0].exists() and all(p.stat().st_mtime_ns == t for p, t in stamps.items())  # the rest reused
    pd.testing.assert_frame_equal(pd.read_csv(out / "stress.csv"), rows)
    assert stress_main([*argv, "--summary-only"]) == 0  # the tables from the kept rows alone
    pd.testing.assert_frame_equal(pd.read_csv(out / "stress.csv"), rows)


def test_an_unknown_axis_or_a_run_without_best_exits_2(tmp_path, capsys):
    import pytest

    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    with pytest.raises(SystemExit) as stop:
        stress_main([str(run), "--axis", "gravity=1,2"])
    assert stop.value.code == 2 and "gravity" in capsys.readouterr().err
    (run / "best.safetensors").unlink()
    with pytest.raises(SystemExit) as stop:
        stress_main([str(run), "--out", str(tmp_path / "s")])
    assert stop.value.code == 2 and "no best model" in capsys.readouterr().err


def test_a_failure_found_in_an_evaluation_replays_at_the_same_decision(tmp_path):
    """A barely trained policy collides or leaves in a wrong lane; each failure's trial seed,
    episode and decision replay it deterministically, on film."""
    from sb3_diffrew.cli import evaluate

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    out = tmp_path / "failures"
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "3", "--seed", "3", "--no-progress",
                          "--no-reference", "--save-failures", str(out), "--max-clips", "1"]) == 0
    found = pd.read_csv(out / run.name / "failures.csv")
    assert len(found) > 0 and set(found["outcome"]) <= {"collision", "wrong_lane", "stalled"}
    first = found.iloc[0]
    assert (out / run.name / first["clip"]).stat().st_size > 0
    from sb3_diffrew.replay import replay

    _, seen = replay(run, int(first["trial_seed"]), int(first["episode"]), int(first["step"]),
                     tmp_path / "again.mp4", before=2, after=0)
    assert seen  # the same failure at the same decision
    assert "--trial-seed" in first["command"] and "sb3_diffrew.replay" in first["command"]


def test_the_worst_stress_cell_links_to_failures_that_replay_under_its_condition(tmp_path, capsys):
    """``--failures 1``: the lowest-success cell of a barely trained driver is driven again, its
    failures listed with commands that name the condition, the first filmed; the command
    replays it at the same decision. A condition the scenario does not have exits 2."""
    import pytest

    from sb3_diffrew.replay import main as replay_main
    from sb3_diffrew.replay import replay

    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=2)
    out = tmp_path / "stress"
    argv = [str(run), "--axis", "flow_per_lane=250,500", "--trials", "1", "--episodes", "3", "--seed", "3",
            "--out", str(out), "--failures", "1", "--clips", "1"]
    assert stress_main(argv) == 0
    summary = pd.read_csv(out / "stress.csv")
    ours = summary[summary["driver"].str.startswith("ippo+dr")].sort_values("success_rate_mean")
    worst = ours.iloc[0]["value"]
    table = out / "failures" / f"flow_per_lane={worst:g}" / run.name / "failures.csv"
    found = pd.read_csv(table)
    assert len(found) > 0 and found["command"].str.contains(f"--condition flow_per_lane={worst:g}").all()
    assert (table.parent / found["clip"].iloc[0]).stat().st_size > 0
    text = (out / "stress.md").read_text()
    assert "### Worst cells: failures you can replay" in text and f"failures/flow_per_lane={worst:g}/" in text
    first = found.iloc[0]
    _, seen = replay(run, int(first["trial_seed"]), int(first["episode"]), int(first["step"]),
                     tmp_path / "again.mp4", before=1, after=0, condition=("flow_per_lane", worst))
    assert seen
    stamp = table.stat().st_mtime_ns
    assert stress_main([*argv, "--summary-only"]) == 0 and table.stat().st_mtime_ns == stamp  # kept, reused
    assert "### Worst cells" in (out / "stress.md").read_text()
    # two axes at the run's own values are one scenario: its failures are linked once
    from sb3_diffrew.run import load_config
    from sb3_diffrew.stress import driver_of, worst_cells

    me, own = driver_of(run), load_config(run).scenario.penetration
    same = pd.DataFrame([{"axis": "penetration", "value": own, "driver": me, "success_rate": 50.0,
                          "collisions_per_cav": 0.1},
                         {"axis": "flow_per_lane", "value": 250.0, "driver": me, "success_rate": 50.0,
                          "collisions_per_cav": 0.1},
                         {"axis": "flow_per_lane", "value": 500.0, "driver": me, "success_rate": 60.0,
                          "collisions_per_cav": 0.1}])
    assert worst_cells(same, 2, [run]) == [("penetration", own, me), ("flow_per_lane", 500.0, me)]
    assert worst_cells(same, 0, [run]) == []
    with pytest.raises(SystemExit) as stop:
        replay_main([str(run), "--trial-seed", "3", "--episode", "0", "--step", "1",
                     "--condition", "gravity=2"])
    assert stop.value.code == 2 and "gravity" in capsys.readouterr().err


def test_success_per_objective_is_tabulated_with_its_interval_when_asked():
    """merge-v0's ramp CAVs (objective right) beside the whole; a row kept before the
    per-objective counts existed reads as n/a, not as an error."""
    from sb3_diffrew.stress import markdown, summarise

    rows = [{"axis": "flow_per_lane", "value": 250.0, "driver": "ippo+dr", "seed": s,
             "success_rate_mean": 90.0 + s, "success_rate_right_mean": 70.0 + 2 * s,
             "collisions_per_cav_mean": 0.0, "lc_freq_mean": 5.0, "avg_speed_mean": 15.0}
            for s in range(3)]
    rows.append({"axis": "flow_per_lane", "value": 250.0, "driver": "keep", "seed": 0,
                 "success_rate_mean": 70.0, "collisions_per_cav_mean": 0.0, "lc_freq_mean": 0.0,
                 "avg_speed_mean": 10.0})
    summary = summarise(rows)
    ours = summary[summary["driver"] == "ippo+dr"].iloc[0]
    assert ours["success_rate_right"] == 72.0 and ours["success_rate_right_lo"] < 72.0
    text = markdown(summary, "cmd", 3, 50, 1000, objectives=("right",))
    assert "| right success (%) |" in text
    assert "| 250 | ippo+dr | 3 | 91.0 [" in text and "| 250 | keep | 1 | 70.0 | n/a |" in text
    assert "right success" not in markdown(summary, "cmd", 3, 50, 1000)
