"""sweep.py on a real local Ray, and the report built from its run folders."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_diffrew.cli import sweep
from sb3_diffrew.persistence import REPLAY_FILE
from sb3_diffrew.report import build_report
from sb3_diffrew.run import load_config, own_eval_dir
from sb3_diffrew.sweep import DONE_FILE

REPO = Path(__file__).resolve().parent.parent
TINY = ["--algos", "ippo", "madqn", "--rewards", "dr", "gr", "--penetrations", "0.5", "--seeds", "0",
        "--episodes", "2", "--eval-trials", "1", "--eval-episodes", "1", "--cpus-per-run", "1",
        "--num-cpus", "2", "--no-progress"]


def run_sweep(args: list[str], sweep_dir: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "sweep.py", *args, "--sweep-dir", str(sweep_dir)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def logs(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted((folder / "logs").glob("*.log"))}


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sweeps")
    done = run_sweep([*TINY, "--name", "tiny"], root)
    assert done.returncode == 0, done.stdout + done.stderr
    return root / "tiny"


def test_tiny_sweep_trains_and_evaluates_every_cell(tiny_sweep):
    cells = sorted(p.name for p in (tiny_sweep / "runs").iterdir())
    assert cells == ["ippo_dr_p0.5_s0", "ippo_gr_p0.5_s0", "madqn_dr_p0.5_s0", "madqn_gr_p0.5_s0"]
    for name in cells:
        run = tiny_sweep / "runs" / name
        assert (run / DONE_FILE).exists() and (run / "config.yaml").exists()
        assert len(pd.read_csv(run / "progress.csv")) == 2  # the budget, in episodes
        trials = pd.read_csv(own_eval_dir(run, load_config(run)) / "trials.csv")
        assert sorted(trials["model"]) == ["best", "final"]  # 1 trial of each model


def test_report_of_a_sweep_has_every_cell_beside_the_paper(tiny_sweep, tmp_path):
    report = build_report([tiny_sweep], tmp_path, window=1)
    tables = pd.read_csv(tmp_path / "tables.csv")
    assert len(tables) == 4 * 6  # 4 cells x the paper's 4 metrics and our 2 beside them
    ours = tables["metric"].isin(["lc_freq", "collisions_per_cav"])
    assert tables[~ours]["paper_mean"].notna().all()  # every paper column has its value beside it
    assert tables[ours]["paper_mean"].isna().all()
    text = report.read_text()
    assert "Table 4: MADQN" in text and "Table 5: IPPO" in text and "missing" not in text.split("##")[3]
    assert "`best` model" in text and "per CAV-step" in text
    claims = pd.read_csv(tmp_path / "claims.csv")
    assert len(claims) == 10 and claims["claim"].str.contains("stability").any()
    assert claims["claim"].str.contains("collisions per CAV").any()
    assert claims["claim"].str.contains("Avg. Speed").any()
    assert claims["claim"].str.contains("CR's return").any()
    # one seed a cell: nothing can be decided, and nothing is counted as a loss
    assert (claims["untestable"] == claims[["supported", "contradicted", "undecided", "untestable"]]
            .sum(axis=1)).all()
    assert set(pd.read_csv(tmp_path / "stability.csv")["algo"]) == {"ippo", "madqn"}  # one row per run
    assert "episodes_to_threshold" in pd.read_csv(tmp_path / "convergence.csv").columns
    run = tiny_sweep / "runs" / "ippo_dr_p0.5_s0"
    trials = pd.read_csv(own_eval_dir(run, load_config(run)) / "trials.csv")
    row = tables[(tables["algo"] == "ippo") & (tables["reward"] == "dr") & (tables["metric"] == "avg_speed")]
    assert row["mean"].iloc[0] == trials[trials["model"] == "best"]["avg_speed"].mean()  # best's, said so
    comparisons = pd.read_csv(tmp_path / "comparisons.csv")
    assert len(comparisons) == 2 * 6 and set(comparisons["comparison"]) == {"dr-gr"}  # per algorithm, metric
    for png in ("fig3_return.png", "fig3_success.png", "fig3_collisions.png"):
        assert (tmp_path / png).stat().st_size > 0


def test_report_marks_cells_without_an_evaluation_as_missing(tiny_sweep, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(tiny_sweep, partial)
    shutil.rmtree(partial / "runs" / "ippo_gr_p0.5_s0" / "eval")
    build_report([partial], tmp_path / "report", window=1)
    missing = pd.read_csv(tmp_path / "report" / "missing.csv")
    assert missing[["algo", "reward"]].values.tolist() == [["ippo", "gr"]]
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| 50% | GR | 0/1 | missing" in text
    coverage = text.split("## What the grid does not cover yet")[1]  # seeds evaluated / declared
    assert "1 of the 4 declared runs have no evaluation" in coverage and "| IPPO | GR | 0/1 |" in coverage
    assert "| IPPO | DR | 1/1 |" in coverage


def test_report_leaves_out_a_run_still_training_and_says_so(tiny_sweep, tmp_path):
    """A carried cell (a checkpoint, no final model yet): its partial curve must not count as a
    whole run's in the convergence and return claims."""
    partial = tmp_path / "training"
    shutil.copytree(tiny_sweep, partial)
    (partial / "runs" / "ippo_gr_p0.5_s0" / "final.safetensors").unlink()
    build_report([partial], tmp_path / "report", window=1)
    text = (tmp_path / "report" / "report.md").read_text()
    assert "3 run folders of this setting" in text
    assert "1 still training, left out until they finish (ippo_gr_p0.5_s0)." in text
    missing = pd.read_csv(tmp_path / "report" / "missing.csv")
    assert missing[["algo", "reward"]].values.tolist() == [["ippo", "gr"]]


