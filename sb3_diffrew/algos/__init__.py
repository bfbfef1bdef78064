"""Algorithms: the registry's entries (``registry.py``), each declared by its own module, and
the functions the rest of the toolkit calls with an algorithm's name.

Budgets, schedules and frequencies are given in EPISODES (180 steps of one env copy) or env
steps and converted by each entry for the number of env copies, so ``--n-envs`` (a resource)
never changes what is learned: SB3 counts ``num_timesteps`` in seat-steps (M seats x copies
per vector step) and its rollout length and ``train_freq`` in vector steps.

- ``mappo``: MAPPO (Yu et al.), one shared actor on each seat's observation and a centralised
  critic that also reads the global state; ``ippo``: the same with a decentralised critic
  (BenchMARL's names) (``mappo.py``);
- ``madqn``: DQN with one Q-network shared by all seats (``madqn.py``);
- ``qmix``: QMIX (``qmix/``); ``vdn``: its additive sibling (``vdn.py``, beyond the paper).
"""

from __future__ import annotations

import math
from typing import Any

from ..common.layout import DEFAULT_SEATS
from .registry import DEFAULT_ALGO, RANGES, RMSPROP, AlgoEntry, entry, names, paper_names

__all__ = ["DEFAULT_ALGO", "RANGES", "RMSPROP", "AlgoEntry", "algo_names", "entry", "paper_names",
           "default_hyperparams", "check_hyperparams", "resolved_schedule", "build_model", "family", "spec",
           "make_algo_env",
           "load_model_file", "algo_class", "per_decision", "copies_of", "replay_bytes", "check_memory",
           "check_vec_env", "hyperparam_sources", "profile_hyperparams"]


def algo_names() -> tuple[str, ...]:
    """Every ``--algo`` name."""
    return names()


def __getattr__(name: str):  # ALGO_NAMES as a constant, without importing the modules early
    if name == "ALGO_NAMES":
        return names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def default_hyperparams(algo: str) -> dict[str, Any]:
    return entry(algo).defaults()


def profile_hyperparams(algo: str, profile: str) -> dict[str, Any]:
    """The hyperparameters settings profile ``profile`` sets for ``algo`` (none for ``paper``)."""
    return dict(entry(algo).profiles.get(profile, {}))


def hyperparam_sources() -> dict[str, str]:
    """``<algo>.<hyperparameter>`` -> where its default comes from (``sb3_diffrew.sources``)."""
    return {f"{name}.{k}": v for name in names() for k, v in entry(name).sources.items()}


def replay_bytes(algo: str, hp: dict[str, Any], obs_dim: int, state_dim: int, n_seats: int,
                 decisions: int) -> int:
    """The replay buffer's size in bytes, as it will be allocated (0: no replay buffer)."""
    size = entry(algo).replay_bytes
    return 0 if size is None else size(hp, obs_dim, state_dim, n_seats, decisions)


def check_memory(algo: str, hp: dict[str, Any], obs_dim: int, state_dim: int, n_seats: int,
                 decisions: int) -> None:
    """ValueError, before anything starts, for a replay buffer this machine cannot hold (a
    MADQN ``buffer_size`` of 1e9 asked for 220 GiB and failed late)."""
    import os

    need = replay_bytes(algo, hp, obs_dim, state_dim, n_seats, decisions)
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not a POSIX system: nothing to compare with
        return
    if need > 0.8 * have:
        raise ValueError(f"buffer_size={hp['buffer_size']!r} needs a {need / 2**30:.1f} GiB replay buffer; "
                         f"this machine has {have / 2**30:.1f} GiB of memory: give a smaller buffer_size")


def check_hyperparams(algo: str, hp: dict[str, Any]) -> None:
    """Unknown names, wrong types (by the default's type) and values out of range raise a
    ValueError naming the parameter and what is allowed."""
    e = entry(algo)
    defaults = e.defaults()
    ranges, choices = {**RANGES, **e.ranges}, e.choices
    unknown = set(hp) - set(defaults)
    for name in sorted(unknown & set(e.retired)):
        raise ValueError(e.retired[name])
    if unknown:
        raise ValueError(f"unknown {algo} hyperparameters {sorted(unknown)}; "
                         f"allowed are {sorted(defaults)}")
    for name, value in hp.items():
        default = defaults[name]
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        elif isinstance(default, list):
            ok = isinstance(value, list) and all(isinstance(v, int) and v > 0 for v in value)
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise ValueError(f"{name}={value!r} must be of the type of its default {default!r}")
        if name in choices and value not in choices[name]:
            raise ValueError(f"{name}={value!r} is unknown: allowed are {choices[name]}")
        if name in ranges:
            low, high, inclusive = ranges[name]
            if not ((value >= low if inclusive else value > low) and value <= high):
                bracket = "[" if inclusive else "("
                raise ValueError(f"{name}={value!r} is out of range: allowed is {bracket}{low}, {high}]")


