"""The SuperSuit path on the real simulation: PettingZoo's SB3 recipe trains on the highway
through ``highway_v0.fixed_agents``, drives the same simulation as the seat VecEnv, and
``train.py --vec-env supersuit`` trains IPPO and MADQN."""

from __future__ import annotations

import numpy as np
import pytest
import supersuit as ss
from stable_baselines3 import PPO

from envs import highway_v0
from envs.highway.config import HighwayConfig
from sb3_diffrew.cli import evaluate, train
from sb3_diffrew.rewards import make_reward_env
from sb3_diffrew.vec.supersuit import make_supersuit_vec_env
from sb3_diffrew.vec.vec_env import make_vec_env

SHORT = {"warmup_steps": 50, "episode_steps": 40}


def test_fixed_agents_presents_every_slot_every_step_and_ends_only_at_the_time_limit():
    # Not parallel_api_test: it requires a done agent to leave ``agents``, the very thing
    # SuperSuit's vectoriser cannot take (a slot here stays, empty, after its CAV left).
    env = highway_v0.fixed_agents(highway_v0.parallel_env(penetration=1.0, episode_steps=40))
    obs, infos = env.reset(seed=1)
    assert list(obs) == env.possible_agents == env.agents
    exits = empties = 0
    for step in range(1, 81):
        actions = {a: int(np.flatnonzero(infos[a]["action_mask"])[0]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        assert list(obs) == env.possible_agents == env.agents
        for agent in env.possible_agents:
            if not infos[agent]["present"]:  # an empty slot: zeros, nothing but keep-hold
                empties += 1
                assert not obs[agent].any() and rewards[agent] == 0.0
                assert infos[agent]["action_mask"].tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0]
            exits += bool(terms[agent])
        end = step % SHORT["episode_steps"] == 0
        assert all(terms[a] or truncs[a] for a in env.possible_agents) == end
        if end:  # as SuperSuit does: the traffic goes on
            obs, infos = env.reset()
    assert exits > 0 and empties > 0
    env.close()


def _act(obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """A fixed deterministic policy of a row's observation: the same vehicle gets the same
    action whichever row holds it (lane changes included)."""
    weights = np.sin(np.arange(obs.shape[1] * 9, dtype=np.float64)).reshape(obs.shape[1], 9)
    scores = np.where(masks, obs @ weights, -np.inf)
    return scores.argmax(axis=1)


def _vehicles(obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
    rows = obs[masks.sum(axis=1) > 1]
    return rows[np.lexsort(rows.T[::-1])]


def test_supersuit_path_and_seat_vec_env_drive_the_same_simulation_and_rewards():
    cfg = HighwayConfig(episode_steps=40)  # the default warm-up: CAVs reach the exits
    theirs = make_supersuit_vec_env(cfg, "dr", n_envs=1)
    ours = make_vec_env(cfg, "dr", n_envs=1, n_seats=cfg.n_slots)
    try:
        theirs.seed(3)
        ours.seed(3)
        obs_t, obs_o = theirs.reset(), ours.reset()
        summaries = 0
        for step in range(120):
            masks_t, masks_o = theirs.action_masks(), ours.action_masks()
            assert np.array_equal(_vehicles(obs_t, masks_t), _vehicles(obs_o, masks_o)), step
            obs_t, rew_t, _, info_t = theirs.step(_act(obs_t, masks_t))
            obs_o, rew_o, _, info_o = ours.step(_act(obs_o, masks_o))
            assert sorted(rew_t[rew_t != 0]) == pytest.approx(sorted(rew_o[rew_o != 0]), abs=0), step
            assert theirs.episode_ends().tolist() == ours.episode_ends().tolist()
            if ours.episode_ends().any():
                summaries += 1
                a, b = info_t[0]["episode_metrics"], info_o[0]["episode_metrics"]
                assert a["team_return"] == b["team_return"]
                np.testing.assert_equal(a["metrics"], b["metrics"])
        assert summaries == 3
    finally:
        theirs.close()
        ours.close()


def test_pettingzoos_sb3_recipe_trains_stock_ppo_on_the_highway():
    env = highway_v0.fixed_agents(make_reward_env(highway_v0.parallel_env(**SHORT), "dr"))
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=2,
                                 base_class="stable_baselines3")
    try:
        model = PPO("MlpPolicy", venv, n_steps=40, batch_size=200, n_epochs=1, verbose=0)
        model.learn(total_timesteps=2 * 25 * 40 * 2)  # 2 episodes of each of the 2 copies
        assert model.num_timesteps >= 4000
        assert np.isfinite(model.logger.name_to_value["train/value_loss"])
    finally:
        venv.close()


@pytest.mark.parametrize("algo", ["ippo", "madqn"])
def test_train_py_vec_env_supersuit_trains_and_evaluates(tmp_path, algo):
    fast = {"ippo": ["--set", "episodes_per_update=2", "--set", "batch_size=64"],
            "madqn": ["--set", "learning_starts_episodes=1"]}[algo]
    argv = ["--algo", algo, "--vec-env", "supersuit", "--episodes", "4", "--n-envs", "2",
            "--run-dir", str(tmp_path), "--run-name", "ss", "--eval-every", "2", "--eval-episodes", "1",
            "--no-progress", "--set", "env.warmup_steps=50", *fast]
    assert train.main(argv) == 0
    run = tmp_path / "ss"
    assert "vec_env: supersuit" in (run / "config.yaml").read_text()
    assert "n_seats: 25" in (run / "config.yaml").read_text()
    assert len((run / "progress.csv").read_text().splitlines()) >= 5
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--no-progress",
                          "--no-reference"]) == 0


