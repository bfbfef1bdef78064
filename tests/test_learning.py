"""A learning check (slow): MAPPO + DR at 100 % penetration beats a random policy."""

from __future__ import annotations

import numpy as np
import pytest

import train
from sb3_diffrew.evaluation import load_checked_model, resolve_checkpoint, run_episodes
from sb3_diffrew.run import load_config
from sb3_diffrew.vec_env import make_vec_env


class RandomLegalPolicy:
    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, obs, state=None, episode_start=None, deterministic=True, action_masks=None):
        return np.array([self.rng.choice(np.flatnonzero(m)) for m in action_masks]), None


@pytest.mark.slow
def test_mappo_dr_beats_random_success_rate(tmp_path):
    argv = ["--algo", "mappo", "--reward", "dr", "--penetration", "1.0", "--episodes", "400",
            "--run-dir", str(tmp_path), "--run-name", "learn", "--eval-every", "100",
            "--no-progress"]
    assert train.main(argv) == 0
    run, path = resolve_checkpoint(tmp_path / "learn")
    cfg = load_config(run)
    env = make_vec_env(cfg.env_config, "dr", cfg.reward_cfg, n_seats=cfg.n_seats, in_process=True)
    model = load_checked_model(cfg, path, env)

    def success(policy, seed: int) -> float:
        env.seed(seed)
        return run_episodes(policy, env, 10).metrics["success_rate"]

    trained = [success(model, 500 + s) for s in range(3)]
    random = [success(RandomLegalPolicy(s), 500 + s) for s in range(3)]
    env.close()
    assert np.mean(trained) > np.mean(random) + 5.0, (trained, random)
