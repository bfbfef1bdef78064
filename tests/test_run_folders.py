"""Run folders as untrusted input and as one timeline: no write through a planted link, one
history after resuming from an older checkpoint, ``best`` kept across resumes, side
evaluations beside the run's own."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pandas as pd
import pytest
from test_training import run_train

from sb3_diffrew.cli import evaluate, train
from sb3_diffrew.run import load_config, own_eval_dir


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("planted", [".lock", "command.txt", "config.yaml", "progress.csv.tmp"])
def test_resume_refuses_a_run_folder_with_a_planted_link_and_the_target_is_untouched(
        tmp_path, capsys, planted):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    (run / planted).unlink(missing_ok=True)
    os.symlink(victim, run / planted)
    with pytest.raises(SystemExit) as err:
        train.main(["--resume", str(run), "--episodes", "2", "--no-progress"])
    assert err.value.code == 2
    assert "symbolic link" in capsys.readouterr().err
    assert victim.read_text() == "precious\n"


def test_evaluate_refuses_an_eval_folder_linked_elsewhere(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, run / "eval")
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress"]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert not any(elsewhere.iterdir())


@pytest.mark.parametrize("name", ["q;touch X;#", "a b", ".hidden", "x/y", "$(id)"])
def test_run_names_with_shell_or_path_syntax_exit_2(tmp_path, name):
    with pytest.raises(SystemExit) as err:
        train.main(["--run-dir", str(tmp_path), "--run-name", name, "--episodes", "1", "--no-progress"])
    assert err.value.code == 2
    assert not any(tmp_path.iterdir())


def test_a_misspelled_checkpoint_exits_2_instead_of_using_the_newest(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    with pytest.raises(SystemExit) as err:
        train.main(["--resume", str(run / "checkpoints" / "ep_0000009.safetensors"), "--no-progress"])
    assert err.value.code == 2 and "does not exist" in capsys.readouterr().err


def test_resuming_from_an_older_checkpoint_moves_the_newer_ones_aside_and_keeps_one_timeline(tmp_path):
    run = run_train(tmp_path, "madqn", "dr", episodes=4)  # a checkpoint every episode, a replay buffer
    older = run / "checkpoints" / "ep_0000002.safetensors"
    assert train.main(["--resume", str(older), "--episodes", "3", "--no-progress"]) == 0
    forks = list((run / "forks").iterdir())
    assert len(forks) == 1
    moved = sorted(p.name for p in forks[0].iterdir())
    assert "ep_0000004.safetensors" in moved and "replay_buffer.npz" in moved  # the future, aside
    assert train.main(["--resume", str(run), "--episodes", "5", "--no-progress"]) == 0
    episodes = pd.read_csv(run / "progress.csv")["episode"].tolist()
    assert episodes == [1, 2, 3, 4, 5]  # each episode once, in order: no jump back to the fork
    assert json.loads((run / "final.json").read_text())["episodes"] == 5


def test_best_is_replaced_after_a_resume_only_by_a_better_model(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    side = json.loads((run / "best.json").read_text())
    assert "score" in side  # the score travels with the model
    side["score"]["success_rate"] = 101.0  # as if no later evaluation could beat it
    (run / "best.json").write_text(json.dumps(side))
    before = digest(run / "best.safetensors")
    assert train.main(["--resume", str(run), "--episodes", "4", "--no-progress"]) == 0
    assert digest(run / "best.safetensors") == before


def test_a_side_evaluation_leaves_the_runs_own_table_as_it_was(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0
    own = own_eval_dir(run, load_config(run))
    before = {p.name: digest(p) for p in own.iterdir()}
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress", "--no-reference",
                          "--penetration", "0.5", "--stochastic"]) == 0
    assert {p.name: digest(p) for p in own.iterdir()} == before
    assert (run / "eval" / "stochastic_paper_p0.5_f250" / "trials.csv").exists()


# --- validate once, at every door ---------------------------------------------------------
def test_scientific_notation_in_set_is_a_number():
    args, _ = train.parse_args(["--set", "learning_rate=1e-4"])
    assert train.build_config(args).hyperparams["learning_rate"] == 1e-4


@pytest.mark.parametrize("argv, says", [
    (["--seed", "-1"], "--seed=-1 is out of range"),
    (["--seed", str(2**31 - 1)], "allowed is 0..1073741824"),
    (["--set", "env.step_length=0.0001"], "milliseconds"),
    (["--set", "env.depart_speed=100"], "above the road's speed"),
    (["--set", "episodes_per_update=1000000"], "allowed is [1, 1000]"),
])
def test_values_that_would_fail_later_exit_2_at_once(tmp_path, capsys, argv, says):
    with pytest.raises(SystemExit) as err:
        train.main([*argv, "--run-dir", str(tmp_path), "--no-progress"])
    assert err.value.code == 2 and says in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_sweep_dry_run_refuses_a_negative_seed(tmp_path, capsys):
    from sb3_diffrew.cli import sweep

    with pytest.raises(SystemExit) as err:
        sweep.main(["--seeds", "-1", "--dry-run", "--sweep-dir", str(tmp_path)])
    assert err.value.code == 2 and "out of range" in capsys.readouterr().err


def test_a_config_yaml_with_a_bad_value_is_refused_on_load(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    text = (run / "config.yaml").read_text().replace("gamma: 0.98", "gamma: 7")
    (run / "config.yaml").write_text(text)
    with pytest.raises(SystemExit) as err:
        train.main(["--resume", str(run), "--episodes", "2", "--no-progress"])
    assert err.value.code == 2 and "gamma=7" in capsys.readouterr().err
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress"]) == 2
    assert not list(run.glob("checkpoints/ep_0000002*"))  # nothing trained on it


def test_a_sidecar_with_a_negative_episode_count_never_wipes_progress(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    before = (run / "progress.csv").read_text()
    for side in (run / "checkpoints").glob("ep_*.json"):
        data = json.loads(side.read_text())
        data["episodes"] = -5
        side.write_text(json.dumps(data))
    assert train.main(["--resume", str(run / "checkpoints" / "ep_0000002.safetensors"),
                       "--no-progress"]) == 2
    assert (run / "progress.csv").read_text() == before


def test_a_replay_buffer_with_non_finite_rewards_is_refused(tmp_path, capsys):
    import numpy as np

    run = run_train(tmp_path, "madqn", "dr", episodes=2)
    with np.load(run / "replay_buffer.npz") as data:
        state = {name: data[name] for name in data.files}
    state["rewards"][0] = np.nan
    np.savez(run / "replay_buffer.npz", **state)
    assert train.main(["--resume", str(run), "--episodes", "3", "--no-progress"]) == 2
    assert "non-finite" in capsys.readouterr().err


def test_a_human_render_without_a_display_exits_2_with_the_real_error(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(SystemExit) as err:
        train.main(["--set", "env.render_mode=human", "--run-dir", str(tmp_path), "--no-progress"])
    text = capsys.readouterr().err
    assert err.value.code == 2 and "needs a display" in text and "AttributeError" not in text
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("flag, value, says", [("--plot", "p.txt", "must end in .png"),
                                               ("--gif", "somedir.gif", "is a folder")])
def test_bad_output_paths_of_evaluate_exit_2_before_evaluating(tmp_path, capsys, monkeypatch, flag, value,
                                                               says):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "somedir.gif").mkdir()
    with pytest.raises(SystemExit) as err:
        evaluate.main([str(run), flag, value, "--no-progress"])
    assert err.value.code == 2 and says in capsys.readouterr().err
    assert not (run / "eval").exists()  # before the evaluation


def test_a_read_only_run_folder_exits_2_before_evaluating(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    run.chmod(0o555)
    try:
        if os.access(run, os.W_OK):  # root ignores permissions: nothing to test here
            pytest.skip("running as root")
        with pytest.raises(SystemExit) as err:
            evaluate.main([str(run), "--no-progress"])
        assert err.value.code == 2 and "not writable" in capsys.readouterr().err
    finally:
        run.chmod(0o755)


def test_progress_csv_gains_columns_first_seen_later_without_losing_rows(tmp_path):
    """The first episodes may have no CAV (no reward components): a column first seen later
    extends the header, and earlier rows stay, blank there."""
    from sb3_diffrew.callbacks import EpisodeLogger

    log = EpisodeLogger(tmp_path, total_episodes=3, start_episode=0, hyperparams_text="", show_progress=False)
    log._append_csv({"episode": 1, "team_return": 0.0})
    log._append_csv({"episode": 2, "team_return": 1.5, "reward_flow": 0.7})
    log._append_csv({"episode": 3, "team_return": 2.5, "reward_flow": 0.9})
    frame = pd.read_csv(tmp_path / "progress.csv")
    assert frame["episode"].tolist() == [1, 2, 3]
    assert frame["reward_flow"].isna().tolist() == [True, False, False]


def test_a_folder_that_stopped_before_its_first_checkpoint_says_how_to_start_again(tmp_path, capsys):
    run = tmp_path / "early"
    run.mkdir()
    (run / "command.txt").write_text("python train.py\n")
    (run / "config.yaml").write_text("algo: ippo\n")
    with pytest.raises(SystemExit) as err:
        train.main(["--run-dir", str(tmp_path), "--run-name", "early", "--no-progress"])
    assert err.value.code == 2 and "holds no checkpoint" in capsys.readouterr().err


def test_sweep_cells_whose_names_would_collide_exit_2(tmp_path, capsys):
    from sb3_diffrew.cli import sweep

    with pytest.raises(SystemExit) as err:
        sweep.main(["--penetrations", "0.5", "0.5000001", "--dry-run", "--sweep-dir", str(tmp_path)])
    assert err.value.code == 2 and "share a run folder" in capsys.readouterr().err


def test_tensorboard_shows_each_episode_once_after_a_resume_from_an_older_checkpoint(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = run_train(tmp_path, "ippo", "dr", episodes=4)
    assert train.main(["--resume", str(run / "checkpoints" / "ep_0000002.safetensors"), "--episodes", "4",
                       "--no-progress"]) == 0
    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    steps = [e.step for e in events.Scalars("charts/team_return")]
    assert sorted(steps) == [1, 2, 3, 4]  # episodes 3 and 4 of the first session are hidden


def test_flags_that_only_apply_to_runs_exit_2_with_policy_alone(capsys):
    with pytest.raises(SystemExit) as err:
        evaluate.main(["--policy", "keep", "--stochastic"])
    assert err.value.code == 2 and "--stochastic apply to trained runs" in capsys.readouterr().err


def test_a_damaged_sweep_yaml_exits_2_with_a_message(tmp_path, capsys):
    from sb3_diffrew.cli import sweep

    (tmp_path / "grid").mkdir()
    (tmp_path / "grid" / "sweep.yaml").write_text("algos: [unclosed\n")
    with pytest.raises(SystemExit) as err:
        sweep.main(["--algos", "ippo", "--rewards", "dr", "--penetrations", "0.5", "--seeds", "0",
                    "--episodes", "1", "--sweep-dir", str(tmp_path)])
    assert err.value.code == 2 and "is damaged" in capsys.readouterr().err


def test_a_damaged_cell_done_file_means_not_done():
    import tempfile
    from pathlib import Path

    from sb3_diffrew.sweep.cells import DONE_FILE, SweepSpec, is_done

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / DONE_FILE).write_text("{not json")
        spec = SweepSpec(name="t", algos=["ippo"], rewards=["dr"], penetrations=[0.5], seeds=[0])
        assert is_done(Path(tmp), spec) is False


def test_model_metadata_cannot_set_arbitrary_attributes(tmp_path, capsys):
    from safetensors import safe_open
    from safetensors.torch import save_file

    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    path = run / "final.safetensors"
    with safe_open(str(path), framework="pt") as fh:
        meta = dict(fh.metadata())
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    meta["counters"] = json.dumps({"num_timesteps": 5, "policy_class": "evil"})
    save_file(tensors, str(path), meta)
    assert evaluate.main([str(path), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 2
    assert "only" in capsys.readouterr().err


def test_the_report_skips_a_damaged_trials_csv_with_a_warning(tmp_path, capsys):
    from sb3_diffrew.report import build_report

    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0
    (own_eval_dir(run, load_config(run)) / "trials.csv").write_bytes(b'"unclosed,\x00\xff\n1,2,3,4\n')
    build_report([tmp_path / "runs"], tmp_path / "report", window=1)
    assert "damaged" in capsys.readouterr().err


def test_sweep_names_with_shell_syntax_exit_2(tmp_path, capsys):
    from sb3_diffrew.cli import sweep

    with pytest.raises(SystemExit) as err:
        sweep.main(["--name", "q;touch X;#", "--dry-run", "--sweep-dir", str(tmp_path)])
    assert err.value.code == 2 and "not allowed" in capsys.readouterr().err


def test_sweep_without_ray_says_which_command_installs_it(tmp_path, capsys, monkeypatch):
    import builtins

    from sb3_diffrew.cli import sweep

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(SystemExit) as err:
        sweep.main(["--algos", "ippo", "--rewards", "dr", "--penetrations", "0.5", "--seeds", "0",
                    "--episodes", "1", "--sweep-dir", str(tmp_path)])
    assert err.value.code == 2 and 'pip install -e ".[sweep]"' in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_a_damaged_progress_csv_does_not_stop_a_sweeps_progress_report(tmp_path):
    from sb3_diffrew.sweep.cells import progress_metrics, trained_episodes

    (tmp_path / "progress.csv").write_bytes(b"episode,success_rate\n1,\xff\xfe\n2,oops\n")
    assert progress_metrics(tmp_path)["episodes"] == 2
    (tmp_path / "progress.csv").write_text("")
    assert trained_episodes(tmp_path) == 0


def test_the_report_refuses_an_output_folder_linked_elsewhere(tmp_path, capsys):
    from sb3_diffrew.report.__main__ import main as report_main

    run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, tmp_path / "out")
    with pytest.raises(SystemExit) as err:
        report_main([str(tmp_path / "runs"), "--out", str(tmp_path / "out")])
    assert err.value.code == 2 and "symbolic link" in capsys.readouterr().err
    assert not any(elsewhere.iterdir())


def test_the_training_time_evaluation_judges_every_checkpoint_on_the_same_traffic(tmp_path):
    """Checkpoint selection is not a lottery of traffic: the evaluation env is reseeded to one
    fixed seed before each evaluation, so the same model scores the same twice."""
    from sb3_diffrew.algos import default_hyperparams
    from sb3_diffrew.evaluation import load_checked_model, run_episodes
    from sb3_diffrew.training import EVAL_SEED_OFFSET, _eval_env

    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    cfg = load_config(run)
    hp = {**default_hyperparams("ippo"), **cfg.hyperparams}
    venv = _eval_env(cfg, hp)
    try:
        model = load_checked_model(cfg, run / "final.safetensors", venv)
        scores = []
        for _ in range(2):
            venv.seed(cfg.seed + EVAL_SEED_OFFSET)  # what GreedyEvaluator does before each one
            scores.append(run_episodes(model, venv, 2).metrics)
    finally:
        venv.close()
    assert scores[0] == scores[1]


def test_an_interrupt_while_a_row_is_written_never_counts_that_episode(tmp_path):
    """Ctrl-C can land while an episode's row is written: the episode is counted only after
    its row, so the checkpoint written on the interrupt never claims an episode progress.csv
    lacks (before, the count came first and about 1 interrupt in 8 lost a row)."""
    from sb3_diffrew.callbacks import EpisodeLogger

    log = EpisodeLogger(tmp_path, total_episodes=5, start_episode=0, hyperparams_text="", show_progress=False)
    log.locals = {"infos": [{"episode_metrics": {"team_return": 1.0}}]}
    # one copy of one seat whose episode ended with this step (the VecEnv's episode_ends())
    env = type("Env", (), {"num_envs": 1, "n_seats": 1, "episode_ends": lambda self: np.array([True])})()
    log.model = type("Model", (), {"get_env": lambda self: env})()

    def interrupted(summary, episode):
        raise KeyboardInterrupt

    log._log = interrupted
    log.bar = type("Bar", (), {"update": lambda self, n: None})()
    with pytest.raises(KeyboardInterrupt):
        log._on_step()
    assert log.episodes == 0  # what the interrupt's checkpoint will record


def test_an_evaluation_table_names_the_runs_setting_short_and_says_what_it_changes(tmp_path):
    """A run with options beyond its profile is never shown as plain `paper`: the table's
    profile column holds the setting's short name, and the note below it what it changes."""
    from test_training import run_train

    from sb3_diffrew.cli import evaluate
    from sb3_diffrew.run import load_config, own_eval_dir
    from sb3_diffrew.settings import setting_id, setting_label

    run = run_train(tmp_path, "ippo", "dr", episodes=2, extra=["--decision-interval", "5"])
    argv = [str(run), "--trials", "1", "--episodes", "1", "--no-progress", "--no-reference"]
    assert evaluate.main(argv) == 0
    cfg = load_config(run)
    label = setting_label(cfg)
    assert label.startswith("paper + ") and "decision_interval=5" in label
    text = (own_eval_dir(run, cfg) / "metrics.md").read_text()
    assert f"| {setting_id(label)} " in text and f"- {setting_id(label)}: {label}" in text


