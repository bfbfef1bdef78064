"""Learner-side observation extensions: values appended to every seat's observation."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnvWrapper


class AppendedObservation(VecEnvWrapper):
    """Appends ``extra()`` ((num_envs, extra_dim) values after the reset or step) to every
    seat's observation, terminal observations included."""

    def __init__(self, venv, extra_dim: int) -> None:
        self.base_dim = venv.observation_space.shape[0]
        space = spaces.Box(-np.inf, np.inf, (self.base_dim + extra_dim,), np.float32)
        super().__init__(venv, observation_space=space)

    def extra(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.reset_infos = self.venv.reset_infos
        return np.concatenate([obs, self.extra()], axis=1, dtype=np.float32)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        extra = self.extra()
        for i, info in enumerate(infos):
            if "terminal_observation" in info:
                info["terminal_observation"] = np.concatenate([info["terminal_observation"], extra[i]])
        return np.concatenate([obs, extra], axis=1, dtype=np.float32), rewards, dones, infos
