"""Scenario profiles: named sets of HighwayConfig values over the dataclass defaults.

``paper`` (the default) is the paper's text where it is explicit (Table 1) and the authors'
code where the paper is silent (those defaults live in ``HighwayConfig`` itself: departure
speed 5 m/s, the 1 m lane-change gap mask). ``authors`` is the scenario their released code
(leoPub/diff_rew on Flow) ran, item by item from ``authors-code-vs-paper.md``.
Rewards and algorithm settings of each profile: ``sb3_diffrew.profiles``.
"""

from __future__ import annotations

from typing import Any

from .config import HighwayConfig

ENV_PROFILES: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {
        "road_speed": 23.0,              # their network's lane speed; v still normalised by 25
        "depart_speed": 5.0,
        "inflow": "periodic",            # Flow's vehs_per_hour: equal spacing
        "flow_per_lane": 340.0,          # 1000 veh/h x unnormalised route weights 1.36 / 4 lanes
        "objective_probs": (0.33 / 1.36, 0.7 / 1.36, 0.33 / 1.36),  # route weights .33/.7/.33
        "car_following": "idm",          # Flow's SumoCarFollowingParams defaults
        "exits": "all_lanes",            # every lane feeds every exit
        "hdv_lc_mode": 1,                # 'only_strategic_aggressive'
        "cav_speed_mode": 25,            # SUMO's safe speed kept
        "cav_lc_mode": 1,
        "collision_action": "teleport",  # SUMO's default; collisions are not penalised
        "lane_change_min_gap": 1.0,
        "warmup_steps": 0,
        "warmup_min_cavs": 2,            # their bypass(): run until 2 RL vehicles are on the road
        "restart_every": 2000,
        "jam_removal_cavs": 15,          # remove vehicles under 1 m/s when > 15 RL vehicles
        "jam_removal_speed": 1.0,
        "n_slots": 25,
    },
}
PROFILE_NAMES = tuple(ENV_PROFILES)


def check_profile(name: str) -> None:
    if name not in ENV_PROFILES:
        raise ValueError(f"profile {name!r} is unknown: allowed are {PROFILE_NAMES}")


def profile_env(name: str, **overrides: Any) -> HighwayConfig:
    """The scenario of profile ``name``, with ``overrides`` (HighwayConfig fields) on top."""
    check_profile(name)
    return HighwayConfig.from_dict({**ENV_PROFILES[name], **overrides})
