"""The two-step cooperative matrix game of Rashid et al. (2018), as a tiny PettingZoo env.

Step 1: agent 0's action picks the second state (0 -> 2A, 1 -> 2B); reward 0.
Step 2: in 2A every joint action pays 7; in 2B the payoff is [[0, 1], [1, 8]]. Then the
episode terminates. The optimum is 8 (2B, both play 1); independent learners settle on 7.
"""

from __future__ import annotations

import numpy as np
import supersuit as ss
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_diffrew.vec_env import SB3HighwayVecEnv

PAYOFF_2B = np.array([[0.0, 1.0], [1.0, 8.0]])


class TwoStepGame(ParallelEnv):
    metadata = {"name": "two_step_v0"}

    def __init__(self) -> None:
        self.possible_agents = ["a0", "a1"]
        self.render_mode = None
        self.agents = []
        self._obs_space = spaces.Box(0.0, 1.0, (3,), np.float32)
        self._act_space = spaces.Discrete(2)
        self.state_id = 0

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def state(self) -> np.ndarray:
        return np.eye(3, dtype=np.float32)[self.state_id]

    def _infos(self):
        infos = {a: {"action_mask": np.ones(2, bool)} for a in self.possible_agents}
        infos["a0"]["state"] = self.state()
        return infos

    def reset(self, seed=None, options=None):
        self.agents, self.state_id = list(self.possible_agents), 0
        return {a: self.state() for a in self.agents}, self._infos()

    def step(self, actions):
        if self.state_id == 0:
            self.state_id = 1 + int(actions["a0"])
            reward, done = 0.0, False
        else:
            reward = 7.0 if self.state_id == 1 else PAYOFF_2B[actions["a0"], actions["a1"]]
            done = True
        obs = {a: self.state() for a in self.agents}
        out = (obs, dict.fromkeys(self.agents, float(reward)), dict.fromkeys(self.agents, done),
               dict.fromkeys(self.agents, False), self._infos())
        if done:
            self.agents = []
        return out


def make_vec(copies: int = 4) -> SB3HighwayVecEnv:
    markov = ss.pettingzoo_env_to_vec_env_v1(TwoStepGame())
    venv = ss.concat_vec_envs_v1(markov, copies, num_cpus=0, base_class="gymnasium")
    return SB3HighwayVecEnv(venv, n_slots=2, state_dim=3, episode_steps=2)


def greedy_return(model) -> float:
    env = TwoStepGame()
    obs, infos = env.reset()
    state, total = None, 0.0
    while env.agents:
        batch = np.stack([obs[a] for a in env.possible_agents])
        actions, state = model.predict(batch, state=state, deterministic=True,
                                       action_masks=np.ones((2, 2), bool))
        obs, rewards, *_ = env.step(dict(zip(env.possible_agents, actions.tolist())))
        total += rewards["a0"]
    return total