def copies_of(venv, n_seats: int) -> int:
    """Env copies behind a seat VecEnv (SB3's ``num_envs`` counts seats of all copies)."""
    return int(venv.num_envs) // n_seats


def per_decision(hp: dict[str, Any], decision_interval: int) -> dict[str, Any]:
    """``hp`` for an algorithm that decides every ``decision_interval`` simulation steps:
    ``gamma`` is per simulation step (0.1 s, Table 2), so per decision it is gamma^k and the
    horizon in seconds stays the paper's. Kept per decision, 0.98 over 0.5 s decisions is a
    25 s horizon in which a CAV gains by staying on the road under the team reward (it learnt
    to stop: docs/learning.md)."""
    return {**hp, "gamma": hp["gamma"] ** decision_interval} if decision_interval != 1 else hp


def resolved_schedule(algo: str, hp: dict[str, Any], episode_steps: int, n_envs: int,
                      decision_interval: int = 1) -> dict[str, Any]:
    """What the algorithm learns per episode, whatever the number of env copies, and how that
    maps onto SB3's per-vector-step counters for ``n_envs`` copies. ValueError where the copies
    cannot give the schedule exactly (a rollout or an update interval not divisible by them).
    ``episode_steps`` are decisions; ``hp["gamma"]`` is per simulation step.

    The keys without ``per_copy``/``vector`` in their name are the same for any ``n_envs``
    (tested); ``config.yaml`` records the whole dict."""
    schedule = entry(algo).schedule(hp, episode_steps, n_envs)
    if decision_interval != 1:
        schedule["gamma_per_decision"] = per_decision(hp, decision_interval)["gamma"]
    return schedule


def build_model(algo: str, venv, hp: dict[str, Any], episode_steps: int, n_seats: int,
                seed: int, device: str):
    """A new model for ``venv`` with hyperparameters ``hp`` (episode units converted for the
    number of env copies in ``venv``, :func:`resolved_schedule`)."""
    e = entry(algo)
    schedule = e.schedule(hp, episode_steps, copies_of(venv, n_seats))
    return e.build(venv, hp, schedule, episode_steps, n_seats, seed, device)


def spec(algo: str) -> AlgoEntry:
    """``algo``'s registry entry; ValueError naming the allowed names."""
    return entry(algo)


def check_vec_env(vec_env: str, algo: str, reward) -> None:
    """ValueError where ``vec_env`` cannot carry what ``algo`` and ``reward`` read."""
    from ..vec.stack import check_vec_env as check

    check(vec_env, algo, reward, spec(algo).reads_state)


def make_algo_env(algo: str, hp: dict[str, Any], env_config, reward, reward_config,
                  n_envs: int = 1, n_seats: int = DEFAULT_SEATS, env_in_learner: bool = False,
                  reward_state: dict | None = None, training: bool = True, vec_env: str = "seats",
                  decision_interval: int = 1, seat_order: str = "stable", horizon: str = "team"):
    """The VecEnv stack ``algo`` reads, built by the vector layer from its spec
    (:func:`sb3_diffrew.vec.stack.build_vec_stack`). Training, training-time evaluation and
    ``evaluate.py`` all build it here."""
    from ..vec.stack import build_vec_stack

    s = spec(algo)
    return build_vec_stack(env_config, reward, reward_config, reads_state=s.reads_state,
                           observation_extra=s.observation_extra,
                           normalize_reward=bool(hp.get("normalize_reward")), gamma=hp["gamma"],
                           n_envs=n_envs, n_seats=n_seats, env_in_learner=env_in_learner,
                           reward_state=reward_state, training=training, vec_env=vec_env,
                           decision_interval=decision_interval, seat_order=seat_order, horizon=horizon,
                           algo=algo)


def family(algo: str) -> str:
    return spec(algo).family


def load_model_file(algo: str, path, venv, hp: dict[str, Any], episode_steps: int, n_seats: int,
                    seed: int, device: str):
    """The model at ``path`` rebuilt for ``venv``; unpickles nothing. Raises
    :class:`~sb3_diffrew.persistence.UnsafeOrUnreadableModel` for a file it cannot use."""
    from ..persistence import check_metadata, load_model, read_metadata

    meta = read_metadata(path)  # refuses .zip and damaged files before anything is built
    check_metadata(meta, path, family(algo))
    model = build_model(algo, venv, hp, episode_steps, n_seats, seed, device)
    load_model(model, path, meta)
    return model


def algo_class(algo: str):
    return entry(algo).model_class()
