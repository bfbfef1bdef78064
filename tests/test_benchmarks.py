"""The benchmarks' own measuring devices, where a wrong one would mislead silently."""

from __future__ import annotations

from benchmarks.env_floor import recorded_env_loop, replay_loop
from envs.highway.config import HighwayConfig


def test_env_floor_replays_the_env_loops_own_simulation():
    """env_floor.py's floor is only the env loop's cost without the env's Python if its
    replay is the same simulation: the same vehicles at the same places, step for step."""
    cfg = HighwayConfig()
    rec = recorded_env_loop(cfg, 400, seed=3)
    assert sum(len(a) for a in rec.agents) > 400  # CAVs were driven, not an empty road
    _, diverged, last_read = replay_loop(cfg, 3, rec)
    assert diverged == 0
    assert last_read == rec.last_read and last_read

    # The check can fail: a replay without the env's speed commands ends elsewhere.
    no_speed = rec._replace(per_step=[[c for c in calls if c[0].__name__ != "setSpeed"]
                                      for calls in rec.per_step])
    _, diverged, drifted = replay_loop(cfg, 3, no_speed)
    assert diverged > 0 and drifted != rec.last_read


def test_greedy_gap_reads_the_lane_change_mass_where_a_change_is_needed(tmp_path):
    """The diagnosis of a failing greedy policy, on a real (barely trained) run: every counted
    decision is of a CAV outside its target lanes, with probabilities that add up."""
    import numpy as np
    from test_training import run_train

    from benchmarks.greedy_gap import measure

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    m = measure(run, episodes=2, seed=3, model_name="final")
    assert len(m["p_toward"]) > 0
    assert np.all((m["p_toward"] >= 0) & (m["p_toward"] + m["p_hold"] <= 1.0 + 1e-6))
    assert set(np.unique(m["argmax_toward"])) <= {0.0, 1.0}


def test_learning_curve_evaluates_the_checkpoint_nearest_each_mark_and_the_final_model(tmp_path):
    """A curve point labelled "episode 2" must be the model trained for about 2 episodes, and
    the last point the run's final model, not a checkpoint before it."""
    from test_training import run_train

    from benchmarks.learning_curve import evaluated_models

    run = run_train(tmp_path, "madqn", "dr", episodes=4)
    picked = evaluated_models(run, every=2)
    assert [episodes for episodes, _ in picked] == [2, 4]
    assert picked[0][1].name.startswith("ep_0000002") and picked[-1][1].name == "final.safetensors"


def test_q_margins_reads_the_greedy_choice_between_changing_and_holding(tmp_path):
    """q_margins' margin is positive exactly where the greedy action changes lanes: a wrong
    sign would turn its diagnosis of weaving upside down."""
    import numpy as np
    from test_training import run_train

    from benchmarks.q_margins import measure

    run = run_train(tmp_path, "madqn", "dr", episodes=2)
    m = measure(run, episodes=2, seed=3, model_name="final")
    assert len(m["margin"]) > 0 and np.isfinite(m["margin"]).all()
    assert set(np.unique(m["in_target"])) <= {0.0, 1.0}
    assert ((m["margin"] > 0) == (m["greedy_change"] > 0)).all()
    assert (m["q_scale"] >= np.abs(m["margin"]) / 2).all()  # a margin is a difference of two Qs


def test_collisions_reads_sumos_collisions_of_a_barely_trained_policy(tmp_path):
    """collisions.py's account comes from SUMO's own list: a barely trained policy collides
    (a probe that read nothing would call it safe), and every record is a real pair."""
    import numpy as np
    from test_training import run_train

    from benchmarks.collisions import measure

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    m = measure(run, episodes=4, seed=3, model_name="final")
    assert len(m["rear_end"]) > 0
    assert np.all(m["cav_collider"] + m["cav_victim"] >= 1)  # the env's collisions involve a CAV
    assert np.all((m["collider_speed"] >= 0) & (m["victim_speed"] >= 0))
    assert np.all((m["collider_lc_age"] >= 0) & (m["victim_lc_age"] >= 0))
    assert np.all(m["position"] >= 0)


