"""Stepping a VecEnv's copies group by group, so the learner acts for one group while the
other steps: neither the workers nor the learner wait for the slowest copy.

An algorithm hands :meth:`GroupStepper.decide` a function ``act(rows, obs, masks) -> actions``
for the rows of one group; the stepper waits for the group's copies, calls it, sends the
actions, and goes on to the next group. ``env.step_wait()`` then returns the whole step
through every wrapper, as if ``step_async`` had sent it. Only the seat VecEnv can step part
of its copies (``SeatVecEnv.copy_groups``), and only through wrappers that either leave the
observations and masks as they are (a class flag ``keeps_observations``) or can give a group's
observations as they will return them (a method ``group_observations(rows, obs)``: the central
critic's appended global state).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

Act = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def pipeline_groups(env: VecEnv) -> list[list[int]] | None:
    """The copy groups for a pipelined rollout, or None where ``env`` cannot pipeline: its
    base must step part of its copies, with two groups or more, and every wrapper above it
    must leave the observations and masks as they are (``keeps_observations``)."""
    layer = env
    while isinstance(layer, VecEnvWrapper):
        if not (_keeps_observations(layer) or _views_groups(layer)):
            return None
        layer = layer.venv
    groups = layer.copy_groups() if hasattr(layer, "copy_groups") else []
    return groups if len(groups) > 1 else None


def _keeps_observations(layer: VecEnvWrapper) -> bool:
    # The class's own flag: SB3's VecEnvWrapper forwards unknown attributes to the env below.
    return bool(getattr(type(layer), "keeps_observations", False))


def _views_groups(layer: VecEnvWrapper) -> bool:
    return callable(getattr(type(layer), "group_observations", None))


def _group_views(env: VecEnv) -> list[VecEnvWrapper]:
    """The wrappers that change a group's observations, the one nearest the base first."""
    views: list[VecEnvWrapper] = []
    layer = env
    while isinstance(layer, VecEnvWrapper):
        if not _keeps_observations(layer) and _views_groups(layer):
            views.insert(0, layer)
        layer = layer.venv
    return views


class GroupStepper:
    """Group-by-group decisions on ``env`` (module docstring); build it with :meth:`of`."""

    def __init__(self, env: VecEnv, groups: list[list[int]]) -> None:
        self.env, self.groups = env, groups
        self._base = env.unwrapped
        self.rows = [self._base.seat_rows(copies) for copies in groups]
        self.num_envs = self._base.num_envs
        self._views = _group_views(env)

    @classmethod
    def of(cls, env: VecEnv) -> GroupStepper | None:
        groups = pipeline_groups(env)
        return None if groups is None else cls(env, groups)

    def decide(self, act: Act, last_obs: np.ndarray | None = None) -> None:
        """One decision for every row, group by group. ``last_obs``: the observations of the
        rollout's first decision (after a reset nothing is in flight); None afterwards, when
        each group's observations come back from its step in flight."""
        for copies, rows in zip(self.groups, self.rows):
            if last_obs is not None:
                obs, masks = last_obs[rows], self._base.action_masks()[rows]
            else:
                obs, masks = self._base.receive_copies(copies)
                for view in self._views:  # as the wrappers' step_wait will return them
                    obs = view.group_observations(rows, obs)
            self._base.send_copies(copies, act(rows, obs, masks))
