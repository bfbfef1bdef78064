"""The SuperSuit path: PettingZoo's own SB3 recipe on the highway, beside the seat VecEnv.

The stack, each layer a library's or a documented wrapper::

    highway_v0.parallel_env -> make_reward_env (GR, DR, yours) -> highway_v0.fixed_agents
      -> SB3Signals -> ss.pettingzoo_env_to_vec_env_v1 -> ss.concat_vec_envs_v1
      -> SuperSuitVecEnv

One row per env slot (``n_slots``, 25), so most rows are empty padding (zero observation,
only keep-hold legal). Our MAPPO and MADQN skip those rows (a row holds a CAV iff more than one
action is legal); a stock SB3 algorithm trains on them too. ``--vec-env seats`` (the default)
computes on 8 seats per copy instead of 25 slots and pipelines its copies: faster
(``docs/benchmarks.md``).

Beyond SB3's VecEnv API, as the seat VecEnv: ``action_masks()``, ``episode_ends()`` (the
per-copy flag: every row of a copy done in one step happens only at the time limit, where
``fixed_agents`` ends every slot) and ``n_seats`` (rows per copy).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnvWrapper

from envs.registry import scenario_of

from ..common.layout import SeatLayout
from ..rewards import RewardConfig, make_reward_env
from .episodes import EpisodeAccount


class SB3Signals(BaseParallelWrapper):
    """What SB3 reads and SuperSuit 3.11.0 does not give: each done agent's
    ``terminal_observation`` (SuperSuit adds it only when the whole episode ends) and
    ``TimeLimit.truncated`` (SuperSuit folds truncation into ``done``, so SB3 would not
    bootstrap at the time limit); and for loggers, the episode's summary as
    ``infos[possible_agents[0]]["episode_metrics"]`` at its last step (the seat VecEnv's)."""

    def __init__(self, env) -> None:
        super().__init__(env)
        self._account = EpisodeAccount(env.unwrapped, len(env.possible_agents))

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._account.new_episode()
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        record = self.env.unwrapped.step_record
        acting = [self.possible_agents[k] for k in record["slots"].tolist()]
        components = infos[acting[0]].get("reward_components", {}) if acting else {}
        self._account.add_step(record, [rewards[a] for a in acting], components, len(acting))
        infos = {a: dict(info) for a, info in infos.items()}  # ours to change, not the env's
        for agent in self.possible_agents:
            if terms[agent] or truncs[agent]:
                infos[agent]["terminal_observation"] = obs[agent]
                infos[agent]["TimeLimit.truncated"] = bool(truncs[agent] and not terms[agent])
        if all(terms[a] or truncs[a] for a in self.possible_agents):
            infos[self.possible_agents[0]]["episode_metrics"] = self._account.summary()
        return obs, rewards, terms, truncs, infos


def supersuit_parallel_env(env_config: Any, reward: Any = "dr",
                           reward_config: RewardConfig | None = None) -> SB3Signals:
    """The PettingZoo env that SuperSuit vectorises: reward, every slot an agent, SB3's signals."""
    entry = scenario_of(env_config)
    if entry.fixed_agents is None:
        raise ValueError(f"env {entry.id!r} has no fixed_agents wrapper: it cannot take --vec-env supersuit")
    env = make_reward_env(entry.parallel_env(env_config), reward, reward_config or RewardConfig())
    return SB3Signals(entry.fixed_agents(env))


class SuperSuitVecEnv(VecEnvWrapper):
    """SuperSuit's SB3 VecEnv with what our algorithms and callbacks read (module docstring)."""

    def __init__(self, venv, n_slots: int, episode_steps: int) -> None:
        super().__init__(venv)
        self.n_seats, self.n_copies, self.episode_steps = n_slots, venv.num_envs // n_slots, episode_steps
        self._layout = SeatLayout(self.n_copies, n_slots)
        self._masks = np.ones((self.num_envs, int(self.action_space.n)), dtype=np.bool_)
        self._episode_ends = np.zeros(self.n_copies, dtype=bool)
        self._pending_seed: int | None = None

    def seed(self, seed: int | None = None):
        self._pending_seed = seed  # used by the next reset (copy c gets seed + c, as ours)
        return [None if seed is None else seed + c for c in range(self.n_copies)]

    def reset(self) -> np.ndarray:
        seed, self._pending_seed = self._pending_seed, None
        # SuperSuit 3.11.0's SB3VecEnvWrapper.reset(seed) calls self.seed(), which its
        # gymnasium vector env lacks; seeding the vector env beneath it directly avoids that.
        vector_env = self.venv.venv
        obs, infos = vector_env.reset(seed=seed)
        if hasattr(vector_env, "idx_starts"):
            # SuperSuit 3.11.0's ProcConcatVec.reset returns its workers' compressed infos
            # ((index, info) pairs per worker); its step_wait decompresses them, reset does not.
            from supersuit.vector.multiproc_vec import decompress_info

            infos = decompress_info(vector_env.num_envs, vector_env.idx_starts, infos)
        self.venv.reset_infos = self.reset_infos = list(infos)
        self._take_masks(infos)
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._take_masks(infos)
        self._episode_ends = self._layout.by_copy(np.asarray(dones, dtype=bool)).all(axis=1)
        return obs, rewards, np.asarray(dones, dtype=bool), infos

    def _take_masks(self, infos: list[dict]) -> None:
        for i, info in enumerate(infos):
            self._masks[i] = np.asarray(info["action_mask"], dtype=bool)

    def action_masks(self) -> np.ndarray:
        """(num_envs, n_actions) legal actions for the next decision."""
        return self._masks.copy()

    def episode_ends(self) -> np.ndarray:
        """(n_copies,) bool: which copies' episodes ended with the last step."""
        return self._episode_ends.copy()

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> Any:
        if method_name == "action_masks":
            return self._masks.copy()
        return self.venv.env_method(method_name, *args, indices=indices, **kwargs)

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks"

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":  # SB3's VecEnv asks when built; SuperSuit's cannot say
            return [None] * self.num_envs
        return self.venv.get_attr(attr_name, indices)


def make_supersuit_vec_env(env_config: Any, reward: Any = "dr",
                           reward_config: RewardConfig | None = None, n_envs: int = 1) -> SuperSuitVecEnv:
    """``n_envs`` copies through SuperSuit, each in its own process (libsumo: one per process)."""
    import supersuit as ss

    env = supersuit_parallel_env(env_config, reward, reward_config)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), n_envs, num_cpus=n_envs,
                                 base_class="stable_baselines3")
    return SuperSuitVecEnv(venv, env_config.n_slots, env_config.episode_steps)
