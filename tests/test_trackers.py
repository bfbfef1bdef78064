"""``train.py --track``: every episode's row reaches Weights & Biases and MLflow, offline, and
the run folder stays one the toolkit opens (no links in it)."""

from __future__ import annotations

import time

import pytest
from test_training import FAST, TINY

from sb3_diffrew.cli import evaluate, train


def tracked_run(tmp_path, tracker: str):
    argv = ["--algo", "ippo", "--episodes", "2", "--run-dir", str(tmp_path), "--run-name", f"run_{tracker}",
            "--checkpoint-every", "0", "--eval-every", "0", "--track", tracker, *TINY, *FAST["ippo"]]
    assert train.main(argv) == 0
    return tmp_path / f"run_{tracker}"


def test_mlflow_gets_every_episodes_metrics_and_the_config(tmp_path):
    pytest.importorskip("mlflow")
    run = tracked_run(tmp_path, "mlflow")
    [metrics] = list((run / "mlruns").glob("*/*/metrics"))
    rows = (metrics / "team_return").read_text().split("\n")
    assert [int(line.split()[2]) for line in rows if line] == [1, 2]  # one value per episode, its step
    assert (metrics / "success_rate").exists()
    params = metrics.parent / "params"
    assert (params / "algo").read_text() == "ippo" and (params / "hyperparams.gamma").exists()


def test_wandb_logs_offline_beside_the_run_folder_which_stays_link_free(tmp_path):
    pytest.importorskip("wandb")
    run = tracked_run(tmp_path, "wandb")
    [log] = list((tmp_path / ".wandb" / "wandb").glob("offline-run-*/run-*.wandb"))
    deadline = time.monotonic() + 30
    while b"success_rate" not in log.read_bytes() and time.monotonic() < deadline:
        time.sleep(0.2)  # under pytest, wandb's service finishes writing after finish() returns
    data = log.read_bytes()
    assert b"team_return" in data and b"success_rate" in data
    assert not (run / "wandb").exists()  # wandb keeps a link in its folder: never in a run folder
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0


def test_an_unknown_or_missing_tracker_exits_2_before_training(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "mlflow" else real(name, *a))
    with pytest.raises(SystemExit) as err:
        train.main(["--track", "mlflow", "--run-dir", str(tmp_path), "--run-name", "x", "--episodes", "1"])
    assert err.value.code == 2 and "pip install 'sb3-diffrew[track]'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
