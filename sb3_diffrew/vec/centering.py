"""Learner-side reward transforms, as VecEnv wrappers with their state saved beside the model.

``VecRewardCentering``: CR's reward centering in the learner process (like SB3's VecNormalize).

The env copies compute GR; this wrapper subtracts ONE estimate r_bar of the average reward
(Naik et al. 2024), updated from every copy's team reward in turn, so ``n_envs`` copies share
one centering instead of keeping several. Its state (``r_bar``, updates) is saved beside each
checkpoint (the checkpoint's ``.json``) and loaded on resume and at evaluation, where it is
frozen (``training=False``). Each finished episode's summary gets the ``centering`` component
and the centered team return, as the env-side ``CenteredReward`` gives a single env.
"""

from __future__ import annotations

import math

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

from ..common.layout import SeatLayout
from ..rewards import RewardCentering, RewardConfig


class VecRewardCentering(VecEnvWrapper):
    """``venv`` must compute GR and offer ``team_rewards()`` (the highway VecEnv does)."""

    keeps_observations = True  # rewards only: MAPPO may pipeline its rollouts through it

    def __init__(self, venv, config: RewardConfig | None = None, training: bool = True) -> None:
        super().__init__(venv)
        c = config or RewardConfig()
        self.centering = RewardCentering(c.cr_mode, c.cr_beta, c.cr_offset, c.cr_initial, c.cr_window)
        self.training = training
        self._layout = SeatLayout.of(venv)  # private: SB3's attribute lookup refuses shadowed names
        self._episode_offset = np.zeros(self._layout.n_copies)

    def reset(self) -> np.ndarray:
        self._episode_offset[:] = 0.0
        return np.asarray(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        team, acted = self.venv.team_rewards()
        ends = self.venv.episode_ends()
        infos = list(infos)  # ours to hand on; the list and dicts below stay as they came
        layout = self._layout
        # Every copy's step is centered with the estimate of the step before any episode that
        # ended in it moves the estimate: one vector step, one r_bar, whatever the copies.
        for c, reward in enumerate(team):
            if not math.isnan(reward):
                centered = self.centering(reward, c) if self.training else reward - self.centering.r_bar
                rows = layout.rows(c)
                rewards[rows] = np.where(acted[rows], centered, rewards[rows])
                self._episode_offset[c] += centered - reward
        for c in np.flatnonzero(ends).tolist():
            if self.training:
                self.centering.end_episode(c)
            first = layout.first_row(c)
            summary = infos[first].get("episode_metrics")
            if summary is not None:  # a new summary with the centering: never the env's, mutated
                infos[first] = {**infos[first], "episode_metrics": {
                    **summary, "team_return": summary["team_return"] + self._episode_offset[c],
                    "components": {**summary["components"], "centering": float(self._episode_offset[c])},
                    "reward_state": self.get_reward_state()}}
            self._episode_offset[c] = 0.0
        return obs, rewards, dones, infos

    def get_reward_state(self) -> dict[str, float]:
        return self.centering.state_dict()

    def set_reward_state(self, state: dict[str, float]) -> None:
        self.centering.load_state_dict(state)


class VecReturnScaling(VecNormalize):
    """Rewards divided by the running standard deviation of the discounted return (SB3 2.9's
    ``VecNormalize`` with ``norm_obs=False``, clipped to +-10), so the critic regresses
    returns of order 1 instead of ~10^4 (the paper is silent; MAPPO implementations normalise
    values). Its running statistics are saved as JSON beside each checkpoint (SB3's own
    ``save`` would pickle the wrapper) and restored on resume; evaluation does not need it."""

    keeps_observations = True  # rewards only: MAPPO may pipeline its rollouts through it

    def __init__(self, venv, gamma: float) -> None:
        super().__init__(venv, norm_obs=False, norm_reward=True, gamma=gamma)

    def step_wait(self):
        """VecNormalize 2.9's ``step_wait`` without its observation part: with ``norm_obs=False``
        that part only deep-copied the observations and every terminal observation, ~50 us a
        step in the learner. The same statistics and rewards (tested)."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self.old_obs, self.old_reward = obs, rewards
        if self.training:
            self._update_reward(rewards)
        rewards = self.normalize_reward(rewards)
        self.returns[dones] = 0
        return obs, rewards, dones, infos

    def get_reward_state(self) -> dict[str, float]:
        rms = self.ret_rms
        return {"mean": float(rms.mean), "var": float(rms.var), "count": float(rms.count)}

    def set_reward_state(self, state: dict[str, float]) -> None:
        # the return's running statistics are scalars (shape ()): as VecNormalize's own
        self.ret_rms.mean = np.asarray(state["mean"], dtype=np.float64)
        self.ret_rms.var = np.asarray(state["var"], dtype=np.float64)
        self.ret_rms.count = float(state["count"])
