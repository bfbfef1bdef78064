"""``fixed_agents``: every slot an agent at every step, for vectorisers that need a fixed set.

SuperSuit's ``pettingzoo_env_to_vec_env_v1`` (and any one-row-per-agent vectoriser) needs every
agent of ``possible_agents`` in every step's dicts and ends an episode only when all of them
are done at once. The highway's CAVs enter and leave mid-episode, so the wrapped env presents
all ``n_slots`` agents every step:

- a slot without a CAV: observation of zeros, reward 0, ``terminated = truncated = False``,
  ``infos[agent] = {"action_mask": only keep-speed-hold-lane legal, "present": False}``;
- a slot whose CAV leaves: ``terminated=True`` (``truncated`` after a SUMO restart) that step,
  with its last observation and ``infos[agent]["exit"]``, as the env gives it; the slot is
  empty from the next step on;
- the episode's last step (the ``episode_steps``-th): every slot is truncated, CAVs that
  entered during that step and empty slots too, so the vectoriser resets; ``reset()`` without
  a seed goes on with the running traffic, as the env's does.

Rewards pass through: wrap a reward env (``sb3_diffrew.rewards.make_reward_env``) inside it.
The vectoriser's rows are the env's slots; an empty slot's row is padding a learner should
not train on (the action mask tells: more than one legal action means a CAV is there).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from .highway import ONLY_KEEP_HOLD


class FixedAgents(BaseParallelWrapper):
    """The wrapped highway env with ``agents == possible_agents`` at every step (module docstring)."""

    def __init__(self, env) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._episode_steps = base.config.episode_steps
        self._empty_obs = np.zeros(self.observation_space(self.possible_agents[0]).shape, dtype=np.float32)
        self._empty_mask = ONLY_KEEP_HOLD.astype(np.int8)

    @property
    def agents(self) -> list[str]:
        return list(self.possible_agents)

    @property
    def num_agents(self) -> int:
        return len(self.possible_agents)

    def _empty_info(self) -> dict[str, Any]:
        return {"action_mask": self._empty_mask.copy(), "present": False}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._fill(obs, infos)

    def step(self, actions: dict[str, Any]):
        live = set(self.env.agents)  # actions for empty slots are ignored
        obs, rewards, terms, truncs, infos = self.env.step({a: v for a, v in actions.items() if a in live})
        end = self.env.unwrapped.episode_step >= self._episode_steps
        obs, infos = self._fill(obs, infos)
        for agent in self.possible_agents:
            rewards.setdefault(agent, 0.0)
            terms.setdefault(agent, False)
            truncs[agent] = truncs.get(agent, False) or (end and not terms[agent])
        return obs, rewards, terms, truncs, infos

    def _fill(self, obs: dict, infos: dict) -> tuple[dict, dict]:
        for agent in self.possible_agents:
            if agent not in obs:
                obs[agent] = self._empty_obs.copy()
                infos[agent] = self._empty_info()
            else:
                infos.setdefault(agent, {})["present"] = True
        return {a: obs[a] for a in self.possible_agents}, {a: infos[a] for a in self.possible_agents}


def fixed_agents(env) -> FixedAgents:
    """``env`` (a highway ParallelEnv, reward-wrapped or not) with every slot an agent at every
    step: what SuperSuit's ``pettingzoo_env_to_vec_env_v1`` needs (module docstring)."""
    return FixedAgents(env)
