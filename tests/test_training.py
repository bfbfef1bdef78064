"""train.py / evaluate.py end to end on the real env, resume after a kill, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from sb3_diffrew.cli import evaluate, train
from sb3_diffrew.run import load_config, own_eval_dir

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--n-envs", "1", "--eval-episodes", "1", "--no-progress", "--set", "env.warmup_steps=50"]
FAST = {"ippo": ["--set", "episodes_per_update=1", "--set", "batch_size=64"],
        "mappo": ["--set", "episodes_per_update=1", "--set", "batch_size=64"],
        "madqn": ["--set", "learning_starts_episodes=1"],
        "qmix": ["--set", "batch_size=2", "--set", "learning_starts_episodes=2",
                 "--set", "buffer_size=8"]}
FAST["vdn"] = FAST["qmix"]


def run_train(tmp_path: Path, algo: str, reward: str, episodes: int = 3, extra=()) -> Path:
    name = f"{algo}_{reward}"
    argv = ["--algo", algo, "--reward", reward, "--episodes", str(episodes), "--run-dir",
            str(tmp_path), "--run-name", name, "--checkpoint-every", "1", "--eval-every", "2",
            "--penetration", "1.0", *TINY, *FAST[algo], *extra]
    assert train.main(argv) == 0
    return tmp_path / name


@pytest.mark.parametrize("algo", ["ippo", "madqn", "qmix"])
@pytest.mark.parametrize("reward", ["gr", "cr", "dr"])
def test_train_then_evaluate_every_algo_and_reward(tmp_path, capsys, algo, reward):
    run = run_train(tmp_path, algo, reward)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["algo"] == algo and cfg["reward"] == reward and cfg["env"]["penetration"] == 1.0
    assert "-m sb3_diffrew.cli.train" in (run / "command.txt").read_text()
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert list((run / "checkpoints").glob("ep_*"))
    progress = pd.read_csv(run / "progress.csv")
    assert len(progress) >= 3 and progress["team_return"].notna().all()
    capsys.readouterr()
    assert evaluate.main([str(run), "--trials", "2", "--episodes", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    for column in ("Avg. Speed", "Min. Gap", "LC. Freq.", "Succ. Rate"):
        assert column in out
    own = own_eval_dir(run, load_config(run))
    table = pd.read_csv(own / "metrics.csv")
    assert {"avg_speed_mean", "success_rate_std"} <= set(table.columns)
    assert (own / "metrics.md").exists()


def test_resume_continues_steps_curve_and_cr_estimate(tmp_path):
    run = run_train(tmp_path, "ippo", "cr", episodes=2)
    before = pd.read_csv(run / "progress.csv")
    side = json.loads(sorted((run / "checkpoints").glob("ep_*.json"))[-1].read_text())
    assert side["reward_state"]["updates"] > 0
    assert train.main(["--resume", str(run), "--episodes", "4", "--no-progress"]) == 0
    after = pd.read_csv(run / "progress.csv")
    assert len(after) > len(before)
    assert list(after["episode"]) == list(range(1, len(after) + 1))
    assert after["timesteps"].is_monotonic_increasing
    assert after["timesteps"].iloc[len(before)] > before["timesteps"].iloc[-1]
    assert (run / "command.txt").read_text().count("\n") == 2


def test_killed_run_resumes_from_its_latest_checkpoint(tmp_path):
    name = "killed"
    cmd = [sys.executable, str(ROOT / "train.py"), "--episodes", "200", "--run-dir", str(tmp_path),
           "--run-name", name, "--checkpoint-every", "2", "--eval-every", "0", *TINY,
           *FAST["ippo"]]
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True)
    run = tmp_path / name
    deadline = time.time() + 120
    while time.time() < deadline and not list((run / "checkpoints").glob("ep_*.json")):
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = pd.read_csv(run / "progress.csv")
    assert len(done) >= 2
    assert train.main(["--resume", str(run), "--episodes", str(len(done) + 2), "--no-progress"]) == 0
    after = pd.read_csv(run / "progress.csv")
    assert len(after) > len(done)


@pytest.mark.parametrize("argv", [
    ["--algo", "ppo"], ["--reward", "xr"], ["--penetration", "1.5"],
    ["--resume", "no/such/run"], ["--set", "learning_rat=1"], ["--set", "env.n_slots=0"],
])
def test_bad_input_exits_with_code_2_before_anything_starts(tmp_path, argv):
    with pytest.raises(SystemExit) as info:
        train.main([*argv, "--run-dir", str(tmp_path)])
    assert info.value.code == 2
    assert not any(tmp_path.iterdir())


def test_evaluate_reports_missing_corrupt_and_mismatched_checkpoints(tmp_path, capsys):
    run = run_train(tmp_path, "ippo", "dr", episodes=2)
    assert evaluate.main([str(tmp_path / "nothing"), "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = run / "checkpoints" / "ep_9999999.safetensors"
    bad.write_bytes(b"garbage")
    assert evaluate.main([str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "cannot load" in err and "ep_9999999.safetensors" in err
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["env"]["max_neighbours"] = 3
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert evaluate.main([str(run), "--no-progress"]) == 2
    assert "shape" in capsys.readouterr().err


def test_plot_draws_training_curves_png(tmp_path):
    from sb3_diffrew.plot import plot_runs

    runs = [run_train(tmp_path, "ippo", reward, episodes=2) for reward in ("gr", "dr")]
    out = plot_runs(runs, tmp_path / "curves.png", smooth=1)
    assert out.stat().st_size > 10_000


def test_same_seed_same_training_curve_and_gif(tmp_path):
    a = run_train(tmp_path / "a", "ippo", "dr", episodes=2)
    b = run_train(tmp_path / "b", "ippo", "dr", episodes=2)
    cols = ["team_return", "avg_speed", "success_rate"]
    pd.testing.assert_frame_equal(pd.read_csv(a / "progress.csv")[cols],
                                  pd.read_csv(b / "progress.csv")[cols])
    gif = tmp_path / "drive.gif"
    assert evaluate.main([str(a), "--trials", "1", "--episodes", "1", "--gif", str(gif),
                          "--no-progress"]) == 0
    assert gif.stat().st_size > 1000


def test_mappo_with_central_critic_trains_and_evaluates(tmp_path):
    run = run_train(tmp_path, "mappo", "dr", episodes=2)
    assert yaml.safe_load((run / "config.yaml").read_text())["algo"] == "mappo"
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress"]) == 0


def test_qmix_resume_restores_counters_optimiser_and_replay(tmp_path):
    from safetensors.torch import load_file

    from sb3_diffrew.persistence import read_metadata

    def counters(path):
        return json.loads(read_metadata(path)["counters"])

    run = run_train(tmp_path, "qmix", "dr", episodes=3, extra=["--save-replay"])
    assert (run / "replay_buffer.npz").exists()
    ckpt = sorted((run / "checkpoints").glob("ep_*.safetensors"))[-1]
    saved = counters(ckpt)
    assert saved["_episode_num"] >= 3 and saved["_n_updates"] > 0
    assert any(k.startswith("optim.") for k in load_file(str(ckpt)))  # the optimiser's moments
    assert train.main(["--resume", str(run), "--episodes", "5", "--no-progress", "--save-replay"]) == 0
    final = counters(run / "final.safetensors")
    assert final["_episode_num"] > saved["_episode_num"]
    assert final["num_timesteps"] > saved["num_timesteps"]


def test_one_tensorboard_writer_with_episodes_on_every_x_axis(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = run_train(tmp_path, "ippo", "dr", episodes=3)
    events = list((run / "tb").glob("events.out.tfevents.*"))
    assert len(events) == 1
    acc = EventAccumulator(str(events[0]))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert any(t.startswith("losses/") for t in tags) and "charts/team_return" in tags
    # SB3's own time/ keys (seat-steps) are left out; time/fps and rollout/ep_rew_mean are ours
    # under SB3's names (env steps per second, the episode's team return)
    assert [t for t in tags if t.startswith("time/")] == ["time/fps"] and "rollout/ep_rew_mean" in tags
    episodes = len(pd.read_csv(run / "progress.csv"))
    for tag in tags:
        assert all(0 <= e.step <= episodes for e in acc.Scalars(tag)), tag


def test_training_and_its_greedy_evaluation_do_not_import_pandas():
    """pandas costs the learner ~65 MB (benchmarks/memory.py): only tables and plots load it."""
    import subprocess
    import sys

    code = ("import sys, sb3_diffrew.training, sb3_diffrew.callbacks, sb3_diffrew.evaluation; "
            "print(sorted(m for m in ('pandas', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