def test_report_of_a_sweep_with_no_evaluation_yet_lists_every_cell_as_missing(tiny_sweep, tmp_path):
    partial = tmp_path / "untested"
    shutil.copytree(tiny_sweep, partial)
    for run in (partial / "runs").iterdir():
        shutil.rmtree(run / "eval")
    build_report([partial], tmp_path / "report", window=1)
    assert len(pd.read_csv(tmp_path / "report" / "missing.csv")) == 4


def test_finished_cells_record_their_cost_and_the_dry_run_prices_the_grid_from_it(tiny_sweep):
    """Each finished cell keeps its training and evaluation seconds; ``--dry-run`` turns them
    into minutes per cell and hours for the grid at its budget and at the paper's 50,000."""
    import json

    for run in (tiny_sweep / "runs").iterdir():
        done = json.loads((run / DONE_FILE).read_text())
        assert done["train_s"] > 0 and done["evaluate_s"] > 0, run.name
    out = run_sweep([*TINY, "--name", "tiny", "--dry-run"], tiny_sweep.parent, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "measured per cell" in out.stdout and "ippo" in out.stdout.split("measured per cell")[1]
    assert "at 50000 episodes" in out.stdout and "64-core node" in out.stdout
    assert "the 0 cells not done: 0.0 h" in out.stdout


def test_training_seconds_add_the_sessions_of_a_resumed_run(tmp_path):
    """A resumed run's ``time_s`` starts again at 0: its cost is the sum of its sessions."""
    from sb3_diffrew.sweep.cells import training_seconds

    (tmp_path / "progress.csv").write_text("episode,time_s\n1,10.0\n2,20.0\n3,5.0\n4,12.5\n")
    assert training_seconds(tmp_path) == 32.5
    assert training_seconds(tmp_path / "none") is None


def test_training_seconds_leave_out_a_stopped_process(tmp_path):
    """A run paused (SIGSTOP) for an hour between two episodes did not train for that hour."""
    from sb3_diffrew.sweep.cells import training_seconds

    (tmp_path / "progress.csv").write_text("episode,time_s\n1,10.0\n2,11.0\n3,3611.0\n4,3612.5\n")
    assert training_seconds(tmp_path) == 12.5


def test_running_a_finished_sweep_again_trains_nothing(tiny_sweep):
    before = logs(tiny_sweep)
    again = run_sweep([*TINY, "--name", "tiny"], tiny_sweep.parent, timeout=60)
    assert again.returncode == 0, again.stderr
    assert "are done" in again.stdout
    assert logs(tiny_sweep) == before  # no train.py or evaluate.py was started


@pytest.mark.slow  # ~60 s: two cells of 30 episodes one after the other, a Ctrl-C, a resume
def test_sweep_stopped_mid_run_resumes_without_redoing_finished_cells(tmp_path):
    args = ["--algos", "ippo", "--rewards", "dr", "gr", "--penetrations", "0.5", "--seeds", "0",
            "--episodes", "30", "--eval-trials", "1", "--eval-episodes", "1", "--cpus-per-run", "1",
            "--num-cpus", "2", "--max-concurrent", "1", "--no-progress", "--name", "stop"]
    folder = tmp_path / "stop"
    proc = subprocess.Popen([sys.executable, "sweep.py", *args, "--sweep-dir", str(tmp_path)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    runs = folder / "runs"
    while time.monotonic() < deadline:  # one cell done, the other one training
        done = list(runs.glob(f"*/{DONE_FILE}")) if runs.exists() else []
        started = [p for p in runs.glob("*/progress.csv") if not (p.parent / DONE_FILE).exists()] \
            if runs.exists() else []
        if done and started:
            break
        time.sleep(0.5)
    else:
        proc.kill()
        pytest.fail("the sweep did not reach its second cell in time")
    finished = done[0].parent.name
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    out = proc.communicate(timeout=180)[0]
    assert proc.returncode != 0, out
    assert len(list(runs.glob(f"*/{DONE_FILE}"))) == 1
    first_log = (folder / "logs" / f"{finished}.log").read_text()
    resumed = run_sweep(args, tmp_path)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert len(list(runs.glob(f"*/{DONE_FILE}"))) == 2
    assert (folder / "logs" / f"{finished}.log").read_text() == first_log  # not run again
    for run in runs.iterdir():
        assert len(pd.read_csv(run / "progress.csv")) == 30  # no episode lost or logged twice


def test_a_failing_cell_is_retried_and_recorded_while_the_others_finish(tmp_path):
    args = ["--algos", "ippo", "--rewards", "dr", "gr", "--penetrations", "0.5", "--seeds", "0",
            "--episodes", "2", "--eval-trials", "1", "--eval-episodes", "1", "--cpus-per-run", "1",
            "--num-cpus", "2", "--max-retries", "1", "--no-progress", "--name", "fail"]
    broken = tmp_path / "fail" / "runs" / "ippo_gr_p0.5_s0"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.yaml").write_text("algo: [unclosed\n")  # train.py --resume exits 2 on it
    (broken / "checkpoints" / "ep_0000001.safetensors").write_bytes(b"not a model")
    done = run_sweep(args, tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert (tmp_path / "fail" / "runs" / "ippo_dr_p0.5_s0" / DONE_FILE).exists()
    failures = pd.read_csv(tmp_path / "fail" / "failures.csv")
    assert failures["cell"].tolist() == ["ippo_gr_p0.5_s0"]
    log = (tmp_path / "fail" / "logs" / "ippo_gr_p0.5_s0.log").read_text()
    assert log.count("sb3_diffrew.cli.train --no-progress --resume") == 2  # the first try and one retry


@pytest.mark.parametrize("bad, message", [
    (["--algos", "ppo"], "rejects"),
    (["--penetrations", "1.5"], "penetration"),
    (["--set", "no_such_hyperparameter=1"], "no_such_hyperparameter"),
    (["--seeds", "0", "0"], "twice"),
    (["--cpus-per-run", "64"], "never start"),
    (["--eval-episodes", "0"], "eval-episodes"),
])
def test_bad_sweep_arguments_exit_2_before_ray_starts(tmp_path, capsys, bad, message):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["--name", "bad", "--sweep-dir", str(tmp_path), "--num-cpus", "2", *bad])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_resuming_a_sweep_with_other_settings_is_refused(tiny_sweep, capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main([*TINY, "--name", "tiny", "--sweep-dir", str(tiny_sweep.parent),
                    "--set", "learning_rate=0.001"])
    assert exit_info.value.code == 2
    assert "other settings" in capsys.readouterr().err


def test_report_of_plain_run_folders_and_of_two_profiles_keeps_them_apart(tiny_sweep, tmp_path):
    import yaml

    runs = tmp_path / "runs"
    shutil.copytree(tiny_sweep / "runs", runs)  # plain run folders, no sweep.yaml
    other = runs / "ippo_dr_p0.5_s0"
    cfg = yaml.safe_load((other / "config.yaml").read_text())
    cfg["profile"] = "authors"
    (other / "config.yaml").write_text(yaml.safe_dump(cfg))
    (other / "eval" / "greedy_paper_p0.5_f250").rename(other / "eval" / "greedy_authors_p0.5_f250")
    index = build_report([runs], tmp_path / "report", window=1)
    assert "[authors + " in index.read_text()  # the setting: the profile and what the run changes
    paper, = (tmp_path / "report").glob("paper+*")
    authors, = (tmp_path / "report").glob("authors+*")
    paper, authors = pd.read_csv(paper / "tables.csv"), pd.read_csv(authors / "tables.csv")
    assert len(paper) == 3 * 6 and len(authors) == 1 * 6  # never merged into one cell


def test_long_runs_give_figure_3_and_the_later_stages_claim_and_must_be_of_one_setting(
        tiny_sweep, tmp_path, capsys):
    """``--long-runs``: their curves are Figure 3, the claim about the later training stages is
    computed on them (not on the grid), a table says when each took off (a run still training:
    as far as it has come, marked so); long runs of two settings would be two experiments in one
    figure, refused with exit 2."""
    import yaml

    from sb3_diffrew.report.__main__ import main as report_main

    long = tmp_path / "long"
    shutil.copytree(tiny_sweep / "runs", long)
    report = build_report([tiny_sweep], tmp_path / "report", window=1, long_runs=[long])
    text = report.read_text()
    assert "## Figure 3, from the long runs" in text and "(fig3_long_success.png)" in text
    assert (tmp_path / "report" / "fig3_long_return.png").exists()
    table = pd.read_csv(tmp_path / "report" / "long_runs.csv")
    assert len(table) == 4 and set(table["episodes"]) == {2}
    claims = pd.read_csv(tmp_path / "report" / "claims.csv").set_index("claim")
    assert claims.loc["CR's return is above GR's in the later training stages",
                      "computed_on"].startswith("the long runs'")
    (long / "madqn_gr_p0.5_s0" / "final.safetensors").unlink()  # as if still training
    build_report([tiny_sweep], tmp_path / "report", window=1, long_runs=[long])
    table = pd.read_csv(tmp_path / "report" / "long_runs.csv").set_index(["algo", "reward"])
    assert table.loc[("madqn", "gr"), "status"] == "training"
    assert table.loc[("ippo", "gr"), "status"] == "finished"
    assert "still training (drawn and listed" in (tmp_path / "report" / "report.md").read_text()
    line = (tmp_path / "report" / "headline.md").read_text().split("Long runs (Figure 3): ")[1]
    assert line.startswith("3 finished") and "training: madqn GR at episode" in line
    took = table[table["status"] == "finished"]  # each finished run's take-off, or that it had none
    for (algo, reward), row in took.iterrows():
        said = f"first at episode {int(row['episodes_to_threshold'])} of 2" \
            if pd.notna(row["episodes_to_threshold"]) else "not within 2 episodes"
        assert f"{algo} {reward.upper()} {said}" in line
    cfg = yaml.safe_load((long / "ippo_dr_p0.5_s0" / "config.yaml").read_text())
    cfg["profile"] = "authors"
    (long / "ippo_dr_p0.5_s0" / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(SystemExit) as exit_info:
        report_main([str(tiny_sweep), "--long-runs", str(long), "--out", str(tmp_path / "r2")])
    assert exit_info.value.code == 2 and "one setting" in capsys.readouterr().err


def test_a_sweep_runs_every_cell_at_one_seed_before_any_replicate():
    """The paper's grid stopped early still covers all 36 cells at seed 0."""
    from sb3_diffrew.sweep.cells import SweepSpec

    spec = SweepSpec(name="t", algos=["mappo", "qmix"], rewards=["dr", "gr"], penetrations=[0.25, 1.0],
                     seeds=[0, 1, 2])
    cells = spec.cells()
    assert [c.seed for c in cells] == [0] * 8 + [1] * 8 + [2] * 8
    assert [c.name for c in cells[:3]] == ["mappo_dr_p0.25_s0", "mappo_dr_p1_s0", "mappo_gr_p0.25_s0"]
    assert len({c.name for c in cells}) == 24


def test_qmix_runs_never_update_on_more_threads_than_their_reserved_cpus(tmp_path):
    """QMIX's updates may use the CPUs a run reserved (its env copies wait them out), never more."""
    from sb3_diffrew.sweep.cells import Cell, SweepSpec, train_command

    spec = SweepSpec(name="t", algos=["qmix", "ippo"], rewards=["dr"], penetrations=[0.5], seeds=[0])
    qmix, mappo = Cell("qmix", "dr", 0.5, 0), Cell("ippo", "dr", 0.5, 0)

    def threads(cell, cpus):
        cmd = train_command(spec, cell, tmp_path / cell.name, cpus)
        return cmd[cmd.index("--update-threads") + 1] if "--update-threads" in cmd else None

    assert [threads(qmix, c) for c in (0.5, 1, 2, 5)] == ["1", "1", "2", "2"]
    assert threads(mappo, 5) is None  # MAPPO's updates stay on --num-threads
    (tmp_path / "qmix_dr_p0.5_s0").mkdir()
    (tmp_path / "qmix_dr_p0.5_s0" / "config.yaml").write_text("{}")
    assert threads(qmix, 1) == "1"  # a resumed run too (train.py allows it with --resume)


def test_the_results_page_is_regenerated_byte_for_byte_from_the_kept_runs(tiny_sweep, tmp_path):
    from sb3_diffrew.report.__main__ import main as report_main

    page = tmp_path / "docs" / "results.md"
    page.parent.mkdir()
    argv = [str(tiny_sweep), "--page", str(page), "--smooth", "1"]
    assert report_main(argv) == 0
    first = page.read_bytes()
    assert "](results/fig3_success.png)" in page.read_text()  # its figures, beside the page
    assert (tmp_path / "docs" / "results" / "fig3_success.png").exists()
    assert report_main(argv) == 0
    assert page.read_bytes() == first


SEARCH = ["--search", "optuna", "--trials", "2", "--algos", "ippo", "--rewards", "dr",
          "--penetrations", "0.5", "--seeds", "0", "--episodes", "2", "--eval-trials", "1",
          "--eval-episodes", "1", "--cpus-per-run", "1", "--num-cpus", "2", "--no-progress",
          "--set-space", "learning_rate=1e-4:1e-3:log", "--set-space", "n_epochs=2:6"]


def test_an_optuna_search_runs_its_trials_and_writes_the_best_config_train_reads_back(tmp_path, capsys):
    """Two trials of one cell, each a run with its own sampled --set values inside the space,
    evaluated; search.csv lists them; best_config.yaml is the best trial's config.yaml and
    ``train.py --config`` resolves it to that trial's values."""
    import json

    import yaml

    from sb3_diffrew.cli import train

    done = run_sweep([*SEARCH, "--name", "search"], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    folder = tmp_path / "search"
    trials = sorted((folder / "runs").iterdir())
    assert len(trials) == 2 and all((t / DONE_FILE).exists() for t in trials)
    values = [json.loads((t / "search_values.json").read_text()) for t in trials]
    for v, t in zip(values, trials):
        assert 1e-4 <= v["learning_rate"] <= 1e-3
        assert 2 <= v["n_epochs"] <= 6 and isinstance(v["n_epochs"], int)
        assert load_config(t).hyperparams["learning_rate"] == v["learning_rate"]
    assert values[0] != values[1]
    table = pd.read_csv(folder / "search.csv")
    assert sorted(table["trial"]) == [t.name for t in trials]
    best = yaml.safe_load((folder / "best_config.yaml").read_text())
    assert best["hyperparams"]["learning_rate"] in [v["learning_rate"] for v in values]
    capsys.readouterr()
    assert train.main(["--config", str(folder / "best_config.yaml"), "--print-config"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["hyperparams"] == best["hyperparams"]


@pytest.mark.parametrize("change, message", [
    (["--algos", "ippo", "madqn"], "one value each to --algos"),
    (["--set-space", "warp=1:2"], "train.py refuses warp"),
    (["--set-space", "learning_rate=0:1e-3:log"], "log scale needs LOW > 0"),
    (["--set-space", "learning_rate=1e-3:1e-4"], "LOW must be below HIGH"),
    (["--trials", "0"], "--trials=0 must be >= 1"),
])
def test_bad_search_arguments_exit_2_before_ray_starts(tmp_path, capsys, change, message):
    args = list(SEARCH)
    flag = change[0]
    if flag in args and flag != "--set-space":
        i = args.index(flag)
        del args[i:i + 2]
    with pytest.raises(SystemExit) as err:
        sweep.main([*args, *change, "--sweep-dir", str(tmp_path), "--name", "bad"])
    assert err.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_kept_sweep_skips_finished_cells_and_resumes_a_carried_one_as_the_source_would(tmp_path):
    """``sweep.keep``: a finished cell is kept without checkpoints; an interrupted one carries its
    newest checkpoint, and resuming the carried folder trains what resuming the source trains."""
    from safetensors.numpy import load_file

    from sb3_diffrew.cli import train
    from sb3_diffrew.sweep.keep import keep_sweep

    src, dest = tmp_path / "work", tmp_path / "kept"
    for name in ("ippo_dr_p0.5_s0", "ippo_gr_p0.5_s0"):
        reward = name.split("_")[1]
        assert train.main(["--algo", "ippo", "--reward", reward, "--episodes", "3", "--checkpoint-every", "2",
                           "--n-envs", "1",
                           "--eval-every", "0", "--run-dir", str(src / "runs"), "--run-name", name,
                           "--no-progress", "--set", "env.warmup_steps=50"]) == 0
    (src / "runs" / "ippo_gr_p0.5_s0" / DONE_FILE).write_text("{}")  # finished; dr was interrupted
    carried = keep_sweep(src, dest)
    done, left = dest / "runs" / "ippo_gr_p0.5_s0", dest / "runs" / "ippo_dr_p0.5_s0"
    assert (done / "final.safetensors").exists() and not (done / "checkpoints").exists()
    assert not (done / "tb").exists() and not (left / "tb").exists()
    assert sorted(p.name for p in carried) == ["ep_0000003.json", "ep_0000003.safetensors"]  # the newest
    assert sorted(p.name for p in (left / "checkpoints").iterdir()) == sorted(p.name for p in carried)
    for run in (src / "runs" / "ippo_dr_p0.5_s0", left):
        assert train.main(["--resume", str(run), "--episodes", "5", "--no-progress"]) == 0
    ours, theirs = (load_file(str(r / "final.safetensors")) for r in (left, src / "runs" / "ippo_dr_p0.5_s0"))
    assert ours.keys() == theirs.keys() and all((ours[k] == theirs[k]).all() for k in ours)
    assert len(pd.read_csv(left / "progress.csv")) == 5
    (src / "runs" / "ippo_dr_p0.5_s0" / DONE_FILE).write_text("{}")  # it finished: the carry goes
    keep_sweep(src, dest)
    assert not (left / "checkpoints").exists()


def test_a_qmix_sweep_cell_carries_its_replay_buffer_compressed_and_resumes_as_the_source(tmp_path):
    """A sweep's QMIX cell saves its buffer; ``sweep.keep`` carries it deflated, and resuming the
    carried folder trains, on the buffer's episodes, what resuming the source trains."""
    from safetensors.numpy import load_file

    from sb3_diffrew.cli import train
    from sb3_diffrew.sweep.cells import Cell, SweepSpec, train_command
    from sb3_diffrew.sweep.keep import keep_cell

    run = tmp_path / "work" / "runs" / "qmix_dr_p0.5_s0"
    spec = SweepSpec(name="t", algos=["qmix"], rewards=["dr"], penetrations=[0.5], seeds=[0], episodes=3)
    cmd = train_command(spec, Cell("qmix", "dr", 0.5, 0), run)
    assert "--save-replay" in cmd
    args = cmd[cmd.index("--no-progress"):] + ["--checkpoint-every", "3", "--eval-every", "0",
                                               "--set", "env.warmup_steps=50", "--set", "batch_size=2",
                                               "--set", "learning_starts_episodes=2"]
    assert train.main(args) == 0
    source = run / REPLAY_FILE
    what, carried = keep_cell(run, tmp_path / "kept" / run.name)
    left = tmp_path / "kept" / run.name
    assert what == "carried at ep_0000003" and left / REPLAY_FILE in carried
    assert (left / REPLAY_FILE).stat().st_size < source.stat().st_size / 4  # padding deflates
    with np.load(source) as a, np.load(left / REPLAY_FILE) as b:
        assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)
    for r in (run, left):
        assert train.main(["--resume", str(r), "--episodes", "5", "--no-progress", "--save-replay"]) == 0
    ours, theirs = (load_file(str(r / "final.safetensors")) for r in (left, run))
    assert all((ours[k] == theirs[k]).all() for k in ours)
    what, _ = keep_cell(run, tmp_path / "small" / run.name, carry_limit_mb=0.001)
    assert what.startswith("left to restart") and "compressed" in what


def test_a_qmix_cell_without_its_replay_buffer_is_left_to_restart_not_carried(tmp_path):
    """Resuming QMIX with an empty buffer would be another run than the interrupted one."""
    from sb3_diffrew.cli import train
    from sb3_diffrew.sweep.keep import keep_cell

    run = tmp_path / "runs" / "qmix_dr_p0.5_s0"
    assert train.main(["--algo", "qmix", "--episodes", "2", "--checkpoint-every", "1", "--n-envs", "1",
                       "--eval-every", "0", "--run-dir", str(run.parent), "--run-name", run.name,
                       "--no-progress", "--set", "env.warmup_steps=50"]) == 0
    what, carried = keep_cell(run, tmp_path / "kept" / run.name)
    assert what.startswith("left to restart") and carried == []
    assert not (tmp_path / "kept").exists()
