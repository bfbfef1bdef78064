"""Bad input and faults: every case ends with a clear message (exit code 2 on the command line),
nothing hangs, nothing from a run folder is executed, and no row or checkpoint is lost."""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from test_training import FAST, ROOT, TINY, run_train

from envs import highway_v0
from envs.highway import sumo_backend
from envs.highway.config import HighwayConfig
from sb3_diffrew.cli import evaluate, train
from sb3_diffrew.rewards import RewardConfig, make_reward_env


def exit_code(fn, argv) -> int:
    try:
        return fn(argv)
    except SystemExit as stop:
        return stop.code


def cli(argv: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


# --- 1: failures during setup exit, resume falls back to a good checkpoint -------------------
def test_resume_skips_a_truncated_checkpoint_and_a_run_with_none_good_exits_2(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    ckpts = sorted((run / "checkpoints").glob("ep_*.safetensors"))
    assert len(ckpts) >= 2
    ckpts[-1].write_bytes(ckpts[-1].read_bytes()[:100])  # a kill mid-copy, a full disk
    with pytest.warns(RuntimeWarning, match="skipping checkpoint"):
        assert train.main(["--resume", str(run), "--episodes", "3", "--no-progress"]) == 0
    for path in (run / "checkpoints").glob("ep_*.safetensors"):
        path.write_bytes(b"broken")
    done = cli(["train.py", "--resume", str(run), "--episodes", "5", "--no-progress"])
    assert done.returncode == 2, done.stderr
    assert "no readable checkpoint" in done.stderr


def test_bad_hyperparameter_exits_2_without_starting_workers(tmp_path):
    done = cli(["train.py", "--set", "learning_rate=abc", "--run-dir", str(tmp_path)], timeout=60)
    assert done.returncode == 2 and "learning_rate" in done.stderr
    assert not any(tmp_path.iterdir())


# --- 2: opening a run folder executes nothing ------------------------------------------------
class _Payload:
    def __reduce__(self):
        return (Path.touch, (Path(os.environ["PAYLOAD_MARKER"]),))


def test_a_pickled_payload_in_a_model_file_is_refused_not_run(tmp_path, monkeypatch, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    marker = tmp_path / "payload_ran"
    monkeypatch.setenv("PAYLOAD_MARKER", str(marker))
    legacy = run / "best.zip"  # SB3's format: its data entry is unpickled on load
    with zipfile.ZipFile(legacy, "w") as zf:
        zf.writestr("data", pickle.dumps({"policy_class": _Payload()}))
    assert evaluate.main([str(legacy), "--no-progress"]) == 2
    assert "refused" in capsys.readouterr().err
    assert not marker.exists()


def test_a_replay_buffer_that_would_need_pickle_is_refused_not_run(tmp_path, monkeypatch):
    run = run_train(tmp_path, "madqn", "dr", episodes=1)
    replay = run / "replay_buffer.npz"
    assert replay.exists()
    marker = tmp_path / "payload_ran"
    monkeypatch.setenv("PAYLOAD_MARKER", str(marker))
    np.savez(replay, observations=np.array([_Payload()], dtype=object))
    assert exit_code(train.main, ["--resume", str(run), "--episodes", "2", "--no-progress"]) == 2
    assert not marker.exists()
    replay.rename(run / "unsafe_replay.npz")  # as the message says: move it away to go on
    assert train.main(["--resume", str(run), "--episodes", "2", "--no-progress"]) == 0


def test_a_broken_checkpoint_json_is_skipped_like_a_broken_model(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    sides = sorted((run / "checkpoints").glob("ep_*.json"))
    sides[-1].write_text("{not json")
    with pytest.warns(RuntimeWarning, match="skipping checkpoint"):
        assert train.main(["--resume", str(run), "--episodes", "3", "--no-progress"]) == 0


# --- 3 and 9: NaN, inf and wrong types are refused early -------------------------------------
@pytest.mark.parametrize("kwargs", [
    {"flow_per_lane": math.nan}, {"speed_limit": math.nan}, {"obs_range": math.nan},
    {"warmup_steps": math.nan}, {"acc_step": math.inf}, {"episode_steps": 2.5},
    {"sumo_seed": "abc"}, {"mask_unsafe_lane_changes": "no"}, {"n_lanes": 3.5},
    {"sumo_seed": 2**40},
])
def test_env_config_refuses_nan_inf_and_wrong_types(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        HighwayConfig(**kwargs)


def test_reward_config_refuses_nan_and_wrong_types():
    for kwargs in ({"dr_sigma": math.nan}, {"gr_lane_change_window": 2.5}, {"dr_omega": (1, 2, "x", 4)}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            RewardConfig(**kwargs)


@pytest.mark.parametrize("argv", [
    ["--flow-per-lane", "nan"], ["--set", "env.n_lanes=abc"], ["--set", "env.n_lanes=3.5"],
    ["--set", "reward.dr_sigma=[1"], ["--set", "gamma=2"], ["--set", "episodes_per_update=0"],
    ["--set", "batch_size=0"], ["--eval-episodes", "0"], ["--checkpoint-every", "-1"],
    ["--num-threads", "0"], ["--n-seats", "0"], ["--run-name", "../../escape"],
    ["--algo", "qmix", "--update-threads", "0"], ["--update-threads", "2"],
    ["--run-name", "/tmp/absolute"],
    # unbounded before: SUMO's insertion backlog grew to 22 GB; torch segfaulted
    ["--flow-per-lane", "1e9"], ["--num-threads", "100000"], ["--horizon", "sideways"],
    ["--algo", "qmix", "--horizon", "vehicle"],
    ["--vec-env", "supersuit", "--algo", "ippo", "--horizon", "team"],
    # late failures before: a 458 GiB replay buffer, and options SuperSuit's rows do not have
    ["--algo", "madqn", "--set", "buffer_size=1000000000"],
    ["--vec-env", "supersuit", "--algo", "ippo", "--decision-interval", "5"],
])
def test_bad_command_line_exits_2_and_writes_nothing(tmp_path, argv):
    assert exit_code(train.main, [*argv, "--run-dir", str(tmp_path / "runs")]) == 2
    assert not (tmp_path / "runs").exists()
    assert not (tmp_path.parent / "escape").exists()


def test_evaluate_refuses_a_nan_flow_before_starting_sumo(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    assert exit_code(evaluate.main, [str(run), "--flow-per-lane", "nan", "--no-progress"]) == 2


# --- 4: no doubled rows after a resume -------------------------------------------------------
def test_rows_past_the_resumed_checkpoint_are_not_doubled(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=3, extra=["--checkpoint-every", "2"])
    latest = sorted((run / "checkpoints").glob("ep_*.safetensors"))[-1]
    latest.unlink()  # killed after episode 3 was logged but before its checkpoint
    latest.with_suffix(".json").unlink()
    assert train.main(["--resume", str(run), "--episodes", "5", "--no-progress"]) == 0
    episodes = pd.read_csv(run / "progress.csv")["episode"].tolist()
    assert episodes == list(range(1, len(episodes) + 1)) and episodes[-1] >= 5


# --- 5: a SUMO restart feeds no false penalty ------------------------------------------------
def test_sumo_restart_step_keeps_the_last_known_state_in_the_record(make_env):
    env = make_reward_env(make_env(penetration=1.0, warmup_steps=100), "dr")
    base = env.unwrapped
    env.reset(seed=3)
    while not base.agents:
        env.step({})
    goals = {k: base._goal[k] for k in base._live_slots()}
    base._sumo.close()  # SUMO dies under the env
    acting = list(base.agents)
    with pytest.warns(RuntimeWarning, match="restarting"):
        _, rewards, _, truncs, _ = env.step({a: 4 for a in acting})
    rec = base.step_record
    assert (rec["x"] == rec["x_prev"]).all() and (rec["v"] == rec["v_prev"]).all()
    assert [goals[int(k)] for k in rec["slots"]] == rec["goal"].tolist()
    assert all(truncs[a] for a in acting)  # the lost vehicles' slots end by truncation
    assert min(rewards[a] for a in acting) > -50.0  # was about -437 when lost vehicles read as x = 0


# --- 6: MADQN without transitions, a crash inside learn() ------------------------------------
def test_madqn_trains_with_no_cav_at_all(tmp_path):
    argv = ["--algo", "madqn", "--penetration", "0", "--episodes", "2", "--run-dir", str(tmp_path),
            "--run-name", "nocav", "--set", "learning_starts_episodes=0", "--eval-every", "0",
            *TINY]
    assert train.main(argv) == 0


def test_a_crash_inside_learn_writes_a_checkpoint_first(tmp_path, monkeypatch):
    from sb3_diffrew.algos.mappo import MAPPO

    def broken_update(self):
        raise FloatingPointError("a NaN in the update")

    monkeypatch.setattr(MAPPO, "train", broken_update)
    argv = ["--episodes", "3", "--run-dir", str(tmp_path), "--run-name", "crash",
            "--checkpoint-every", "100", "--eval-every", "0", *TINY, *FAST["ippo"]]
    with pytest.raises(FloatingPointError):
        train.main(argv)
    assert list((tmp_path / "crash" / "checkpoints").glob("ep_*.safetensors"))


# --- 7: one training per run folder ----------------------------------------------------------
def test_a_second_training_on_a_busy_run_folder_exits_2(tmp_path):
    cmd = [sys.executable, str(ROOT / "train.py"), "--episodes", "200", "--run-dir", str(tmp_path),
           "--run-name", "busy", "--checkpoint-every", "1", "--eval-every", "0", *TINY,
           *FAST["ippo"]]
    first = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list((tmp_path / "busy" / "checkpoints").glob("*.json")):
            time.sleep(0.3)
        assert exit_code(train.main, ["--resume", str(tmp_path / "busy"), "--no-progress"]) == 2
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()


# --- 8, 10, 12: evaluation inputs ------------------------------------------------------------
def test_bad_gif_path_exits_2_before_evaluating(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    for gif in (tmp_path / "no" / "such" / "dir.gif", tmp_path / "movie.mp4"):
        assert exit_code(evaluate.main, [str(run), "--gif", str(gif), "--no-progress"]) == 2
    assert not (run / "eval").exists()


def test_run_dir_that_is_a_file_exits_2(tmp_path):
    (tmp_path / "file").write_text("x")
    assert exit_code(train.main, ["--run-dir", str(tmp_path / "file"), "--episodes", "1"]) == 2


def test_latest_skips_a_run_folder_without_a_model(tmp_path, monkeypatch):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    half = tmp_path / "half_made"
    half.mkdir()
    (half / "config.yaml").write_text((run / "config.yaml").read_text())
    assert evaluate.latest_run(tmp_path) == run


def test_empty_or_broken_config_yaml_is_reported(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    for text in ("", "algo: [unclosed", "algo: mappo\nsurprise: 1\n"):
        (run / "config.yaml").write_text(text)
        assert evaluate.main([str(run), "--no-progress"]) == 2
        assert "config.yaml" in capsys.readouterr().err


# --- 13: env API edges -----------------------------------------------------------------------
def test_env_api_misuse_raises_clear_errors(make_env):
    env = make_env(penetration=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.state()
    with pytest.raises(RuntimeError, match="reset"):
        env.action_masks()
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=2**40)
    env.reset(seed=0)
    while not env.agents:
        env.step({})
    agent = env.agents[0]
    for bad in (math.inf, math.nan, "4", None):
        with pytest.raises(ValueError, match="Discrete"):
            env.step({agent: bad})
    for bad in (None, [4]):
        with pytest.raises(TypeError, match="dict"):
            env.step(bad)


def test_human_render_without_a_display_fails_at_once(make_env, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = make_env(render_mode="human")
    start = time.time()
    with pytest.raises(ValueError, match="display"):
        env.reset(seed=0)
    assert time.time() - start < 10


def test_a_stopped_sumo_over_traci_is_killed_and_replaced_instead_of_blocking(make_env, monkeypatch):
    monkeypatch.setattr(sumo_backend, "TRACI_TIMEOUT_S", 2.0)
    env = make_env(backend="traci")
    env.reset(seed=0)
    process = env._sumo._process
    os.kill(process.pid, signal.SIGSTOP)
    try:
        with pytest.warns(RuntimeWarning, match="restarting"):
            env.step({})
    finally:
        if process.poll() is None:
            process.kill()
    assert process.poll() is not None  # the stopped SUMO is gone
    assert env.stats["sumo_restarts"] == 1
    env.step({})  # the new simulation answers


def test_two_envs_in_one_process_work_with_the_default_backend():
    from pettingzoo.test import parallel_seed_test

    with pytest.warns(RuntimeWarning, match="TraCI"):
        parallel_seed_test(lambda: highway_v0.parallel_env(penetration=1.0), num_cycles=50)


# --- 14: resume usability --------------------------------------------------------------------
def test_resume_from_a_checkpoint_file_uses_that_checkpoint_and_saves_the_new_budget(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=3)
    first = sorted((run / "checkpoints").glob("ep_*.safetensors"))[0]
    capsys.readouterr()
    assert train.main(["--resume", str(first), "--episodes", "4", "--no-progress"]) == 0
    assert f"resuming from {first}" in capsys.readouterr().out
    assert yaml.safe_load((run / "config.yaml").read_text())["episodes"] == 4
    progress = pd.read_csv(run / "progress.csv")
    assert progress["episode"].tolist() == list(range(1, len(progress) + 1))
    assert "sumo_restarts" in progress.columns


def test_flags_that_cannot_change_a_resumed_run_exit_2(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    assert exit_code(train.main, ["--resume", str(run), "--algo", "madqn"]) == 2
    assert "--algo" in capsys.readouterr().err
    assert exit_code(train.main, ["--resume", str(run), "--episodes=3", "--device", "auto",
                                  "--no-progress"]) == 0
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["episodes"] == 3 and saved["device"] == "auto"  # honoured, not ignored


def test_qmix_update_threads_default_does_not_depend_on_the_machine(monkeypatch):
    """The thread count changes float rounding: a default taken from the core count would give
    the same command another run on another machine."""
    from sb3_diffrew.algos import entry
    from sb3_diffrew.resources import Resources

    monkeypatch.setattr(os, "cpu_count", lambda: 1)

    def resolve(algo, **kw):
        return Resources.resolve(algo, updates_default=entry(algo).update_threads, **kw)

    assert resolve("qmix").update_threads == 2 and resolve("vdn").update_threads == 2
    assert resolve("ippo").update_threads is None
    assert resolve("qmix", update_threads=1).update_threads == 1
    with pytest.raises(ValueError, match="QMIX and VDN only"):
        resolve("ippo", update_threads=2)


# --- files from anyone: only regular files, no YAML aliases, bounded ---------------------------
ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{n}: &{n} [{', '.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


def test_a_named_pipe_as_config_yaml_is_refused_at_once_not_waited_on(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    (run / "config.yaml").unlink()
    os.mkfifo(run / "config.yaml")  # open() for reading would block until a writer comes
    start = time.monotonic()
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert time.monotonic() - start < 30
    assert "not a regular file" in capsys.readouterr().err


@pytest.mark.parametrize("text, says", [(ALIAS_BOMB, "alias"), ("x: " + "[" * 5000 + "]" * 5000, "nested")])
def test_a_yaml_file_with_aliases_or_deep_nesting_is_refused_before_it_expands(tmp_path, capsys, text, says):
    """A 591-byte alias bomb once hung --print-config (and a config.yaml, --resume)."""
    path = tmp_path / "run.yaml"
    path.write_text(text)
    start = time.monotonic()
    assert exit_code(train.main, ["--config", str(path), "--print-config"]) == 2
    assert time.monotonic() - start < 10
    assert says in capsys.readouterr().err
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    (run / "config.yaml").write_text(text)
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert exit_code(train.main, ["--resume", str(run), "--no-progress"]) == 2


def test_the_report_reads_the_runs_of_a_sweep_whose_spec_is_broken(tmp_path, capsys):
    from sb3_diffrew.report import build_report

    run = run_train(tmp_path / "s" / "runs", "ippo", "dr", episodes=2)
    argv = [str(run), "--trials", "1", "--episodes", "1", "--no-progress", "--no-reference"]
    assert evaluate.main(argv) == 0
    (tmp_path / "s" / "sweep.yaml").write_text("algos: [unclosed")
    report = build_report([tmp_path / "s"], tmp_path / "out", window=1)
    assert report.exists() and "sweep.yaml" in capsys.readouterr().err


def test_a_reward_module_planted_in_a_run_folder_is_never_imported(tmp_path, monkeypatch, capsys):
    """config.yaml's reward is an import path: one that resolves inside a run folder (shipped
    with it) is refused before anything is imported, by evaluate and --resume alike."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    marker = tmp_path / "ran"
    code = f"open({str(marker)!r}, 'w').close()\ndef f(record, config):\n    return 0.0\n"
    (run / "evil.py").write_text(code)
    for init in (tmp_path / "runs" / "__init__.py", run / "__init__.py"):
        init.write_text("")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["reward"] = f"runs.{run.name}.evil:f"
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert exit_code(train.main, ["--resume", str(run), "--no-progress"]) == 2
    assert "inside a run or sweep folder" in capsys.readouterr().err
    assert not marker.exists()


def test_a_scenario_module_planted_in_a_run_folder_is_never_imported(tmp_path, monkeypatch, capsys):
    """config.yaml's env_id may be module:id: one whose module resolves inside a run folder is
    refused when the file is read, before evaluate, --resume or the report resolve it."""
    from sb3_diffrew.report import build_report

    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    marker = tmp_path / "ran"
    (run / "evil_env.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    for init in (tmp_path / "runs" / "__init__.py", run / "__init__.py"):
        init.write_text("")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["env_id"] = f"runs.{run.name}.evil_env:road-v0"
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert exit_code(train.main, ["--resume", str(run), "--no-progress"]) == 2
    assert "env 'runs." in capsys.readouterr().err
    build_report([tmp_path / "runs"], tmp_path / "out", window=1)
    assert not marker.exists()


def test_a_re_evaluation_with_another_protocol_never_replaces_the_table_the_report_reads(tmp_path, capsys):
    """evaluate.py at the run's own setting with other seeds (or trials, episodes) writes its
    tables beside the first protocol's, and the report reads the first and says so."""
    from sb3_diffrew.report import build_report
    from sb3_diffrew.run import load_config, own_eval_dir

    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=2)
    base = ["--trials", "1", "--episodes", "1", "--no-progress", "--no-reference"]
    assert evaluate.main([str(run), *base]) == 0
    own = own_eval_dir(run, load_config(run))
    first = (own / "metrics.csv").read_bytes()
    assert evaluate.main([str(run), *base, "--seed", "2000"]) == 0
    assert (own / "metrics.csv").read_bytes() == first
    assert (own.parent / f"{own.name}_t1x1_s2000" / "metrics.csv").exists()
    assert "another protocol" in capsys.readouterr().err
    build_report([tmp_path / "runs"], tmp_path / "out", window=1)
    assert "other protocols beside it" in capsys.readouterr().err


def test_evaluate_refuses_trial_seeds_past_sumos_range_before_the_first_trial(tmp_path, capsys):
    """--seed 2147483647 --trials 2 once failed after trial 1, naming a seed never given."""
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    argv = [str(run), "--seed", "2147483647", "--trials", "2", "--no-progress", "--no-reference"]
    assert exit_code(evaluate.main, argv) == 2
    assert "trial seeds run from --seed" in capsys.readouterr().err
    assert not (run / "eval").exists()


def test_a_reward_that_overflows_stops_training_with_a_clear_error_not_nan_weights(tmp_path, capsys):
    """A reward of 1e300 once ended training with NaN weights and exit code 0."""
    argv = ["--algo", "ippo", "--reward", "examples.my_reward:speed_and_arrival", "--set",
            "reward.extra={arrival: 1e300}", "--episodes", "6", "--run-dir", str(tmp_path),
            "--run-name", "huge", "--eval-every", "0", "--penetration", "1.0", "--no-progress",
            *TINY, *FAST["ippo"]]
    assert train.main(argv) == 2
    assert "training diverged" in capsys.readouterr().err


def test_a_checkpoint_without_its_json_is_skipped_not_resumed_from_episode_minus_one(tmp_path, capsys):
    run = run_train(tmp_path, "madqn", "dr", episodes=3)
    newest = sorted((run / "checkpoints").glob("ep_*.safetensors"))[-1]
    newest.with_suffix(".json").unlink()
    with pytest.warns(RuntimeWarning, match="is missing"):
        assert train.main(["--resume", str(run), "--episodes", "4", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "resuming from" in out and newest.name not in out.split("resuming from")[1].splitlines()[0]


@pytest.mark.parametrize("plant", ["fifo", "hardlink"])
def test_a_pipe_or_a_hard_link_in_a_run_folder_is_refused_by_evaluate_and_skipped_by_the_report(
        tmp_path, capsys, plant):
    """Only regular files (one name each) and folders: a named pipe as progress.csv would block
    the report's read; a hard-linked file would carry a write to its other name."""
    from sb3_diffrew.report import build_report

    run = run_train(tmp_path / "runs", "ippo", "dr", episodes=2)
    if plant == "fifo":
        (run / "progress.csv").unlink()
        os.mkfifo(run / "progress.csv")
    else:
        os.link(run / "command.txt", tmp_path / "elsewhere.txt")
    start = time.monotonic()
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert "hard link" in capsys.readouterr().err if plant == "hardlink" else True
    other = run_train(tmp_path / "more", "ippo", "gr", episodes=2)
    assert evaluate.main([str(other), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0
    (tmp_path / "runs" / other.name).parent.mkdir(exist_ok=True)
    os.rename(other, tmp_path / "runs" / other.name)
    build_report([tmp_path / "runs"], tmp_path / "out", window=1)
    assert "skipped" in capsys.readouterr().err
    assert time.monotonic() - start < 120


def test_a_link_planted_while_evaluating_is_replaced_never_written_through(tmp_path, monkeypatch):
    """The link check runs when a command starts; a link planted after it (here: the table
    file made a link to a file outside, just before the tables are written) is replaced."""
    from sb3_diffrew import evaluation
    from sb3_diffrew.run import load_config, own_eval_dir

    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    own = own_eval_dir(run, load_config(run))
    real = evaluation.run_trials

    def plant_then_run(*args, **kwargs):
        result = real(*args, **kwargs)
        own.mkdir(parents=True, exist_ok=True)
        (own / "metrics.csv").unlink(missing_ok=True)  # the table about to be written: now a link
        (own / "metrics.csv").symlink_to(victim)
        return result

    monkeypatch.setattr(evaluation, "run_trials", plant_then_run)
    argv = [str(run), "--trials", "1", "--episodes", "1", "--no-progress", "--no-reference"]
    assert evaluate.main(argv) == 0
    assert victim.read_text() == "precious\n"
    assert not (own / "metrics.csv").is_symlink() and "run," in (own / "metrics.csv").read_text()


def test_ctrl_c_before_the_first_step_says_so_instead_of_an_attribute_error(tmp_path, monkeypatch, capsys):
    from sb3_diffrew.algos.mappo import MAPPO

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(MAPPO, "_setup_learn", interrupted)
    argv = ["--algo", "ippo", "--episodes", "2", "--run-dir", str(tmp_path), "--run-name", "cut",
            "--no-progress", *TINY]
    assert train.main(argv) == 130
    out = capsys.readouterr()
    assert "interrupted before the first step" in out.out and "AttributeError" not in out.err


def test_a_config_yaml_edited_to_supersuit_with_8_seats_is_refused_not_run_short(tmp_path, capsys):
    """It once stopped early with exit code 0 (SuperSuit's rows are the env's 25 slots)."""
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg.update(vec_env="supersuit", n_seats=8, horizon="vehicle")
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert exit_code(train.main, ["--resume", str(run), "--episodes", "3", "--no-progress"]) == 2
    assert "n_seats" in capsys.readouterr().err


def test_the_report_into_a_place_it_cannot_write_exits_2_with_a_message(tmp_path, capsys):
    """A read-only or full --out, or (here, testable as root too) a file where the folder goes."""
    from sb3_diffrew.report.__main__ import main as report_main

    run_train(tmp_path / "runs", "ippo", "dr", episodes=1)
    out = tmp_path / "taken"
    out.write_text("a file, not a folder\n")
    with pytest.raises(SystemExit) as stop:
        report_main([str(tmp_path / "runs"), "--out", str(out)])
    assert stop.value.code == 2 and "cannot write the report" in capsys.readouterr().err
    assert out.read_text() == "a file, not a folder\n"


def test_links_planted_while_training_are_replaced_or_refused_never_written_through(tmp_path, monkeypatch,
                                                                                      capsys):
    """Links planted after the start check, while training runs: the final model's name and
    ``progress.csv`` made links to a file outside are replaced (the file outside untouched);
    the checkpoints folder made a link to a folder outside is refused (nothing lands there)."""
    from sb3_diffrew.algos.mappo import MAPPO

    victim, outside = tmp_path / "victim.txt", tmp_path / "outside"
    victim.write_text("precious\n")
    outside.mkdir()
    run = tmp_path / "runs" / "planted"
    real = MAPPO.learn

    def plant_then_learn(self, *args, **kwargs):
        for name in ("final.safetensors", "final.json", "progress.csv"):
            (run / name).unlink(missing_ok=True)
            (run / name).symlink_to(victim)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(MAPPO, "learn", plant_then_learn)
    argv = ["--algo", "ippo", "--episodes", "2", "--run-dir", str(tmp_path / "runs"), "--run-name", "planted",
            "--checkpoint-every", "0", "--eval-every", "0", *TINY, "--set", "episodes_per_update=1",
            "--set", "batch_size=64"]
    assert train.main(argv) == 0
    assert victim.read_text() == "precious\n"
    for name in ("final.safetensors", "final.json", "progress.csv"):
        assert not (run / name).is_symlink() and (run / name).stat().st_size > 0, name

    def link_checkpoints_then_learn(self, *args, **kwargs):
        shutil.rmtree(run / "checkpoints", ignore_errors=True)
        (run / "checkpoints").symlink_to(outside, target_is_directory=True)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(MAPPO, "learn", link_checkpoints_then_learn)
    argv = [*argv[:7], "planted2", *argv[8:]]
    argv[argv.index("--checkpoint-every") + 1] = "1"
    run = tmp_path / "runs" / "planted2"
    assert train.main(argv) == 2
    assert "refusing to write through it" in capsys.readouterr().err
    assert list(outside.iterdir()) == []


def test_a_full_disk_on_resume_exits_2_naming_it_and_leaves_the_run_as_it_was(tmp_path, monkeypatch, capsys):
    """A resume whose first write fails with ENOSPC: exit 2 with the disk's error (not a
    traceback), config.yaml as it was, no half-written file left beside it."""
    import errno
    import hashlib

    from sb3_diffrew.common import safe_files

    def digest(path) -> str:
        return hashlib.sha256(path.read_bytes()).hexdigest()

    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    before = {p.name: digest(p) for p in run.iterdir() if p.is_file()}

    def full(fd, payload):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(safe_files, "_write_all", full)
    assert exit_code(train.main, ["--resume", str(run), "--episodes", "3", "--no-progress"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    after = {p.name: digest(p) for p in run.iterdir() if p.is_file()}
    assert after["config.yaml"] == before["config.yaml"]
    assert not [name for name in after if ".tmp" in name]


def test_a_sweep_log_planted_as_a_link_is_refused_never_appended_through(tmp_path):
    """A cell's log in ``<sweep>/logs/`` made a link to a file outside (or a hard link) is
    refused when the cell's subprocess starts; the file outside stays as it was."""
    from sb3_diffrew.common.safe_files import UnsafeWrite
    from sb3_diffrew.sweep.process import LoggedProcess

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    logs = tmp_path / "sweep" / "logs"
    logs.mkdir(parents=True)
    (logs / "cell.log").symlink_to(victim)
    os.link(victim, logs / "other.log")
    for name in ("cell.log", "other.log"):
        with pytest.raises(UnsafeWrite):
            LoggedProcess(["true"], logs / name)
    assert victim.read_text() == "precious\n"
    done = LoggedProcess([sys.executable, "-c", "print('ran')"], logs / "fresh.log")
    assert done.wait(30) == 0 and "ran" in (logs / "fresh.log").read_text()


def test_sigterm_during_training_writes_a_checkpoint_exits_130_and_resume_goes_on(tmp_path):
    """SIGTERM (a scheduler, a sweep's Ctrl-C) in the middle of training: a checkpoint is
    written, the exit code is 130, and --resume continues to the budget."""
    run = tmp_path / "term"
    cmd = [sys.executable, "train.py", "--algo", "ippo", "--episodes", "400", "--run-dir", str(tmp_path),
           "--run-name", "term", "--checkpoint-every", "0", "--eval-every", "0", *TINY, *FAST["ippo"]]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (
            (run / "progress.csv").exists() and len((run / "progress.csv").read_text().splitlines()) > 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out
    assert "checkpoint" in out and list((run / "checkpoints").glob("ep_*.safetensors"))
    done = len(pd.read_csv(run / "progress.csv"))
    assert train.main(["--resume", str(run), "--episodes", str(done + 2), "--no-progress"]) == 0
    assert len(pd.read_csv(run / "progress.csv")) == done + 2


def test_an_env_worker_that_dies_raises_in_the_learner_instead_of_hanging(tmp_path):
    """A worker process killed mid-run (out of memory, a crash in SUMO): the learner's next
    step raises naming the worker, within seconds."""
    from sb3_diffrew.vec.vec_env import SeatVecEnv

    venv = SeatVecEnv(HighwayConfig(penetration=0.5, episode_steps=20), "dr", n_envs=2, n_seats=4)
    try:
        venv.reset()
        venv.step(np.full(venv.num_envs, 4))
        os.kill(venv.copies[1].process.pid, signal.SIGKILL)
        venv.copies[1].process.join(timeout=10)
        start = time.monotonic()
        with pytest.raises(RuntimeError, match="env worker .* died"):
            for _ in range(5):
                venv.step(np.full(venv.num_envs, 4))
        assert time.monotonic() - start < 30
    finally:
        with contextlib.suppress(Exception):
            venv.close()


def test_a_failure_while_setting_up_training_shows_the_original_error(tmp_path, monkeypatch, capsys):
    """An error before learn() has set its callbacks up: that error, not a failed checkpoint
    attempt's."""
    from sb3_diffrew.algos.mappo import MAPPO

    def broken(self, *args, **kwargs):
        raise ValueError("the original error")

    monkeypatch.setattr(MAPPO, "_setup_learn", broken)
    argv = ["--algo", "ippo", "--episodes", "2", "--run-dir", str(tmp_path), "--run-name", "setup",
            "--no-progress", *TINY]
    with pytest.raises(ValueError, match="the original error"):
        train.main(argv)
    assert "checkpoint attempt" not in capsys.readouterr().out


def test_tensorboard_events_never_go_through_a_link_planted_in_the_run_folder(tmp_path, monkeypatch, capsys):
    """``tb/`` made a link elsewhere before the writer opens it: refused (exit 2); ``tb/``
    swapped for a link while training runs: the events still go to the run's own folder."""
    from sb3_diffrew import training
    from sb3_diffrew.algos.mappo import MAPPO

    outside = tmp_path / "outside"
    outside.mkdir()
    argv = ["--algo", "ippo", "--episodes", "2", "--run-dir", str(tmp_path / "runs"), "--run-name", "tb1",
            "--checkpoint-every", "0", "--eval-every", "0", *TINY, "--set", "episodes_per_update=1",
            "--set", "batch_size=64"]
    real_build = training.build_model

    def plant_then_build(*args, **kwargs):
        (tmp_path / "runs" / "tb1" / "tb").symlink_to(outside, target_is_directory=True)
        return real_build(*args, **kwargs)

    monkeypatch.setattr(training, "build_model", plant_then_build)
    assert train.main(argv) == 2
    assert "refusing to write through it" in capsys.readouterr().err and list(outside.iterdir()) == []
    monkeypatch.setattr(training, "build_model", real_build)

    run = tmp_path / "runs" / "tb2"
    real_learn = MAPPO.learn

    def swap_then_learn(self, *args, **kwargs):
        (run / "tb").rename(run / "tb_real")
        (run / "tb").symlink_to(outside, target_is_directory=True)
        return real_learn(self, *args, **kwargs)

    monkeypatch.setattr(MAPPO, "learn", swap_then_learn)
    assert train.main([*argv[:7], "tb2", *argv[8:]]) == 0
    assert list(outside.iterdir()) == []
    assert [p.stat().st_size > 0 for p in (run / "tb_real").iterdir()] == [True]
