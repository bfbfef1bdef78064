"""Algorithm registry: names -> classes, with the paper's defaults (Table 2) in SB3 units.

Budgets, schedules and frequencies are given in EPISODES (180 steps of one env copy) or env
steps and converted here for the number of env copies, so ``--n-envs`` (a resource) never
changes what is learned: SB3 counts ``num_timesteps`` in seat-steps (M seats x copies per
vector step) and its rollout length and ``train_freq`` in vector steps.

- ``mappo``: MAPPO (Yu et al.), one shared actor on each seat's observation and a centralised
  critic that also reads the global state; ``ippo``: the same with a decentralised critic
  (BenchMARL's names).
- ``madqn``: DQN with one Q-network shared by all seats; ``qmix``: QMIX (``sb3_diffrew.algos.qmix``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch as th

ALGO_NAMES = ("mappo", "ippo", "madqn", "qmix")
PPO_NAMES = ("mappo", "ippo")  # the MAPPO class; the name decides the critic

# foreach: one fused update over all parameter tensors instead of a Python loop over them;
# bitwise the same result on CPU (checked), and less time per gradient step (benchmarks/step_costs.py).
RMSPROP = {"optimizer_class": th.optim.RMSprop,
           "optimizer_kwargs": {"alpha": 0.99, "eps": 1e-5, "foreach": True}}

_PPO: dict[str, Any] = {
        "learning_rate": 3e-4,   # Table 2 (RMSprop)
        "gamma": 0.98,           # Table 2
        # episodes (of all copies together) per update: the rollout is this many episodes'
        # env steps whatever the number of copies (Table 2's "batch size 32 (episodic)" is
        # QMIX's; for PPO, 4 episodes per update measured best: docs/profiles.md)
        "episodes_per_update": 4,
        "batch_size": 256,       # occupied-seat samples per minibatch
        "n_epochs": 5,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.01,
        "ent_coef_decay_episodes": 0,  # 0: constant; N: linearly to 0 over N episodes (beyond the paper)
        "lr_decay_episodes": 0,        # the same for the learning rate (beyond the paper)
        "vf_coef": 0.5,
        "max_grad_norm": 10.0,
        "net_arch": [64, 64],
        # rewards / running std of the return (paper silent; PPO takes off with it within
        # its budget, not without: docs/learning.md); False gives the raw rewards
        "normalize_reward": True,
}

# Table 2: "Exploration Rate Decay 0.998 (linear, episodic)", read as epsilon_k =
# max(final, initial * 0.998^k) after k finished episodes (docs/profiles.md).
EPISODIC_DECAY = 0.998

DEFAULTS: dict[str, dict[str, Any]] = {
    "mappo": dict(_PPO),
    "ippo": dict(_PPO),
    "madqn": {
        "learning_rate": 3e-4,        # Table 2 (RMSprop)
        "gamma": 0.98,                # Table 2
        "buffer_size": 100_000,       # Table 2
        "batch_size": 32,             # Table 2
        "target_update_episodes": 10.0,  # Table 2
        "learning_starts_episodes": 2.0,
        "train_freq_env_steps": 8,    # env steps (of all copies together) per update
        "gradient_steps": 1,
        "epsilon_schedule": "episodic",  # or "linear" over exploration_fraction of the budget
        "epsilon_decay": EPISODIC_DECAY,  # per finished episode (episodic)
        "exploration_initial_eps": 1.0,
        "exploration_final_eps": 0.05,
        "exploration_fraction": 0.5,  # linear: decay over this share of the budget
        "max_grad_norm": 10.0,
        "net_arch": [64, 64],
        # rewards / running std of the return, as PPO's (beyond the paper; False: the raw rewards)
        "normalize_reward": False,
    },
}


# QMIX's keywords that are not hyperparameters of a run.
_NOT_HYPERPARAMS = {"self", "policy", "env", "dims", "policy_kwargs", "tensorboard_log", "verbose",
                    "seed", "device", "update_threads", "_init_setup_model"}


def default_hyperparams(algo: str) -> dict[str, Any]:
    if algo == "qmix":  # its typed, documented keywords are the defaults
        import inspect

        from .qmix import QMIX

        return {name: p.default for name, p in inspect.signature(QMIX.__init__).parameters.items()
                if name not in _NOT_HYPERPARAMS}
    return dict(DEFAULTS[algo])


# (low, high, low inclusive) per hyperparameter name, whatever the algorithm.
RANGES: dict[str, tuple[float, float, bool]] = {
    "learning_rate": (0.0, 1.0, False), "gamma": (0.0, 1.0, False), "gae_lambda": (0.0, 1.0, True),
    "clip_range": (0.0, 10.0, False), "ent_coef": (0.0, 10.0, True), "vf_coef": (0.0, 10.0, True),
    "max_grad_norm": (0.0, 1e9, False), "grad_clip": (0.0, 1e9, False),
    "episodes_per_update": (1, 1000, True), "n_epochs": (1, 1e6, True),
    "batch_size": (2, 1e9, True),  # a one-sample minibatch turns PPO's advantages into NaN
    "buffer_size": (1, 1e9, True), "target_update_episodes": (0.0, 1e9, False),
    "learning_starts_episodes": (0.0, 1e9, True), "train_freq_env_steps": (1, 1e9, True),
    "gradient_steps": (1, 1e9, True), "exploration_initial_eps": (0.0, 1.0, True),
    "exploration_final_eps": (0.0, 1.0, True), "exploration_fraction": (0.0, 1.0, False),
    "epsilon_start": (0.0, 1.0, True), "epsilon_finish": (0.0, 1.0, True),
    "epsilon_anneal_episodes": (1, 1e9, True), "hidden_dim": (1, 1e6, True),
    "mixer_embed_dim": (1, 1e6, True), "hypernet_dim": (1, 1e6, True),
    "rmsprop_alpha": (0.0, 1.0, False), "rmsprop_eps": (0.0, 1.0, False),
    "td_lambda": (0.0, 1.0, True), "updates_per_episode": (1, 1e6, True),
    "local_q_l1": (0.0, 1e3, True), "epsilon_decay": (0.0, 1.0, False),
    "ent_coef_decay_episodes": (0, 1e9, True), "lr_decay_episodes": (0, 1e9, True),
}
CHOICES: dict[str, tuple[str, ...]] = {
    "epsilon_schedule": ("episodic", "linear"),
    "optimizer": ("rmsprop", "adam"),
    "mixer": ("qmix", "vdn"),
}


def replay_bytes(algo: str, hp: dict[str, Any], obs_dim: int, state_dim: int, n_seats: int,
                 decisions: int) -> int:
    """The replay buffer's size in bytes, as it will be allocated (0: no replay buffer). MADQN:
    SB3's buffer of transitions (observation with its mask, next one, action, reward, done,
    timeout); QMIX: whole episodes of every seat (``qmix/buffer.py``)."""
    n_act = 9
    if algo == "madqn":
        return int(hp["buffer_size"]) * (2 * 4 * (obs_dim + n_act) + 8 + 3 * 4)
    if algo == "qmix":
        steps = decisions + 1
        per_episode = steps * (n_seats * (4 * obs_dim + n_act + 1) + 4 * state_dim) \
            + decisions * (8 * n_seats + 3 * 4)
        return int(hp["buffer_size"]) * per_episode
    return 0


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
    defaults = default_hyperparams(algo)
    unknown = set(hp) - set(defaults)
    if "central_critic" in unknown and algo in PPO_NAMES:
        raise ValueError("central_critic is chosen by the algorithm's name: --algo mappo "
                         "(centralised critic) or --algo ippo (decentralised)")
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
        if name in CHOICES and value not in CHOICES[name]:
            raise ValueError(f"{name}={value!r} is unknown: allowed are {CHOICES[name]}")
        if name in RANGES:
            low, high, inclusive = RANGES[name]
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
    schedule = _resolved_schedule(algo, hp, episode_steps, n_envs)
    if decision_interval != 1:
        schedule["gamma_per_decision"] = per_decision(hp, decision_interval)["gamma"]
    return schedule


def _resolved_schedule(algo: str, hp: dict[str, Any], episode_steps: int, n_envs: int) -> dict[str, Any]:
    if algo in PPO_NAMES:
        env_steps = int(hp["episodes_per_update"]) * episode_steps
        if env_steps % n_envs:
            raise ValueError(f"episodes_per_update={hp['episodes_per_update']} ({env_steps} env steps) "
                             f"cannot be split over {n_envs} env copies: pick --n-envs dividing {env_steps}")
        return {"episodes_per_update": int(hp["episodes_per_update"]), "env_steps_per_update": env_steps,
                "epochs_per_update": int(hp["n_epochs"]), "minibatch_seat_samples": int(hp["batch_size"]),
                "entropy": (f"{hp['ent_coef']:g} -> 0 over {hp['ent_coef_decay_episodes']} episodes"
                            if hp["ent_coef_decay_episodes"] else f"{hp['ent_coef']:g} constant"),
                "learning_rate": (f"{hp['learning_rate']:g} -> 0 over {hp['lr_decay_episodes']} episodes"
                                  if hp["lr_decay_episodes"] else f"{hp['learning_rate']:g} constant"),
                "rollout_steps_per_copy": env_steps // n_envs}
    if algo == "madqn":
        every = int(hp["train_freq_env_steps"])
        if every % n_envs:
            raise ValueError(f"train_freq_env_steps={every} cannot be split over {n_envs} env copies: "
                             f"pick --n-envs dividing {every}, or another train_freq_env_steps")
        return {"env_steps_per_update": every, "gradient_steps_per_update": int(hp["gradient_steps"]),
                "batch_transitions": int(hp["batch_size"]),
                "target_update_episodes": float(hp["target_update_episodes"]),
                "learning_starts_episodes": float(hp["learning_starts_episodes"]),
                "exploration": _exploration(hp["epsilon_schedule"], hp["exploration_initial_eps"],
                                            hp["exploration_final_eps"], hp["epsilon_decay"],
                                            f"{hp['exploration_fraction']} of the budget"),
                "train_freq_vector_steps": every // n_envs}
    if algo == "qmix":
        return {"updates_per_episode": int(hp["updates_per_episode"]),
                "batch_episodes": int(hp["batch_size"]),
                "target_update_episodes": int(hp["target_update_episodes"]),
                "learning_starts_episodes": int(hp["learning_starts_episodes"]),
                "exploration": _exploration(hp["epsilon_schedule"], hp["epsilon_start"],
                                            hp["epsilon_finish"], hp["epsilon_decay"],
                                            f"{hp['epsilon_anneal_episodes']} episodes")}
    raise ValueError(f"unknown algo {algo!r}: allowed are {ALGO_NAMES}")


def _exploration(schedule: str, start: float, end: float, decay: float, linear_span: str) -> str:
    if schedule == "episodic":
        return f"max({end:g}, {start:g} * {decay:g}^episodes)"
    return f"linear {start:g} -> {end:g} over {linear_span}"


def build_model(algo: str, venv, hp: dict[str, Any], episode_steps: int, n_seats: int,
                seed: int, device: str):
    """A new model for ``venv`` with hyperparameters ``hp`` (episode units converted for the
    number of env copies in ``venv``, :func:`resolved_schedule`)."""
    steps_per_episode = episode_steps * n_seats  # seat-steps of one copy's episode
    schedule = resolved_schedule(algo, hp, episode_steps, copies_of(venv, n_seats))
    if algo in PPO_NAMES:
        from .mappo import MAPPO

        policy: Any = "MlpPolicy"
        policy_kwargs = {"net_arch": list(hp["net_arch"]), **RMSPROP}
        if algo == "mappo":
            from .central_critic import CentralCriticPolicy

            policy, policy_kwargs["actor_dim"] = CentralCriticPolicy, venv.actor_dim
        return MAPPO(
            policy, venv, learning_rate=hp["learning_rate"], gamma=hp["gamma"],
            n_steps=schedule["rollout_steps_per_copy"], batch_size=hp["batch_size"],
            n_epochs=hp["n_epochs"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_range"],
            ent_coef=hp["ent_coef"], vf_coef=hp["vf_coef"], max_grad_norm=hp["max_grad_norm"],
            ent_coef_decay_episodes=hp["ent_coef_decay_episodes"], lr_decay_episodes=hp["lr_decay_episodes"],
            episode_seat_steps=steps_per_episode,
            policy_kwargs=policy_kwargs, seed=seed, device=device, verbose=0)
    if algo == "madqn":
        from .madqn import MADQN

        return MADQN(
            "MlpPolicy", venv, learning_rate=hp["learning_rate"], gamma=hp["gamma"],
            buffer_size=hp["buffer_size"], batch_size=hp["batch_size"],
            # SB3 divides target_update_interval by n_envs (K x copies): this is per episode.
            target_update_interval=int(hp["target_update_episodes"] * steps_per_episode),
            learning_starts=int(hp["learning_starts_episodes"] * steps_per_episode),
            train_freq=schedule["train_freq_vector_steps"], gradient_steps=hp["gradient_steps"],
            exploration_initial_eps=hp["exploration_initial_eps"],
            exploration_final_eps=hp["exploration_final_eps"],
            exploration_fraction=hp["exploration_fraction"],
            epsilon_schedule=hp["epsilon_schedule"], epsilon_decay=hp["epsilon_decay"],
            episode_seat_steps=steps_per_episode, max_grad_norm=hp["max_grad_norm"],
            policy_kwargs={"net_arch": list(hp["net_arch"]), **RMSPROP},
            seed=seed, device=device, verbose=0)
    if algo == "qmix":
        from .qmix import QMIX

        return QMIX("QMIXPolicy", venv, seed=seed, device=device, **hp)
    raise ValueError(f"unknown algo {algo!r}: allowed are {ALGO_NAMES}")


@dataclass(frozen=True)
class AlgoSpec:
    """What the rest of the toolkit needs to know about an algorithm, besides its class."""

    name: str
    family: str
    """The model files' algorithm (both PPO variants write MAPPO files)."""
    reads_state: bool
    """It reads the global state (QMIX's mixer, MAPPO's central critic)."""
    observation_extra: str | None
    """What the vector layer appends to each seat's observation for it
    (``sb3_diffrew.vec_stack.OBSERVATION_EXTRAS``)."""


