"""The toolkit open to the user's own parts: a reward named by its import path (trained,
recorded in config.yaml, rebuilt by evaluate.py, --resume and a sweep; a broken one stops with a
clear message), and stock SB3 algorithms on the toolkit's VecEnv."""

from __future__ import annotations

import textwrap

import pandas as pd
import pytest
import yaml

from sb3_diffrew.cli import evaluate, sweep, train
from sb3_diffrew.run import load_config, own_eval_dir

EXAMPLE = "examples.my_reward:speed_and_arrival"
TINY = ["--n-envs", "1", "--eval-every", "1", "--eval-episodes", "1", "--checkpoint-every", "1",
        "--no-progress", "--set", "env.warmup_steps=50", "--set", "episodes_per_update=1",
        "--set", "batch_size=64", "--penetration", "1.0"]


def train_with(tmp_path, reward: str, episodes: int = 2, name: str = "mine") -> int:
    return train.main(["--algo", "ippo", "--reward", reward, "--episodes", str(episodes),
                       "--run-dir", str(tmp_path), "--run-name", name, *TINY])


def test_the_example_reward_trains_evaluates_and_resumes_from_its_import_path(tmp_path):
    assert train_with(tmp_path, EXAMPLE) == 0
    run = tmp_path / "mine"
    assert yaml.safe_load((run / "config.yaml").read_text())["reward"] == EXAMPLE
    progress = pd.read_csv(run / "progress.csv")
    assert {"reward_speed", "reward_arrival", "reward_collision"} <= set(progress.columns)
    assert train.main(["--resume", str(run), "--episodes", "3", "--no-progress"]) == 0
    assert len(pd.read_csv(run / "progress.csv")) == 3
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0
    table = pd.read_csv(own_eval_dir(run, load_config(run)) / "metrics.csv")
    assert table["reward"].tolist() == [EXAMPLE, EXAMPLE]  # best and final, rebuilt from the path


def test_a_sweep_takes_a_user_reward_on_its_rewards_axis(tmp_path, capsys):
    assert sweep.main(["--algos", "ippo", "--rewards", "dr", EXAMPLE, "--penetrations", "0.5",
                       "--seeds", "0", "--episodes", "1", "--dry-run", "--sweep-dir", str(tmp_path)]) == 0
    assert "ippo_speed_and_arrival_p0.5_s0" in capsys.readouterr().out


@pytest.mark.parametrize("reward, says", [
    ("no_such_module:fn", "cannot import no_such_module"),
    ("examples.my_reward:missing", "has no function missing"),
    ("not a path", "unknown reward"),
])
def test_a_reward_that_cannot_be_built_exits_2_before_anything_is_written(tmp_path, capsys, reward, says):
    with pytest.raises(SystemExit) as err:
        train_with(tmp_path, reward)
    assert err.value.code == 2 and says in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("name, body, says", [
    ("raising_reward", "raise ZeroDivisionError('oops')", "raised ZeroDivisionError: oops"),
    ("nan_reward", "return float('nan')", "non-finite"),
])
def test_a_reward_that_fails_at_run_time_names_the_step_and_keeps_what_was_written(
        tmp_path, capsys, monkeypatch, name, body, says):
    module = tmp_path / "lib" / f"{name}.py"
    module.parent.mkdir()
    module.write_text(textwrap.dedent(f"""
        calls = 0

        def reward(record, config):
            global calls
            calls += 1
            if calls > 200:  # a good first episode, then the failure
                {body}
            return 1.0
    """))
    monkeypatch.syspath_prepend(str(module.parent))
    code = train_with(tmp_path / "runs", f"{name}:reward", episodes=4)
    err = capsys.readouterr().err
    assert code == 2 and f"reward {name}:reward at step" in err and says in err
    run = tmp_path / "runs" / "mine"
    assert list((run / "checkpoints").glob("ep_*.safetensors"))  # the checkpoint before the error
    assert len(pd.read_csv(run / "progress.csv")) >= 1


@pytest.mark.parametrize("algo", ["maskable_ppo", "dqn"])
def test_stock_sb3_algorithms_train_and_evaluate_on_the_toolkits_vecenv(algo):
    """Bring your own SB3 algorithm: examples/stock_sb3.py trains stock MaskablePPO and DQN on
    make_vec_env and evaluates them with the toolkit's rollout loop."""
    from examples.stock_sb3 import train as train_stock

    model, result = train_stock(algo, episodes=4)
    assert model.num_timesteps > 0
    assert 0.0 <= result.metrics["success_rate"] <= 100.0
