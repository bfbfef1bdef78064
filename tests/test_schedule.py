"""Resources never change what is learned: the number of env copies (train.py's 4, a sweep
cell's 1) gives the same per-episode schedule, resolved in config.yaml."""

from __future__ import annotations

import pytest
import yaml

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import ALGO_NAMES, build_model, default_hyperparams, make_algo_env
from sb3_diffrew.cli import train
from sb3_diffrew.run import load_config

PER_COPY = ("rollout_steps_per_copy", "train_freq_vector_steps")


def schedule(algo: str, n_envs: int) -> dict:
    args, _ = train.parse_args(["--algo", algo, "--n-envs", str(n_envs)])
    return train.build_config(args).schedule


@pytest.mark.parametrize("algo", ALGO_NAMES)
def test_one_and_four_env_copies_resolve_to_the_same_schedule(algo):
    one, four = schedule(algo, 1), schedule(algo, 4)
    same = {k: v for k, v in one.items() if k not in PER_COPY}
    assert same == {k: v for k, v in four.items() if k not in PER_COPY} and same


def test_the_models_built_for_one_and_four_copies_update_on_the_same_env_steps():
    """What SB3 counts per vector step, times the copies, is the same env-step schedule."""
    cfg = HighwayConfig(penetration=0.5)
    built = {}
    for algo in ("ippo", "madqn"):
        hp = default_hyperparams(algo)
        for copies in (1, 4):
            venv = make_algo_env(algo, hp, cfg, "dr", None, n_envs=copies, n_seats=8, env_in_learner=True)
            try:
                model = build_model(algo, venv, hp, cfg.episode_steps, 8, seed=0, device="cpu")
            finally:
                venv.close()
            if algo == "ippo":  # env steps per rollout (= per update)
                built[algo, copies] = model.n_steps * copies
            else:  # env steps between updates; seat-steps between target updates
                built[algo, copies] = (model.train_freq.frequency * copies, model.target_update_interval)
    assert built["ippo", 1] == built["ippo", 4] == 4 * cfg.episode_steps
    assert built["madqn", 1] == built["madqn", 4]


def test_copies_that_cannot_split_an_update_exit_2_before_anything_is_written(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        train.main(["--algo", "ippo", "--n-envs", "7", "--run-dir", str(tmp_path), "--no-progress"])
    assert err.value.code == 2
    assert "episodes_per_update=4" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_config_yaml_records_the_resolved_schedule(tmp_path):
    from test_training import run_train

    run = run_train(tmp_path, "madqn", "dr", episodes=1)
    saved = yaml.safe_load((run / "config.yaml").read_text())["schedule"]
    assert saved["env_steps_per_update"] == 8 and saved["train_freq_vector_steps"] == 8  # 1 copy
    assert saved["exploration"] == "max(0.05, 1 * 0.998^episodes)"


def test_a_run_folder_with_per_copy_schedules_reads_as_what_it_ran(tmp_path):
    old = {"algo": "mappo", "n_envs": 4, "reward": "dr", "env": {"penetration": 0.5},
           "hyperparams": {"n_steps_episodes": 1.0, "central_critic": False}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = load_config(tmp_path)
    assert cfg.algo == "ippo" and cfg.hyperparams == {"episodes_per_update": 4}
    old = {"algo": "madqn", "n_envs": 4, "reward": "dr", "env": {}, "hyperparams": {"train_freq": 2}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    cfg = load_config(tmp_path)
    assert cfg.hyperparams == {"train_freq_env_steps": 8, "epsilon_schedule": "linear"}


def test_the_critic_is_chosen_by_the_algorithm_name_not_a_hyperparameter(capsys):
    with pytest.raises(SystemExit):
        train.main(["--algo", "mappo", "--set", "central_critic=false"])
    assert "--algo ippo" in capsys.readouterr().err


def test_madqn_and_qmix_explore_on_one_episodic_schedule():
    """Table 2's "0.998 (episodic)": epsilon = max(0.05, 0.998^k) after k finished episodes,
    for both value methods, whatever the copies (k counts episodes of all copies)."""
    cfg = HighwayConfig(penetration=0.5)
    expected = {k: max(0.05, 0.998 ** k) for k in (0, 1, 500, 1496, 3000)}
    for algo in ("madqn", "qmix"):
        hp = default_hyperparams(algo)
        venv = make_algo_env(algo, hp, cfg, "dr", None, n_envs=2, n_seats=8, env_in_learner=True)
        try:
            model = build_model(algo, venv, hp, cfg.episode_steps, 8, seed=0, device="cpu")
        finally:
            venv.close()
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(None, []))
        for k, eps in expected.items():
            if algo == "madqn":
                model.num_timesteps = k * cfg.episode_steps * 8  # seat-steps of k episodes
                model._on_step()
                rate = model.exploration_rate
            else:
                model._episode_num = k
                rate = model.epsilon
            assert rate == pytest.approx(eps), (algo, k)
