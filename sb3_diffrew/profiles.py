"""Settings profiles for a whole run: scenario (``envs.highway.profiles``), reward and
algorithm defaults. A profile sits between the dataclass defaults and what the user gives
(explicit flags, ``--set``): defaults < profile < user.

- ``paper`` (default): the paper's text where it is explicit (Table 1, Table 2, Eq. 18-25);
  where it is silent, the authors' code (departure speed 5 m/s, the r_a keep-speed threshold
  of 18 m/s on the post-step speed, the 1 m lane-change gap mask). The arrival reward is paid
  once per CAV at a target-lane exit (the paper's "Reward for arrival 30"; flagged, since the
  authors' code pays it per step in a zone).
- ``authors``: what their released code ran, for comparisons with Tables 3-5 (which came
  from that code): the scenario of ``envs.highway.profiles``, DR with sum-aggregated flow
  over 30 m/s, terms divided by n + 1, a headway safety term instead of collisions, the
  per-step zone arrival reward, and their QMIX settings with the local-Q L1 term.

What looks like a bug in their code is an option too, off in both profiles: QMIX
``zero_state`` and ``mix_empty_seats``, HighwayConfig ``full_penetration_half_agents``, and
seats ``--seat-order position`` (re-sorted by position every step).
"""

from __future__ import annotations

from typing import Any

from envs.highway.profiles import ENV_PROFILES, PROFILE_NAMES, check_profile, profile_env
from envs.registry import DEFAULT_ENV_ID, scenario

REWARD_PROFILES: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {
        "dr_flow": "sum", "dr_flow_norm": 30.0,
        "dr_norm": "n+1",
        "dr_keep_speed": 18.0, "dr_keep_speed_on": "post",
        "dr_safety": "headway", "dr_headway": 10.0,
        "dr_arrival_mode": "zone", "dr_arrival_zone": 30.0, "dr_arrival_min_speed": 5.0,
        "dr_arrival_lane": "pre",
    },
}

# Hyperparameters a profile sets are in each algorithm's registry entry (``profiles``): the
# authors' QMIX settings; MAPPO and MADQN are not in their repository, so Table 2 stays.

# Run settings: their 25 slots were all agents (and all in the mixer): 25 seats. At their
# density 8 seats leave CAVs unseated at p = 1.0 (benchmarks/seat_capacity.py).
RUN_PROFILES: dict[str, dict[str, Any]] = {"paper": {}, "authors": {"n_seats": 25}}

__all__ = ["PROFILE_NAMES", "ENV_PROFILES", "check_profile", "profile_env", "profile_settings"]


def profile_settings(name: str, env_id: str = DEFAULT_ENV_ID) -> tuple[dict[str, Any], dict[str, Any]]:
    """(env fields, reward fields) that profile ``name`` sets on scenario ``env_id`` (its
    hyperparameters: ``sb3_diffrew.algos.profile_hyperparams``)."""
    check_profile(name)
    entry = scenario(env_id)
    if name not in entry.profiles:
        raise ValueError(f"profile {name!r} is not defined for env {env_id!r}: allowed are "
                         f"{tuple(entry.profiles)}")
    return dict(entry.profiles[name]), dict(REWARD_PROFILES[name])
