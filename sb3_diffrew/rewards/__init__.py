"""GR, CR and DR team rewards, chosen by name from a registry or passed as a callable.

>>> from sb3_diffrew.rewards import make_reward_env
>>> env = make_reward_env(highway_v0.parallel_env(), "dr")
"""

from __future__ import annotations

from collections.abc import Callable

from .config import RewardConfig
from .potential import lateral_distance, position_reward, potential, potential_gradient
from .wrappers import (
    CallableReward,
    CenteredReward,
    DifferentiatedReward,
    GeneralReward,
    RewardCentering,
    TeamRewardWrapper,
)

REWARDS: dict[str, type[TeamRewardWrapper]] = {
    "gr": GeneralReward,
    "cr": CenteredReward,
    "dr": DifferentiatedReward,
}


def make_reward_env(env, reward: str | Callable = "dr", config: RewardConfig | None = None):
    """Wrap a highway env with the reward named ``reward`` (``gr``, ``cr``, ``dr``), or with
    a callable ``fn(step_record, reward_config) -> float | dict`` of the user's."""
    if callable(reward):
        return CallableReward(env, reward, config)
    key = str(reward).lower()
    if key not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}: known rewards are {sorted(REWARDS)} "
                         "or a callable(step_record, reward_config)")
    return REWARDS[key](env, config)


__all__ = [
    "REWARDS", "CallableReward", "CenteredReward", "DifferentiatedReward", "GeneralReward",
    "RewardCentering", "RewardConfig", "TeamRewardWrapper", "lateral_distance",
    "make_reward_env", "position_reward", "potential", "potential_gradient",
]
