"""GR, CR and DR team rewards, chosen by name from a registry, passed as a callable, or named
by its import path (``"my_pkg.my_module:my_reward"``, what ``train.py --reward`` and
``config.yaml`` hold for a user's reward).

>>> from sb3_diffrew.rewards import make_reward_env
>>> env = make_reward_env(highway_v0.parallel_env(), "dr")
>>> env = make_reward_env(highway_v0.parallel_env(), "examples.my_reward:speed_and_arrival")

A user's reward is ``fn(step_record, reward_config) -> float | dict[str, float]`` (a dict:
components that add up to the team reward, logged as ``reward_<name>``); ``step_record`` is
the env's documented record of the step (``envs/highway_v0.py``), ``reward_config`` the run's
``RewardConfig`` (its ``extra`` dict holds the user's own parameters: ``--set
reward.extra={w: 2}``).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from pathlib import Path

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


def is_import_path(reward) -> bool:
    return isinstance(reward, str) and ":" in reward


def import_reward(path: str) -> Callable:
    """The function at ``"module.path:function"``; ValueError naming what failed."""
    module_name, _, attr = path.partition(":")
    if not module_name or not attr.isidentifier():
        raise ValueError(f"reward {path!r} is not an import path: write module.path:function")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # noqa: BLE001 - any failure of the user's module is theirs to see
        raise ValueError(f"reward {path!r}: cannot import {module_name} ({type(err).__name__}: {err}); "
                         "it must be importable from where the command runs (PYTHONPATH)") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise ValueError(f"reward {path!r}: {module_name} has no function {attr}")
    return fn


def _is_run_or_sweep_folder(folder: Path) -> bool:
    return (folder / "config.yaml").is_file() or (folder / "sweep.yaml").is_file()


def check_reward_origin(reward, untrusted: Path, what: str = "reward") -> None:
    """Refuse a reward import path read from a file under ``untrusted`` (a run or sweep folder)
    whose module, or a package on its way, would be found inside ``untrusted`` or inside any
    run or sweep folder: importing it would run code that came with the folder. Looked up on
    ``sys.path`` without importing anything. ``what`` names the setting (a scenario's
    ``module:id`` is checked the same way)."""
    if not is_import_path(reward):
        return
    untrusted = Path(untrusted).resolve()
    parts = reward.partition(":")[0].split(".")
    for entry in [Path(p or ".") for p in sys.path]:
        prefix = entry
        for part in parts:
            prefix = prefix / part
            for candidate in (prefix, prefix.with_suffix(".py")):
                if not candidate.exists():
                    continue
                where = candidate.resolve()
                inside = where == untrusted or untrusted in where.parents
                folder = where if where.is_dir() else where.parent
                if inside or any(_is_run_or_sweep_folder(f) for f in (folder, *folder.parents)):
                    raise ValueError(
                        f"{what} {reward!r} (read from {untrusted}) would be imported from {where}, inside a "
                        "run or sweep folder: code that comes with a folder is never run. Move the module "
                        f"into your own package (outside run and sweep folders) and point the {what} there")


def check_reward(reward) -> None:
    """A reward name or import path that :func:`make_reward_env` can build; ValueError if not."""
    if callable(reward):
        return
    if is_import_path(reward):
        import_reward(reward)
    elif str(reward).lower() not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}: known rewards are {sorted(REWARDS)}, "
                         "or a function of yours as module.path:function")


def reward_label(reward: str) -> str:
    """A reward as it appears in folder names: its name, or a user function's name."""
    return reward.partition(":")[2] if is_import_path(reward) else reward


def learner_side(reward) -> tuple[str | Callable, str | None]:
    """(what the env copies compute, the learner-side transform's name or None) for ``reward``
    under a learner: a built-in reward may move part of itself to the learner side
    (``TeamRewardWrapper.learner_side``; CR's centering over all copies)."""
    if isinstance(reward, str) and not is_import_path(reward) and reward.lower() in REWARDS:
        side = REWARDS[reward.lower()].learner_side
        if side is not None:
            return side
    return reward, None


def make_reward_env(env, reward: str | Callable = "dr", config: RewardConfig | None = None):
    """Wrap a highway env with the reward named ``reward`` (``gr``, ``cr``, ``dr``), with a
    callable ``fn(step_record, reward_config) -> float | dict`` of the user's, or with the one
    at the import path ``"module.path:function"``."""
    if callable(reward):
        return CallableReward(env, reward, config)
    if is_import_path(reward):
        return CallableReward(env, import_reward(reward), config, name=reward)
    check_reward(reward)
    return REWARDS[str(reward).lower()](env, config)


__all__ = [
    "REWARDS", "CallableReward", "CenteredReward", "DifferentiatedReward", "GeneralReward",
    "check_reward", "check_reward_origin", "import_reward", "is_import_path", "learner_side", "reward_label",
    "RewardCentering", "RewardConfig", "TeamRewardWrapper", "lateral_distance",
    "make_reward_env", "position_reward", "potential", "potential_gradient",
]
