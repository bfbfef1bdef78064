"""The floor under ``env_speed.py``'s ratio: what any env on libsumo and PettingZoo's parallel
API pays per step at the env loop's own traffic, measured by replaying its simulation.

    python benchmarks/env_floor.py [--steps 10000] [--penetration 0.5] [--seed 0]

1. ``env_speed.py``'s env loop runs with every libsumo call recorded, in order, with its
   arguments (starting and warming up SUMO, the speed and lane commands, subscriptions, route
   and mode changes, ``simulationStep``, reading the simulation back), and the agents each
   step returned.
2. A second simulation, started by the same command, replays those calls: the same vehicles, commands
   and traffic, step for step (checked: every read returns as many vehicles as it did), with
   none of the env's own Python (observation, slots and exits, the step record). Each step it
   also builds PettingZoo's five per-agent dicts for the agents recorded (a fixed observation
   and mask) and draws the loop's random legal action per agent the loop's way.
3. The bare loop of ``env_speed.py`` runs as the baseline, in the same command.

``floor_ratio`` is the most ``env_speed.py``'s ratio could be with the env's own work free;
``env_logic_us`` is what that work costs per step now, and ``logic_budget_us`` what it may
cost for ``env_speed.py``'s target ratio of 0.25. Last line:
``floor_steps_per_s=<n> env_steps_per_s=<n> raw_sumo_steps_per_s=<n> floor_ratio=<n>
env_ratio=<n> env_logic_us=<n> logic_budget_us=<n>``.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple
from unittest import mock

import libsumo
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.env_speed import env_loop, random_action, raw_loop, step_randomly  # noqa: E402
from envs import highway_v0  # noqa: E402
from envs.highway import observation, sumo_backend  # noqa: E402
from envs.highway.config import HighwayConfig  # noqa: E402
from envs.highway.scenario import build_network, build_routes  # noqa: E402
from envs.highway.sumo_backend import sumo_command  # noqa: E402

TARGET_RATIO = 0.25
Call = tuple[Callable[..., Any], tuple, dict, int]  # function, args, kwargs, result size


class RecordedSumo:
    """libsumo (or one of its domains) with every call appended to ``log``; attributes that
    are not calls (constants) and ``close`` pass through unrecorded."""

    def __init__(self, target: Any, log: list[Call]) -> None:
        self._target, self._log = target, log

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._target, name)
        if name in ("vehicle", "simulation"):
            return RecordedSumo(attr, self._log)
        if not callable(attr) or name == "close":
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:
            result = attr(*args, **kwargs)
            size = len(result) if isinstance(result, (dict, tuple, list)) else -1
            self._log.append((attr, args, kwargs, size))
            return result

        return call


class Recording(NamedTuple):
    warmup: list[Call]  # starting and warming up the simulation (reset's calls)
    per_step: list[list[Call]]  # each env step's calls
    agents: list[list[str]]  # the agents each step returned
    last_read: dict  # the last getAllSubscriptionResults: the simulation's final state


def recorded_env_loop(cfg: HighwayConfig, steps: int, seed: int) -> Recording:
    """``env_speed.py``'s env loop with its libsumo calls recorded."""
    log: list[Call] = []
    real_start = sumo_backend.start

    def start(*args: Any, **kwargs: Any) -> RecordedSumo:
        return RecordedSumo(real_start(*args, **kwargs), log)

    agents_per_step: list[list[str]] = []
    with mock.patch.object(sumo_backend, "start", start):
        env = highway_v0.parallel_env(config=cfg)
        _, infos = env.reset(seed=seed)
        warmup_calls = len(log)
        marks = []
        real_step = env.step

        def step(actions: dict) -> tuple:
            out = real_step(actions)
            marks.append(len(log))
            agents_per_step.append(list(out[0]))
            return out

        env.step = step
        step_randomly(env, cfg, infos, random.Random(seed), steps)
        last_read = libsumo.vehicle.getAllSubscriptionResults()  # libsumo: one simulation per process
        env.close()
    bounds = [warmup_calls, *marks]
    return Recording(log[:warmup_calls], [log[a:b] for a, b in zip(bounds, bounds[1:])],
                     agents_per_step, last_read)


def replay_loop(cfg: HighwayConfig, seed: int, rec: Recording) -> tuple[float, int, dict]:
    """The recorded simulation replayed with PettingZoo's dicts: steps/s, the reads whose
    vehicle count differed from the recording or whose command failed (0 when the replay is
    the same simulation), and the final state."""
    libsumo.start(sumo_command(cfg, build_network(cfg), build_routes(cfg), seed, gui=False))
    for fn, args, kwargs, _ in rec.warmup:
        fn(*args, **kwargs)
    row = np.zeros(observation.obs_dim(cfg.max_neighbours), dtype=np.float32)
    mask = np.ones(9, dtype=np.int8)
    rng, diverged, infos = random.Random(seed), 0, {}
    begin = time.perf_counter()
    for calls, agents in zip(rec.per_step, rec.agents):
        # As the env loop: the agents of the last step draw a legal action from their mask.
        actions = {a: random_action(info["action_mask"], rng) for a, info in infos.items()}
        for fn, args, kwargs, size in calls:
            try:
                result = fn(*args, **kwargs)
            except libsumo.TraCIException:  # a command for a vehicle that is not where it was
                diverged += 1
                continue
            if size >= 0 and len(result) != size:
                diverged += 1
        _ = ({a: row for a in agents}, {a: 0.0 for a in agents}, {a: False for a in agents},
             {a: False for a in agents}, actions)
        infos = {a: {"action_mask": mask, "vehicle": a} for a in agents}
    rate = len(rec.per_step) / (time.perf_counter() - begin)
    last_read = libsumo.vehicle.getAllSubscriptionResults()
    libsumo.close()
    return rate, diverged, last_read


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--penetration", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cfg = HighwayConfig(penetration=args.penetration)
    raw = raw_loop(cfg, args.steps, args.seed)
    rec = recorded_env_loop(cfg, args.steps, args.seed)
    floor, diverged, last_read = replay_loop(cfg, args.seed, rec)
    if diverged or last_read != rec.last_read:
        sys.exit(f"the replay is not the recorded simulation: {diverged} reads differ in size, "
                 f"final state {'differs' if last_read != rec.last_read else 'equal'}")
    calls = sum(len(c) for c in rec.per_step) / len(rec.per_step)
    agents = np.mean([len(a) for a in rec.agents])
    print(f"libsumo_calls_per_step={calls:.1f} agents_per_step={agents:.2f}")
    # The recorded loop's rate includes the recording: time the env loop again, plainly.
    env = env_loop(cfg, args.steps, args.seed)
    logic_us = 1e6 / env - 1e6 / floor
    budget_us = 1e6 / (TARGET_RATIO * raw) - 1e6 / floor
    print(f"floor_steps_per_s={floor:.0f} env_steps_per_s={env:.0f} raw_sumo_steps_per_s={raw:.0f} "
          f"floor_ratio={floor / raw:.3f} env_ratio={env / raw:.3f} env_logic_us={logic_us:.1f} "
          f"logic_budget_us={budget_us:.1f}")


if __name__ == "__main__":
    main()
