"""Your own scenario through the env seam (``envs.registry``): the highway with a clock.

Every CAV's observation gains one feature, the share of the episode gone, so the learner's
sizes differ from the highway's; nothing on the learning side changes to train it::

    python train.py --env examples.my_scenario:highway-clock-v0 --algo ippo --episodes 20
    python evaluate.py latest

A scenario is a config dataclass (here the highway's, as its own type so a config says whose
it is), an env that steps by slot (``envs.registry.SlotEnv``), and one ``register`` call that
says the sizes, the keep action and the profiles. The id ``module:name`` lets every process,
env workers included, import this module to find it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from envs import highway_v0
from envs.highway.config import HighwayConfig
from envs.highway.highway import HighwayEnv
from envs.registry import Scenario, register

ENV_ID = "examples.my_scenario:highway-clock-v0"


@dataclass(frozen=True)
class ClockConfig(HighwayConfig):
    """The highway's fields; its own type names the scenario."""


class ClockHighway(HighwayEnv):
    """The highway; each observation row ends with ``episode_step / episode_steps``."""

    def __init__(self, config: ClockConfig) -> None:
        super().__init__(config)
        self.obs_dim += 1
        self._obs_space = spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        self._zero_obs = np.zeros(self.obs_dim, dtype=np.float32)

    def _observe(self, live: list[int]) -> tuple[np.ndarray, np.ndarray]:
        obs, masks = super()._observe(live)
        clock = np.full((len(live), 1), self.episode_step / self.config.episode_steps, np.float32)
        obs = np.concatenate([obs, clock], axis=1)
        if live:  # what slot_observation reads between steps
            self._last_rows = dict(zip(live, obs, strict=True))
        return obs, masks


HIGHWAY = highway_v0.SCENARIO
register(Scenario(
    id=ENV_ID, config_type=ClockConfig, make_env=ClockHighway, parallel_env=ClockHighway,
    profiles={"paper": HIGHWAY.profiles["paper"]}, n_actions=HIGHWAY.n_actions,
    keep_action=HIGHWAY.keep_action, repeat_action=HIGHWAY.repeat_action,
    obs_dim=lambda config: HIGHWAY.obs_dim(config) + 1, state_dim=HIGHWAY.state_dim))
