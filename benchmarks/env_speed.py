"""Env throughput against a bare libsumo loop over the same network and traffic.

    python benchmarks/env_speed.py [--steps 20000] [--penetration 0.5] [--sumo-drives]

Both loops run in this process, one after the other, so the ratio is robust to machine load.
The bare loop does, each step, ``simulationStep`` then speed, lane position, lane index and
road id of every vehicle (one getter call each). Last line:
``env_steps_per_s=<n> raw_sumo_steps_per_s=<n> ratio=<env/raw>``.

The env's random actions keep its CAVs slower than SUMO drives the bare loop's, so its road
holds more vehicles; ``--sumo-drives`` lets SUMO drive the env's CAVs too
(``cav_control="sumo"``, actions ignored): the same traffic in both loops, the env's own
overhead alone.
"""

from __future__ import annotations

import argparse
import random
import time

import libsumo
import numpy as np

from envs import highway_v0
from envs.highway.config import HighwayConfig
from envs.highway.scenario import build_network, build_routes
from envs.highway.sumo_backend import sumo_command


def raw_loop(cfg: HighwayConfig, steps: int, seed: int) -> float:
    libsumo.start(sumo_command(cfg, build_network(cfg), build_routes(cfg), seed, gui=False))
    for _ in range(cfg.warmup_steps):
        libsumo.simulationStep()
    veh = libsumo.vehicle
    start = time.perf_counter()
    for _ in range(steps):
        libsumo.simulationStep()
        for vid in veh.getIDList():
            veh.getSpeed(vid)
            veh.getLanePosition(vid)
            veh.getLaneIndex(vid)
            veh.getRoadID(vid)
    rate = steps / (time.perf_counter() - start)
    libsumo.close()
    return rate


def random_action(mask: np.ndarray, rng: random.Random) -> int:
    """A uniformly drawn legal action of an agent's ``action_mask``."""
    valid = np.flatnonzero(mask)
    return int(valid[int(rng.random() * len(valid))])


def step_randomly(env, cfg: HighwayConfig, infos: dict, rng: random.Random, steps: int) -> None:
    """``steps`` PettingZoo steps of random legal actions, resetting at each episode's end."""
    for _ in range(steps):
        if not env.agents and env.episode_step >= cfg.episode_steps:
            _, infos = env.reset()
        actions = {agent: random_action(infos[agent]["action_mask"], rng) for agent in env.agents}
        _, _, _, _, infos = env.step(actions)


def env_loop(cfg: HighwayConfig, steps: int, seed: int) -> float:
    env = highway_v0.parallel_env(config=cfg)
    _, infos = env.reset(seed=seed)
    start = time.perf_counter()
    step_randomly(env, cfg, infos, random.Random(seed), steps)
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--penetration", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sumo-drives", action="store_true",
                        help="SUMO drives the env's CAVs too: the same traffic as the bare loop")
    args = parser.parse_args()
    cfg = HighwayConfig(penetration=args.penetration)
    raw = raw_loop(cfg, args.steps, args.seed)
    env = env_loop(cfg.replace(cav_control="sumo") if args.sumo_drives else cfg, args.steps, args.seed)
    print(f"env_steps_per_s={env:.0f} raw_sumo_steps_per_s={raw:.0f} ratio={env / raw:.3f}")


if __name__ == "__main__":
    main()