def test_a_library_evaluation_acts_on_one_torch_thread_and_gives_the_count_back(tmp_path, monkeypatch):
    """``evaluate_run`` called as a library (kept_runs, learning curves) evaluates on one torch
    thread, as evaluate.py does, whatever the caller set (two threads on a busy 2-core machine
    wait for each other at every small forward pass), and leaves the caller's count as it was."""
    import torch as th

    from sb3_diffrew import evaluation

    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    seen, inner = [], evaluation.run_trials

    def counted(*args, **kwargs):
        seen.append(th.get_num_threads())
        return inner(*args, **kwargs)

    monkeypatch.setattr(evaluation, "run_trials", counted)
    before = th.get_num_threads()
    th.set_num_threads(2)
    try:
        evaluation.evaluate_run(run, trials=1, episodes=1, show_progress=False)
        assert seen == [1] and th.get_num_threads() == 2
    finally:
        th.set_num_threads(before)


def test_config_yaml_records_its_layout_version_and_a_newer_one_is_refused(tmp_path):
    """Migrations key on ``config_version``: today's files carry it, a file without one is
    read as written before (its old names upgraded), one from a newer toolkit is refused."""
    import yaml

    from sb3_diffrew.run import CONFIG_VERSION, RunConfig, save_config

    save_config(tmp_path, RunConfig())
    assert yaml.safe_load((tmp_path / "config.yaml").read_text())["config_version"] == CONFIG_VERSION
    old = {"algo": "qmix", "reward": "dr", "env": {}, "hyperparams": {"slot_id": True}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = load_config(tmp_path)
    assert cfg.hyperparams["seat_id"] is True and "slot_id" not in cfg.hyperparams
    assert cfg.config_version == CONFIG_VERSION
    (tmp_path / "config.yaml").write_text(yaml.safe_dump({**old, "config_version": CONFIG_VERSION + 1}))
    with pytest.raises(ValueError, match="newer sb3-diffrew"):
        load_config(tmp_path)