SPECS: dict[str, AlgoSpec] = {
    "mappo": AlgoSpec("mappo", "mappo", reads_state=True, observation_extra="state"),
    "ippo": AlgoSpec("ippo", "mappo", reads_state=False, observation_extra=None),
    "madqn": AlgoSpec("madqn", "madqn", reads_state=False, observation_extra="mask"),
    "qmix": AlgoSpec("qmix", "qmix", reads_state=True, observation_extra=None),
}


def spec(algo: str) -> AlgoSpec:
    if algo not in SPECS:
        raise ValueError(f"unknown algo {algo!r}: allowed are {ALGO_NAMES}")
    return SPECS[algo]


def check_vec_env(vec_env: str, algo: str, reward) -> None:
    """ValueError where ``vec_env`` cannot carry what ``algo`` and ``reward`` read."""
    from ..vec_stack import check_vec_env as check

    check(vec_env, algo, reward, spec(algo).reads_state)


def make_algo_env(algo: str, hp: dict[str, Any], env_config, reward, reward_config,
                  n_envs: int = 1, n_seats: int = 8, env_in_learner: bool = False,
                  reward_state: dict | None = None, training: bool = True, vec_env: str = "seats",
                  decision_interval: int = 1, seat_order: str = "stable", horizon: str = "team"):
    """The VecEnv stack ``algo`` reads, built by the vector layer from its spec
    (:func:`sb3_diffrew.vec_stack.build_vec_stack`). Training, training-time evaluation and
    ``evaluate.py`` all build it here."""
    from ..vec_stack import build_vec_stack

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
    if algo in PPO_NAMES:
        from .mappo import MAPPO

        return MAPPO
    if algo == "madqn":
        from .madqn import MADQN

        return MADQN
    if algo == "qmix":
        from .qmix import QMIX

        return QMIX
    raise ValueError(f"unknown algo {algo!r}: allowed are {ALGO_NAMES}")