def test_learning_curve_keeps_each_evaluated_model_so_a_repeat_goes_on_from_there(tmp_path):
    """A benchmark cut off mid-evaluation must not lose what it evaluated: repeating it reads
    the kept rows (here the final model is gone, so evaluating it again would fail)."""
    from test_training import run_train

    from benchmarks.learning_curve import curve_rows

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    first = curve_rows(run, every=2, eval_episodes=1)
    assert [(r["episodes"], r["mode"]) for r in first] == [(2, "greedy"), (2, "stochastic")]
    (run / "final.safetensors").unlink()
    import pandas as pd

    pd.testing.assert_frame_equal(pd.DataFrame(curve_rows(run, every=2, eval_episodes=1)),
                                  pd.DataFrame(first))  # NaN (no CAV ended) equals NaN


def test_lane_changes_sorts_each_change_by_where_it_takes_the_cav(tmp_path):
    """The weaving diagnosis: a change out of a straight CAV's target lanes is ``out_of_target``,
    one back is ``toward``; on a barely trained run every greedy change is sorted once."""
    import numpy as np
    from test_training import run_train

    from benchmarks.lane_changes import KINDS, kind_of, measure

    straight = (1, 2)
    assert KINDS[kind_of(1, -1, *straight)] == "out_of_target"
    assert KINDS[kind_of(0, +1, *straight)] == "toward"
    assert KINDS[kind_of(1, +1, *straight)] == "between_targets"
    assert KINDS[kind_of(2, +1, 0, 0)] == "further"
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    m = measure(run, episodes=2, seed=3, model_name="final")
    assert len(m["kind"]) > 0 and set(np.unique(m["kind"])) <= set(range(len(KINDS)))
    assert np.all((m["x"] >= 0) & (m["x"] <= 1.0 + 1e-6))


def test_every_kept_table_in_the_docs_is_its_files_text():
    """Numbers the docs quote from kept results are copied by benchmarks/docs_tables.py, never
    typed: a block that differs from its file fails here."""
    from benchmarks.docs_tables import BLOCK, ROOT, pages, rebased, refreshed, stale

    assert stale() == []
    # a kept file's own links (its figures, clips) still lead there from the page that quotes it
    body = "![a](x.png) [b](https://e.org) [c](#top) [d](f/t.csv)"
    assert rebased(body, ROOT / "benchmarks/results/s/stress.md", ROOT / "docs/page.md") == \
        ("![a](../benchmarks/results/s/x.png) [b](https://e.org) [c](#top) "
         "[d](../benchmarks/results/s/f/t.csv)")
    page = "<!-- kept: benchmarks/results/driver_team.md -->\ntyped by hand\n<!-- /kept -->\n"
    assert "typed by hand" not in refreshed(page) and BLOCK.search(page)
    assert pages()


def test_the_results_page_is_what_the_report_makes_of_the_kept_grid(tmp_path, monkeypatch):
    """docs/results.md and its tables are generated from results/paper-grid (no number typed):
    regenerated from the repository's files, they are the same to the byte."""
    from pathlib import Path

    from sb3_diffrew.report.__main__ import main

    root = Path(__file__).resolve().parents[1]
    page, folder = root / "docs" / "results.md", root / "docs" / "results"
    if not (root / "results" / "paper-grid" / "sweep.yaml").exists():
        assert not page.exists(), "docs/results.md without the kept grid it is made from"
        return
    monkeypatch.chdir(root)  # the report names the sweep by the path it was given
    kept_long = (root / "results" / "long-runs" / "sweep.yaml").exists()
    long = ["--long-runs", "results/long-runs"] if kept_long else []
    assert main(["results/paper-grid", *long, "--out", str(tmp_path / "results"),
                 "--page", str(tmp_path / "results.md")]) == 0
    assert (tmp_path / "results.md").read_text() == page.read_text()
    for name in ("report.md", "headline.md", "tables.csv", "comparisons.csv", "claims.csv", "missing.csv"):
        assert (tmp_path / "results" / name).read_text() == (folder / name).read_text(), name
