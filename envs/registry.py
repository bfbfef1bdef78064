"""The env seam: a scenario id (a run's ``env_id``) names the scenario's config type, its env
factory and the sizes a learner is built with, so the learning side asks the scenario and
never imports a road.

A scenario is one :class:`Scenario` passed to :func:`register`, from a module listed in
:data:`MODULES` (imported the first time the registry is asked) or from a user's own module
before training (``--env-module``). Its env is a :class:`SlotEnv`: fixed slots, each holding at
most one agent at a time, stepped by slot, with a step record the rewards and metrics consume
(``envs/highway_v0.py`` documents the highway's). Its config type is a frozen dataclass with
``from_dict``/``to_dict``/``replace`` and at least the fields :data:`CONFIG_FIELDS`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, is_dataclass
from typing import Any, Protocol

import numpy as np

# the modules that register the built-in scenarios
MODULES = ("envs.highway_v0", "envs.merge_v0")
DEFAULT_ENV_ID = "highway-v0"
# what the vector layer and the run folder read of any scenario's config
CONFIG_FIELDS = ("n_slots", "episode_steps", "step_length", "penetration", "flow_per_lane", "render_mode")


class SlotEnv(Protocol):
    """What the vector layer needs of an env: slots it can step and read between steps."""

    obs_dim: int
    episode_step: int
    step_record: dict[str, Any]

    def reset(self, seed: int | None = None, options: dict | None = None) -> Any: ...
    def step_slots(self, actions: dict[int, int]) -> Any: ...  # a SlotStep
    def live_slots(self) -> list[int]: ...
    def slot_observation(self, k: int) -> np.ndarray: ...
    def slot_mask(self, k: int) -> np.ndarray: ...
    def slot_position(self, k: int) -> float: ...
    def team_state(self, seat_obs: np.ndarray, occupied: np.ndarray) -> np.ndarray: ...
    def render(self) -> Any: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class Scenario:
    """Everything the toolkit needs to know about one scenario (``--env ID``)."""

    id: str
    """The ``--env`` id, the run folders' ``env_id``."""
    config_type: Any
    """The scenario's config dataclass (``config.yaml``'s ``env`` section), with ``from_dict``."""
    make_env: Callable[[Any], SlotEnv]
    """``config`` -> a new env (SUMO starts at its first reset)."""
    parallel_env: Callable[[Any], Any]
    """``config`` -> the PettingZoo ParallelEnv (the SuperSuit path wraps it)."""
    profiles: Mapping[str, Mapping[str, Any]]
    """Profile name -> the config values it sets over the dataclass defaults."""
    n_actions: int
    """Actions per agent (``Discrete(n_actions)``)."""
    keep_action: int
    """The action of an agent without a seat, and an empty seat's only legal one."""
    repeat_action: Callable[[int], int]
    """A decision's action in its later simulation steps (``decision_interval`` > 1)."""
    obs_dim: Callable[[Any], int]
    """``config`` -> an agent's observation size."""
    state_dim: Callable[[Any, int], int]
    """``(config, n_seats)`` -> the size of ``SlotEnv.team_state`` (a central critic's input)."""
    fixed_agents: Callable[[Any], Any] | None = None
    """A reward-wrapped ParallelEnv -> every slot an agent at every step (SuperSuit's needs)."""

    def __post_init__(self) -> None:
        if not is_dataclass(self.config_type):
            raise TypeError(f"scenario {self.id!r}: config_type must be a dataclass")
        missing = set(CONFIG_FIELDS) - {f.name for f in fields(self.config_type)}
        if missing:
            raise TypeError(f"scenario {self.id!r}: its config lacks {sorted(missing)}")
        if not 0 <= self.keep_action < self.n_actions:
            raise ValueError(f"scenario {self.id!r}: keep_action {self.keep_action} is not an action")

    def config(self, profile: str = "paper", **values: Any) -> Any:
        """The validated config of ``profile`` with ``values`` (config fields) on top."""
        check_profile(self, profile)
        return self.config_type.from_dict({**self.profiles[profile], **values})

    def keep_mask(self) -> np.ndarray:
        """An action mask with only ``keep_action`` legal."""
        return np.eye(self.n_actions, dtype=bool)[self.keep_action]


_REGISTRY: dict[str, Scenario] = {}
_loaded = False


def register(scenario: Scenario) -> Scenario:
    """Add a scenario under its id (a second registration of an id replaces the first)."""
    _REGISTRY[scenario.id] = scenario
    return scenario


def _load() -> None:
    global _loaded
    if not _loaded:
        _loaded = True
        for module in MODULES:
            importlib.import_module(module)


def env_ids() -> tuple[str, ...]:
    _load()
    return tuple(_REGISTRY)


def check_env_id(env_id: str) -> None:
    """A registered id, or ``package.module:id`` whose module registers ``id`` when imported
    (a user's scenario: every process, env workers included, resolves it the same way)."""
    if not isinstance(env_id, str):
        raise ValueError(f"env {env_id!r} is not an id: allowed are {env_ids()} or 'package.module:id'")
    if env_id in env_ids():
        return
    module, sep, _ = env_id.partition(":")
    if sep and module:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ValueError(f"env {env_id!r}: its module {module!r} does not import ({err})") from err
        if env_id in _REGISTRY:
            return
        raise ValueError(f"env {env_id!r}: importing {module!r} registered no scenario of that id "
                         f"(register(Scenario(id={env_id!r}, ...)))")
    raise ValueError(f"env {env_id!r} is unknown: allowed are {env_ids()}, or 'package.module:id' for a "
                     "scenario that module registers (envs.registry)")


def scenario(env_id: str = DEFAULT_ENV_ID) -> Scenario:
    check_env_id(env_id)
    return _REGISTRY[env_id]


def scenario_of(config: Any) -> Scenario:
    """The scenario whose config ``config`` is (its type, most derived first)."""
    _load()
    for cls in type(config).__mro__:
        for entry in _REGISTRY.values():
            if entry.config_type is cls:
                return entry
    raise TypeError(f"{type(config).__name__} is no registered scenario's config: allowed are the "
                    f"configs of {env_ids()}")


def check_profile(entry: Scenario, profile: str) -> None:
    if profile not in entry.profiles:
        raise ValueError(f"profile {profile!r} is unknown for env {entry.id!r}: allowed are "
                         f"{tuple(entry.profiles)}")


__all__ = ["CONFIG_FIELDS", "DEFAULT_ENV_ID", "MODULES", "Scenario", "SlotEnv", "check_env_id",
           "check_profile", "env_ids", "register", "scenario", "scenario_of"]