@pytest.mark.parametrize("argv, message", [
    (["--algo", "qmix", "--vec-env", "supersuit"], "no global state"),
    (["--algo", "mappo", "--vec-env", "supersuit"], "no global state"),
    (["--algo", "ippo", "--reward", "cr", "--vec-env", "supersuit"], "CR"),
    (["--algo", "ippo", "--vec-env", "supersuit", "--n-seats", "8"], "slots"),
])
def test_supersuit_path_refuses_what_it_cannot_carry(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        train.main([*argv, "--run-dir", str(tmp_path)])
    assert err.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_without_the_supersuit_extra_the_supersuit_path_says_how_to_install_it(monkeypatch, capsys):
    import importlib.util

    from sb3_diffrew.cli import train

    real = importlib.util.find_spec
    def find_spec(name, *args):
        return None if name == "supersuit" else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    with pytest.raises(SystemExit) as stop:
        train.main(["--algo", "ippo", "--vec-env", "supersuit", "--print-config"])
    assert stop.value.code == 2 and "sb3-diffrew[supersuit]" in capsys.readouterr().err


def readme_supersuit_snippet() -> str:
    """The README's SuperSuit recipe, the Python block that imports supersuit, as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "import supersuit" in b]
    assert len(blocks) == 1, "the README has one SuperSuit recipe"
    return "from envs import highway_v0\nfrom sb3_diffrew.rewards import make_reward_env\n" + blocks[0]


def test_the_readmes_supersuit_recipe_runs_as_written_for_one_episode(monkeypatch):
    """The snippet itself (imports, threads, VecMonitor, PPO's settings), its budget cut to one
    episode of each copy so the default run stays short; the budget as written is the slow test."""
    source = readme_supersuit_snippet()
    assert "model.learn(2 * 25 * 180 * 10" in source
    namespace: dict = {}
    exec(compile(source.replace("2 * 25 * 180 * 10", "2 * 25 * 180 * 1").replace(
        "progress_bar=True", "progress_bar=False"), "README.md", "exec"), namespace)  # noqa: S102
    model, venv = namespace["model"], namespace["venv"]
    try:
        assert model.num_timesteps >= 2 * 25 * 180
        assert np.isfinite(model.logger.name_to_value["train/value_loss"])  # an update happened
    finally:
        venv.close()


@pytest.mark.slow
def test_the_readmes_supersuit_recipe_runs_as_written():
    namespace: dict = {}
    exec(compile(readme_supersuit_snippet().replace("progress_bar=True", "progress_bar=False"),
                 "README.md", "exec"), namespace)  # noqa: S102
    try:
        assert namespace["model"].num_timesteps >= 2 * 25 * 180 * 10
    finally:
        namespace["venv"].close()
