"""A run's setting: what its resolved configuration changes from its profile's defaults.

Two runs of one cell (algorithm, reward, penetration) are one experiment only if they share a
setting, so the report keys its cells by it and the evaluation tables name it: ``paper`` for
a run of the profile's defaults, ``paper + decision_interval=5, env.cav_speed_mode=25, ...``
for the main job's recipe. The budget (``episodes``) is part of it; the seed, where a run's
copies run and how often it is checkpointed or filmed are not (they do not change what a cell
means).
"""

from __future__ import annotations

from typing import Any

from envs.registry import scenario

from .algos import default_hyperparams, profile_hyperparams
from .profiles import RUN_PROFILES, profile_settings
from .rewards import RewardConfig
from .run import RunConfig

# RunConfig fields that change what is learned or how `best` is picked (compared with defaults)
RUN_FIELDS = ("env_id", "episodes", "n_seats", "horizon", "best_collision_bound", "seat_order",
              "decision_interval", "vec_env", "eval_every", "eval_episodes")
NOT_SETTINGS = {"penetration", "sumo_seed", "render_mode", "backend"}  # the cell's key, or execution


def profile_defaults(cfg: RunConfig) -> dict[str, Any]:
    """The flat ``name: value`` of what a run of ``cfg``'s algorithm, reward, profile and
    penetration resolves to with no other flag."""
    env_p, reward_p = profile_settings(cfg.profile, cfg.env_id)
    hp_p = profile_hyperparams(cfg.algo, cfg.profile)
    penetration = cfg.env.get("penetration", 0.5)
    env = scenario(cfg.env_id).config_type.from_dict({**env_p, "penetration": penetration})
    from .vec.seats import default_n_seats

    run = RunConfig()
    values: dict[str, Any] = {f"env.{k}": v for k, v in env.to_dict().items()}
    values |= {f"reward.{k}": v for k, v in RewardConfig.from_dict(reward_p).to_dict().items()}
    values |= {k: v for k, v in {**default_hyperparams(cfg.algo), **hp_p}.items()}
    values |= {k: getattr(run, k) for k in RUN_FIELDS}
    values["n_seats"] = RUN_PROFILES[cfg.profile].get("n_seats") or default_n_seats(env)
    values["horizon"] = "vehicle" if cfg.vec_env == "supersuit" else "team"
    return values


def resolved_values(cfg: RunConfig) -> dict[str, Any]:
    values: dict[str, Any] = {f"env.{k}": v for k, v in cfg.env.items()}
    values |= {f"reward.{k}": v for k, v in cfg.reward_config.items()}
    values |= dict(cfg.hyperparams)
    values |= {k: getattr(cfg, k) for k in RUN_FIELDS}
    return values


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    return a == b


def departures(cfg: RunConfig) -> dict[str, Any]:
    """What ``cfg`` sets differently from its profile's defaults (sorted by name)."""
    defaults, values = profile_defaults(cfg), resolved_values(cfg)
    out = {}
    for name in sorted(values):
        if name.split(".", 1)[-1] in NOT_SETTINGS:
            continue
        if name not in defaults or not _same(values[name], defaults[name]):
            out[name] = values[name]
    return out


def setting_label(cfg: RunConfig) -> str:
    """``<profile>`` or ``<profile> + name=value, ...`` (module docstring)."""
    changed = departures(cfg)
    if not changed:
        return cfg.profile
    return f"{cfg.profile} + " + ", ".join(f"{k}={_text(v)}" for k, v in changed.items())


def setting_id(label: str) -> str:
    """A setting's short name, for folders and table cells: its profile, and a digest of what
    it changes (``paper+1a2b3c4d``)."""
    import hashlib

    profile, _, changes = label.partition(" + ")
    return profile if not changes else f"{profile}+{hashlib.sha1(changes.encode()).hexdigest()[:8]}"


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_text(v) for v in value) + "]"
    return str(value)
