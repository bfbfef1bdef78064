"""The algorithm registry: each algorithm module declares its whole entry (:class:`AlgoEntry`)
and registers it; the rest of the toolkit asks the registry, never for a name.

Adding an algorithm is one module that calls :func:`register` plus its name in
:data:`MODULES` (``sb3_diffrew/algos/vdn.py`` is the example: VDN, QMIX's additive sibling).
The modules are imported the first time the registry is asked, so importing the package
stays light.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import torch as th

# the modules that register algorithms, in the order their names are listed (``--algo``)
MODULES = ("mappo", "madqn", "qmix", "vdn")
DEFAULT_ALGO = "mappo"

# (low, high, low inclusive) per hyperparameter name; an entry's own ``ranges`` extend these.
RANGES: Mapping[str, tuple[float, float, bool]] = MappingProxyType({
    "learning_rate": (0.0, 1.0, False), "gamma": (0.0, 1.0, False), "max_grad_norm": (0.0, 1e9, False),
    "batch_size": (2, 1e9, True),  # a one-sample minibatch turns PPO's advantages into NaN
    "buffer_size": (1, 1e9, True), "target_update_episodes": (0.0, 1e9, False),
    "learning_starts_episodes": (0.0, 1e9, True), "epsilon_decay": (0.0, 1.0, False),
})

# foreach: one fused update over all parameter tensors instead of a Python loop over them;
# bitwise the same result on CPU (checked), and less time per gradient step (benchmarks/step_costs.py).
RMSPROP: dict[str, Any] = {"optimizer_class": th.optim.RMSprop,
                           "optimizer_kwargs": {"alpha": 0.99, "eps": 1e-5, "foreach": True}}


def exploration_text(schedule: str, start: float, end: float, decay: float, linear_span: str) -> str:
    """A value method's resolved exploration schedule, as ``config.yaml`` records it."""
    if schedule == "episodic":
        return f"max({end:g}, {start:g} * {decay:g}^episodes)"
    return f"linear {start:g} -> {end:g} over {linear_span}"


@dataclass(frozen=True)
class AlgoEntry:
    """Everything the toolkit needs to know about one algorithm (``--algo NAME``)."""

    name: str
    """The ``--algo`` name, the run folders' ``algo``."""
    family: str
    """The model files' algorithm (both PPO variants write MAPPO files)."""
    model_class: Callable[[], type]
    """The SB3 ``BaseAlgorithm`` subclass (a callable, so it is imported only when asked)."""
    defaults: Callable[[], dict[str, Any]]
    """Its hyperparameters' defaults (the ``paper`` profile's), a fresh dict each call."""
    schedule: Callable[[dict[str, Any], int, int], dict[str, Any]]
    """``(hp, decisions per episode, env copies)`` -> the resolved schedule (``config.yaml``'s
    ``schedule``); ValueError where the copies cannot give it exactly."""
    build: Callable[..., Any]
    """``(venv, hp, schedule, decisions per episode, seats, seed, device)`` -> a new model."""
    reads_state: bool
    """It reads the global state (QMIX's mixer, MAPPO's central critic)."""
    observation_extra: str | None = None
    """What the vector layer appends to each seat's observation for it
    (``sb3_diffrew.vec.stack.OBSERVATION_EXTRAS``)."""
    ranges: Mapping[str, tuple[float, float, bool]] = field(default_factory=dict)
    """Allowed values of its numeric hyperparameters, besides :data:`RANGES`."""
    choices: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Allowed values of its string hyperparameters."""
    sources: Mapping[str, str] = field(default_factory=dict)
    """Where each hyperparameter's default comes from (``sb3_diffrew.sources.SOURCE_KINDS``)."""
    profiles: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Per settings profile other than ``paper``: the hyperparameters it sets."""
    horizons: tuple[str, ...] = ("team", "vehicle")
    """The seat horizons it can learn (``RunConfig.horizon``)."""
    update_threads: int | None = None
    """Torch threads of its updates, which the env copies wait out (None: it has no separate
    update threads)."""
    replay_in_checkpoints: bool = False
    """Its checkpoints keep the replay buffer (so a resume continues the same run)."""
    replay_bytes: Callable[..., int] | None = None
    """``(hp, obs_dim, state_dim, seats, decisions)`` -> its replay buffer's bytes (None: none)."""
    stock_export: str | None = None
    """The stock SB3 model it exports to (``sb3_diffrew.export.STOCK``), None if it has none."""
    agent_export: bool = False
    """``--format qmix-agent`` exports its recurrent agent network."""
    paper_table: int | None = None
    """Its table in the paper (Tables 3-5); None: not in the paper."""
    beside_paper: str | None = None
    """Not in the paper: the paper algorithm whose values its report rows stand beside."""
    retired: Mapping[str, str] = field(default_factory=dict)
    """Names that once were its hyperparameters -> what to give instead (the error says it)."""
    doc: str = ""
    """One line for ``--help`` and the docs."""
    not_hyperparams: frozenset[str] = field(default_factory=frozenset)
    """Keywords of ``model_class`` that are not hyperparameters of a run."""


_ENTRIES: dict[str, AlgoEntry] = {}


def register(entry: AlgoEntry) -> AlgoEntry:
    """Add ``entry``; ValueError for a name already taken."""
    if entry.name in _ENTRIES and _ENTRIES[entry.name] is not entry:
        raise ValueError(f"algorithm {entry.name!r} is registered twice")
    _ENTRIES[entry.name] = entry
    return entry


def _load() -> dict[str, AlgoEntry]:
    for module in MODULES:
        importlib.import_module(f"{__package__}.{module}")
    return _ENTRIES


def names() -> tuple[str, ...]:
    """Every registered algorithm's name, in :data:`MODULES` order."""
    return tuple(_load())


def entry(name: str) -> AlgoEntry:
    """The entry of ``name``; ValueError naming the allowed names."""
    entries = _load()
    if name not in entries:
        raise ValueError(f"unknown algo {name!r}: allowed are {tuple(entries)}")
    return entries[name]


def paper_names() -> tuple[str, ...]:
    """The paper's algorithms, in its table order (QMIX, MADQN, MAPPO)."""
    return tuple(sorted((e.name for e in _load().values() if e.paper_table is not None),
                        key=lambda n: _ENTRIES[n].paper_table or 0))
