"""The VecEnv stack an algorithm reads, built here from what its spec declares it needs.

``build_vec_stack``: the seats (``sb3_diffrew.vec.vec_env``) or SuperSuit's rows
(``sb3_diffrew.vec.supersuit``); CR's centering over all copies (``sb3_diffrew.vec.centering``);
what the algorithm reads beyond a seat's observation, appended to it on the learner side: the
global state (MAPPO's central critic) or the action mask (MADQN's replay buffer keeps it with
the next observation); then the return scaling.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from ..common.layout import SeatLayout
from ..rewards import learner_side
from .seats import SeatConfig

OBSERVATION_EXTRAS = (None, "state", "mask")


class AppendedObservation(VecEnvWrapper):
    """Appends ``extra()`` ((num_envs, extra_dim) values after the reset or step) to every
    seat's observation, terminal observations included (a terminal observation that is a
    teammate's, ``info["bootstrap_row"]``, gets that teammate's row)."""

    def __init__(self, venv, extra_dim: int) -> None:
        self.base_dim = venv.observation_space.shape[0]
        space = spaces.Box(-np.inf, np.inf, (self.base_dim + extra_dim,), np.float32)
        super().__init__(venv, observation_space=space)

    def extra(self) -> np.ndarray:
        raise NotImplementedError

    def group_observations(self, rows: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The observations of ``rows`` (a group of copies just received, stepped part by
        part: :mod:`sb3_diffrew.vec.pipelining`) as ``step_wait`` will return them."""
        return np.concatenate([obs, self.extra()[rows]], axis=1, dtype=np.float32)

    def reset(self) -> np.ndarray:
        obs = np.asarray(self.venv.reset())  # the seats' rows: one array
        self.reset_infos = self.venv.reset_infos
        return np.concatenate([obs, self.extra()], axis=1, dtype=np.float32)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        extra = self.extra()
        for i, info in enumerate(infos):
            if "terminal_observation" in info:
                row = info.get("bootstrap_row", i)
                info["terminal_observation"] = np.concatenate([info["terminal_observation"], extra[row]])
        return np.concatenate([obs, extra], axis=1, dtype=np.float32), rewards, dones, infos


class StateAugmentedVecEnv(AppendedObservation):
    """Appends each env copy's global state (``venv.global_states()``) to its seats'
    observations, terminal observations included."""

    def __init__(self, venv) -> None:
        self.actor_dim = venv.observation_space.shape[0]
        super().__init__(venv, venv.state_dim)
        # once: SB3's attribute lookup through the wrappers below costs more than the step's copy
        self._layout = SeatLayout.of(venv)

    def extra(self) -> np.ndarray:
        return self._layout.to_rows(self.venv.global_states())


class MaskInObservation(AppendedObservation):
    """Appends each seat's action mask (0/1) to its observation, terminal ones included (a
    done seat's mask is the one the env gives after the step: the same vehicle's at the time
    limit, where seats are kept and the target bootstraps)."""

    def __init__(self, venv) -> None:
        super().__init__(venv, int(venv.action_space.n))

    def extra(self) -> np.ndarray:
        return self.venv.action_masks()


def masks_in(obs: np.ndarray, n_actions: int) -> np.ndarray:
    """The action masks carried at the end of observations from :class:`MaskInObservation`."""
    return np.asarray(obs)[..., -n_actions:] > 0.5


VEC_ENVS = ("seats", "supersuit")
LEARNER_TRANSFORMS = (None, "centering")  # a reward's learner-side part (rewards.learner_side)


def check_vec_env(vec_env: str, algo: str, reward, reads_state: bool) -> None:
    """ValueError where ``vec_env`` cannot carry what ``algo`` and ``reward`` read."""
    if vec_env not in VEC_ENVS:
        raise ValueError(f"unknown vec_env {vec_env!r}: allowed are {VEC_ENVS}")
    if vec_env == "supersuit":
        import importlib.util

        if importlib.util.find_spec("supersuit") is None:
            raise ValueError("--vec-env supersuit needs SuperSuit, an extra: pip install "
                             "'sb3-diffrew[supersuit]' (or pip install -e '.[supersuit]' in a clone)")
    if vec_env == "supersuit" and reads_state:
        raise ValueError(f"--vec-env supersuit carries no global state, which {algo} reads "
                         "(its mixer or critic): use ippo or madqn, or --vec-env seats")
    if vec_env == "supersuit" and learner_side(reward)[1] is not None:
        raise ValueError(f"--vec-env supersuit cannot apply {reward.upper()}'s learner-side "
                         f"{learner_side(reward)[1]} over all copies (the seat VecEnv's team_rewards()): "
                         f"use --vec-env seats for {reward.upper()}")


def build_vec_stack(env_config, reward, reward_config, *, reads_state: bool, observation_extra: str | None,
                    normalize_reward: bool = False, gamma: float = 0.99, n_envs: int = 1,
                    n_seats: int = SeatConfig.n_seats,
                    env_in_learner: bool = False, reward_state: dict | None = None, training: bool = True,
                    vec_env: str = "seats", decision_interval: int = SeatConfig.decision_interval,
                    seat_order: str = SeatConfig.seat_order, horizon: str = SeatConfig.horizon,
                    algo: str = "") -> Any:
    """The stack (module docstring). ``reads_state``: the seats also compute the global state;
    ``observation_extra``: what is appended to each seat's observation (``OBSERVATION_EXTRAS``);
    ``normalize_reward`` (training only): rewards over the running std of the return."""
    check_vec_env(vec_env, algo, reward, reads_state)
    if observation_extra not in OBSERVATION_EXTRAS:
        raise ValueError(f"observation_extra={observation_extra!r}: allowed are {OBSERVATION_EXTRAS}")
    env_reward, transform = learner_side(reward)
    if transform not in LEARNER_TRANSFORMS:
        raise ValueError(f"reward {reward!r} asks for the learner-side transform {transform!r}: "
                         f"allowed are {LEARNER_TRANSFORMS}")
    if vec_env == "supersuit":
        if decision_interval != 1 or seat_order != "stable":
            raise ValueError("--decision-interval and --seat-order apply to the seat VecEnv, not SuperSuit's")
        from .supersuit import make_supersuit_vec_env

        venv: VecEnv = make_supersuit_vec_env(env_config, reward, reward_config, n_envs)
    else:
        from .vec_env import make_vec_env

        venv = make_vec_env(env_config, env_reward, reward_config, n_envs,
                            with_state=reads_state, n_seats=n_seats, env_in_learner=env_in_learner,
                            decision_interval=decision_interval, seat_order=seat_order, horizon=horizon)
    if transform == "centering":
        from .centering import VecRewardCentering

        venv = VecRewardCentering(venv, reward_config, training=training)
        if reward_state:
            venv.set_reward_state(reward_state)
    if observation_extra == "state":
        venv = StateAugmentedVecEnv(venv)
    elif observation_extra == "mask":
        venv = MaskInObservation(venv)
    if normalize_reward and training:
        # On top: SB3's off-policy algorithms store the observations of a VecNormalize they
        # find in the stack (get_original_obs), which must be the ones the policy reads.
        from .centering import VecReturnScaling

        venv = VecReturnScaling(venv, gamma=gamma)
    return venv
