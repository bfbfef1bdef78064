"""Where every default of the ``paper`` profile comes from, one entry per setting.

Keys: ``env.<HighwayConfig field>``, ``reward.<RewardConfig field>``, ``run.<RunConfig field>``
and, in each algorithm's registry entry (``sb3_diffrew.algos.hyperparam_sources``),
``<algo>.<hyperparameter>``. Sources: ``paper`` (its text: Tables 1-2, Eq. 1-29),
``authors`` (their released code, where the paper is silent), ``measured`` (our choice, with
its measurement in docs/learning.md or docs/vector-layer.md), ``ours`` (a choice the paper and
their code leave open, not measured), ``library`` (SUMO's, SB3's or EPyMARL's default),
``beyond`` (an option the paper does not have; its default is the paper's behaviour) and
``tooling`` (how a run is executed or shown: it does not change what is learned).
Every entry but ``paper`` and ``tooling`` is a row of docs/profiles.md (tested).
"""

from __future__ import annotations

SOURCE_KINDS = ("paper", "authors", "measured", "ours", "library", "beyond", "tooling")

_ENV = {
    "n_lanes": "paper", "road_length": "paper", "speed_limit": "paper", "flow_per_lane": "paper",
    "inflow": "paper", "objective_probs": "paper", "depart_speed": "authors", "road_speed": "paper",
    "penetration": "paper", "step_length": "paper", "episode_steps": "paper", "warmup_steps": "ours",
    "n_slots": "authors", "max_neighbours": "ours", "obs_range": "paper", "d_max": "paper",
    "acc_step": "authors", "lane_change_min_gap": "authors", "mask_unsafe_lane_changes": "authors",
    "lane_change_entry_guard": "beyond", "lane_change_yield": "beyond", "cav_control": "tooling",
    "sumo_task": "tooling", "sumo_safety": "ours", "cav_speed_mode": "ours", "cav_lc_mode": "ours",
    "hdv_lc_mode": "library", "car_following": "library", "exits": "paper", "collision_action": "paper",
    "stall_time": "ours", "jam_removal_cavs": "ours", "jam_removal_speed": "authors",
    "warmup_min_cavs": "ours", "restart_every": "ours", "full_penetration_half_agents": "beyond",
    "cav_length": "library", "obs_noise_position": "beyond", "obs_noise_speed": "beyond",
    "hdv_sigma": "library", "hdv_tau": "library", "hdv_lc_assertive": "library", "backend": "tooling",
    "render_mode": "tooling", "sumo_seed": "tooling",
}
_REWARD = {
    "gr_w_speed": "authors", "gr_w_intention": "authors", "gr_w_collision": "authors",
    "gr_w_lane_change": "authors", "gr_lane_change_window": "authors", "cr_mode": "paper",
    "cr_window": "ours", "cr_beta": "ours", "cr_offset": "beyond", "cr_initial": "ours",
    "dr_omega": "paper", "dr_sigma": "paper", "dr_zeta": "paper", "dr_road_length": "paper",
    "dr_arrival": "paper", "dr_arrival_mode": "ours", "dr_arrival_lane": "beyond",
    "dr_arrival_zone": "authors", "dr_arrival_min_speed": "authors", "dr_keep_speed": "authors",
    "dr_keep_speed_on": "authors", "dr_flow": "paper", "dr_flow_norm": "paper", "dr_norm": "paper",
    "dr_safety": "paper", "dr_headway": "authors", "lane_change_cost": "beyond",
    "lane_change_cost_on": "beyond", "dr_team": "paper", "extra": "tooling",
}
_RUN = {
    "config_version": "tooling", "algo": "tooling", "reward": "tooling", "profile": "tooling",
    "env_id": "paper", "seed": "tooling",
    "episodes": "ours", "n_envs": "tooling", "n_seats": "measured", "device": "tooling",
    "checkpoint_every": "tooling", "eval_every": "measured", "eval_episodes": "measured",
    "horizon": "paper", "best_collision_bound": "measured", "seat_order": "beyond",
    "decision_interval": "paper", "video_every": "tooling", "vec_env": "tooling",
}
SOURCES: dict[str, str] = {
    **{f"env.{k}": v for k, v in _ENV.items()},
    **{f"reward.{k}": v for k, v in _REWARD.items()},
    **{f"run.{k}": v for k, v in _RUN.items()},
}


def documented_name(key: str) -> str:
    """How a key is written in docs/profiles.md: ``env.<field>``, ``reward.<field>``, a run
    setting as its flag (``--n-seats``), a hyperparameter by its name in backticks."""
    group, name = key.split(".", 1)
    if group in ("env", "reward"):
        return key
    if group == "run":
        return "--" + name.replace("_", "-")
    return f"`{name}`"
