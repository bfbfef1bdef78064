"""Highway env -> reward wrapper -> slot padding -> SuperSuit -> SB3 VecEnv.

SB3 sees ``n_envs * K`` sub-environments: copy c's slot k is index ``c * K + k``. Each env copy
runs in its own worker process (libsumo allows one simulation per process).
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np
import supersuit as ss
from pettingzoo.utils.wrappers import BaseParallelWrapper
from supersuit.vector.concat_vec_env import ConcatVecEnv
from supersuit.vector.constructors import call_wrap
from supersuit.vector.multiproc_vec import ProcConcatVec, decompress_info
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper
from supersuit.vector.vector_constructors import vec_env_args

from envs.highway.config import HighwayConfig
from envs.highway.highway import ONLY_KEEP_HOLD, HighwayEnv

from .metrics import MetricsAccumulator
from .rewards import RewardConfig, TeamRewardWrapper, make_reward_env


def reward_wrapper_of(env) -> TeamRewardWrapper | None:
    while env is not None:
        if isinstance(env, TeamRewardWrapper):
            return env
        env = getattr(env, "env", None)
    return None


class SlotPadding(BaseParallelWrapper):
    """Every slot present at every step, as SuperSuit requires (instead of ``black_death_v3``,
    which in SuperSuit 3.11.0 misses truncation-only ends and one agent's exit).

    An empty slot has an all-zero observation, reward 0, one legal action (keep speed, hold
    lane) and ``info["active"] = False``. The step a slot's vehicle leaves is terminal for that
    slot, so no value is bootstrapped from one vehicle into the next one that takes the slot.
    At the 180th step every slot is truncated (SuperSuit then resets, which continues the
    traffic). At that step slot 0's info carries ``episode_metrics``: team return and its
    components, the Eq. 26-29 metrics, the share of occupied slot-steps and the reward state.
    With ``with_state`` every step's slot-0 info carries the global ``state`` (for QMIX).
    """

    def __init__(self, env, with_state: bool = False) -> None:
        super().__init__(env)
        base = env.unwrapped
        self.possible_agents = list(base.possible_agents)
        self._zero_obs = np.zeros(base.obs_dim, dtype=np.float32)
        self._with_state = with_state
        self._reward = reward_wrapper_of(env)
        self._episode_steps = base.config.episode_steps
        self._step_length = base.config.step_length
        self._new_episode()

    @property
    def agents(self) -> list[str]:
        return self.possible_agents

    def _new_episode(self) -> None:
        self._metrics = MetricsAccumulator(self._step_length)
        self._return = 0.0
        self._components: dict[str, float] = defaultdict(float)
        self._occupied = 0
        self._steps = 0

    def reset(self, seed: int | None = None, options: dict | None = None):
        if options and "reward_state" in options and self._reward is not None:
            self._reward.set_reward_state(options["reward_state"])
        obs, infos = self.env.reset(seed=seed, options=options)
        self._new_episode()
        padded_obs, padded_infos = {}, {}
        for agent in self.possible_agents:
            padded_obs[agent], padded_infos[agent] = self._pad_one(agent, obs, infos)
        self._attach_state(padded_infos)
        return padded_obs, padded_infos

    def _pad_one(self, agent: str, obs: dict, infos: dict) -> tuple[np.ndarray, dict]:
        if agent in obs:
            info = infos[agent]
            info["active"] = True
            return obs[agent], info
        return self._zero_obs, {"action_mask": ONLY_KEEP_HOLD, "active": False}

    def _attach_state(self, infos: dict) -> None:
        if self._with_state:
            infos[self.possible_agents[0]]["state"] = self.env.state()

    def step(self, actions: dict[str, Any]):
        live = self.env.agents
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: actions[a] for a in live if a in actions})
        record = self.env.unwrapped.step_record
        self._account(record, rewards, infos)
        end = self.env.unwrapped.episode_step >= self._episode_steps
        p_obs, p_rew, p_term, p_trunc, p_info = {}, {}, {}, {}, {}
        for agent in self.possible_agents:
            p_obs[agent], p_info[agent] = self._pad_one(agent, obs, infos)
            p_rew[agent] = float(rewards.get(agent, 0.0))
            p_term[agent] = bool(terms.get(agent, False))
            p_trunc[agent] = bool(truncs.get(agent, False)) or (end and not p_term[agent])
        self._attach_state(p_info)
        if end:
            p_info[self.possible_agents[0]]["episode_metrics"] = self._episode_summary()
        return p_obs, p_rew, p_term, p_trunc, p_info

    def _account(self, record: dict, rewards: dict, infos: dict) -> None:
        self._metrics.add_step(record)
        slots = record["slots"]
        self._steps += 1
        self._occupied += len(slots)
        if len(slots):
            first = self.possible_agents[slots[0]]
            self._return += float(rewards.get(first, 0.0))
            for name, value in infos[first].get("reward_components", {}).items():
                self._components[name] += value

    def _episode_summary(self) -> dict[str, Any]:
        self._metrics.end_episode()
        summary = {"team_return": self._return,
                   "occupied_share": self._occupied / max(1, self._steps * len(self.possible_agents)),
                   "components": dict(self._components), "metrics": self._metrics.summary(),
                   "raw_metrics": self._metrics.raw()}
        if self._reward is not None:
            summary["reward_state"] = self._reward.get_reward_state()
        return summary


class SB3HighwayVecEnv(SB3VecEnvWrapper):
    """SuperSuit 3.11.0's SB3 wrapper with three narrow fixes:

    - seeding: ``seed()`` is stored and used at the next ``reset`` (the original forwards to a
      vector env that has no ``seed()`` and crashes when an algorithm is given ``seed=``);
    - ``info["TimeLimit.truncated"]`` is set where a slot was truncated but not terminated, so
      SB3 bootstraps at the 18 s cut of the continuing task but not when a vehicle leaves;
    - action masks: ``has_attr("action_masks")`` / ``env_method("action_masks")`` return the
      masks of the latest step's infos (what MaskablePPO and our DQN ask for).
    Reset options (``set_options``) reach the PettingZoo env (used to restore CR's estimate).
    """

    def __init__(self, venv, n_slots: int, state_dim: int | None = None,
                 episode_steps: int | None = None) -> None:
        super().__init__(venv)
        self.n_slots, self.state_dim, self.episode_steps = n_slots, state_dim, episode_steps
        self._pending_seed: int | None = None
        self._pending_options: dict | None = None
        self._masks = np.ones((self.num_envs, 9), dtype=bool)

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._pending_seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def set_options(self, options: dict | list | None = None) -> None:
        self._pending_options = options[0] if isinstance(options, list) else options

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = seed if seed is not None else self._pending_seed
        options = options if options is not None else self._pending_options
        self._pending_seed = self._pending_options = None
        observations, infos = self.venv.reset(seed=seed, options=options)
        self.reset_infos = self._flat_reset_infos(infos)
        self._store_masks(self.reset_infos)
        return observations

    def step_wait(self):
        observations, rewards, terms, truncs, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info["TimeLimit.truncated"] = bool(truncs[i] and not terms[i])
        self._store_masks(infos)
        return observations, rewards, np.logical_or(terms, truncs), infos

    def _flat_reset_infos(self, infos: list) -> list[dict]:
        # SuperSuit 3.11.0's ProcConcatVec.reset returns the workers' compressed infos
        # ([(index, info), ...] per worker) where step() decompresses them.
        if infos and isinstance(infos[0], list):
            return decompress_info(self.num_envs, self.venv.idx_starts, infos)
        return list(infos)

    def _store_masks(self, infos: list[dict]) -> None:
        self._masks = np.stack([info.get("action_mask", ONLY_KEEP_HOLD) for info in infos])

    def action_masks(self) -> np.ndarray:
        return self._masks

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks"

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        if method_name == "action_masks":
            return list(self._masks)
        raise AttributeError(f"{method_name!r} is not available through the SuperSuit vector env")


def make_padded_env(env_config: HighwayConfig, reward: str, reward_config: RewardConfig,
                    with_state: bool = False) -> SlotPadding:
    env = HighwayEnv(env_config)
    return SlotPadding(make_reward_env(env, reward, reward_config), with_state=with_state)


def make_vec_env(env_config: HighwayConfig, reward: str = "dr",
                 reward_config: RewardConfig | None = None, n_envs: int = 1,
                 with_state: bool = False) -> SB3HighwayVecEnv:
    """The training VecEnv: ``n_envs`` copies of the env, each in a worker process."""
    if n_envs < 1:
        raise ValueError(f"n_envs={n_envs!r} must be >= 1")
    padded = make_padded_env(env_config, reward, reward_config or RewardConfig(), with_state)
    markov = ss.pettingzoo_env_to_vec_env_v1(padded)
    # One worker process per copy, so the learner's process holds no SUMO (libsumo: one per
    # process). concat_vec_envs_v1 (SuperSuit 3.11.0) keeps a single copy in-process, so the
    # process-per-copy layout it builds for num_cpus > 1 is built here for every n_envs.
    env_fns, obs_space, act_space = vec_env_args(markov, n_envs)
    venv = ProcConcatVec([call_wrap(ConcatVecEnv, [fn]) for fn in env_fns], obs_space, act_space,
                         n_envs * markov.num_envs, markov.metadata)
    base = padded.unwrapped
    return SB3HighwayVecEnv(venv, env_config.n_slots, base.state_dim, env_config.episode_steps)
