"""Where one env copy's step and one PPO minibatch spend their time, in microseconds.

    python benchmarks/step_costs.py [--steps 3000] [--penetration 0.5]

1. A seated copy (``SeatedEnv``, DR) steps random legal actions in this process; its
   layers are timed by wrapping them (the env's step by slot, ``HighwayEnv.step_slots``, the
   same simulation and record as the PettingZoo ``step`` without its dicts; DR's team
   reward; the seat bookkeeping); then the message a worker sends (``SeatStep``) is pickled and unpickled
   as it is sent (one packed buffer) and as its fields travelled before (the instance dict).
   The step is timed again with 8 MB written between steps (``seat_step_cold_cache_us``):
   its cost when other processes used the core's cache in between, as in training.
2. One PPO minibatch (256 samples, MAPPO's default network) with the lean ``SeatPolicy`` and
   with sb3-contrib's ``MaskableActorCriticPolicy``, at 1 and 2 torch threads.
3. The PettingZoo step of ``benchmarks/env_speed.py``'s env-alone loop, by piece: SUMO's step,
   reading the simulation back (``_collect``), the observation (``_observe``), the step
   record, the actions; ``pz_rest_us`` is the rest of ``step`` (its dicts), and
   ``random_actions_us`` the loop's own drawing of random legal actions.
4. One rollout decision of MAPPO's policy for 32 seats (4 copies x 8): the torch ``forward``
   against the NumPy ``rollout_step`` that training uses, at 1 torch thread.
Lines ``name=<us>``.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.env_speed import random_action  # noqa: E402
from envs.highway.config import HighwayConfig  # noqa: E402
from envs.highway.highway import HighwayEnv  # noqa: E402
from sb3_diffrew.algos.mappo import SeatPolicy  # noqa: E402
from sb3_diffrew.rewards.wrappers import DifferentiatedReward  # noqa: E402
from sb3_diffrew.vec.seats import SeatedEnv  # noqa: E402


def timed(owner, name: str, label: str, acc: Counter) -> None:
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = inner(*args, **kwargs)
        acc[label] += time.perf_counter() - start
        return out

    setattr(owner, name, wrapper)


def seat_step_costs(steps: int, penetration: float) -> None:
    acc: Counter = Counter()
    timed(HighwayEnv, "step_slots", "env_step_us", acc)
    timed(DifferentiatedReward, "team_reward", "dr_reward_us", acc)
    timed(SeatedEnv, "step", "seat_step_us", acc)
    env = SeatedEnv(HighwayConfig(penetration=penetration), "dr", n_seats=8)
    out, rng = env.reset(seed=0), np.random.default_rng(0)
    for _ in range(steps):
        out = env.step(np.array([rng.choice(np.flatnonzero(m)) for m in out.masks]))
    for label in ("seat_step_us", "env_step_us", "dr_reward_us"):
        print(f"{label}={acc[label] / steps * 1e6:.1f}")
    # The same step with 8 MB (twice the L2 cache) written between steps: what it costs when
    # other processes ran on the core in between, as in training.
    acc.clear()
    other_work = np.zeros(8 * 2**20 // 8)
    for _ in range(steps):
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in out.masks])
        other_work += 1.0
        out = env.step(actions)
    env.close()
    print(f"seat_step_cold_cache_us={acc['seat_step_us'] / steps * 1e6:.1f}")
    separate = dict(vars(out))  # what pickle sent before the packing: the fields one by one
    for label, message in (("pipe_message_packed_us", out), ("pipe_message_separate_us", separate)):
        start = time.perf_counter()
        for _ in range(5000):
            pickle.loads(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        print(f"{label}={(time.perf_counter() - start) / 5000 * 1e6:.1f}")


def minibatch_us(policy_class, threads: int, repeats: int = 200) -> float:
    th.set_num_threads(threads)
    policy = policy_class(spaces.Box(-np.inf, np.inf, (50,), np.float32), spaces.Discrete(9),
                          lambda _: 3e-4, net_arch=[64, 64], optimizer_class=th.optim.RMSprop,
                          optimizer_kwargs={"alpha": 0.99, "eps": 1e-5, "foreach": True})
    obs, actions = th.randn(256, 50), th.randint(0, 9, (256,))
    masks, advantages = th.rand(256, 9) > 0.3, th.randn(256)
    masks[th.arange(256), actions] = True
    total = 0.0
    for i in range(repeats + 20):
        start = time.perf_counter()
        values, log_prob, entropy = policy.evaluate_actions(obs, actions, action_masks=masks)
        ratio = th.exp(log_prob - log_prob.detach())
        loss = (-(advantages * ratio).mean() - 0.01 * entropy.mean()
                + 0.5 * ((values.flatten() - advantages) ** 2).mean())
        policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        policy.optimizer.step()
        if i >= 20:
            total += time.perf_counter() - start
    return total / repeats * 1e6


def pettingzoo_step_costs(steps: int, penetration: float) -> None:
    import random

    import libsumo

    acc: Counter = Counter()
    timed(libsumo, "simulationStep", "sumo_step_us", acc)
    for name, label in (("_collect", "read_back_us"), ("_observe", "observation_us"),
                        ("_make_record", "record_us"), ("_apply_actions", "actions_us"),
                        ("step", "pz_step_us")):
        timed(HighwayEnv, name, label, acc)
    cfg = HighwayConfig(penetration=penetration)
    env, rng = HighwayEnv(cfg), random.Random(0)
    _, infos = env.reset(seed=0)
    acc.clear()  # the warm-up's SUMO steps are not the loop's
    for _ in range(steps):
        if not env.agents and env.episode_step >= cfg.episode_steps:
            _, infos = env.reset()
        start = time.perf_counter()
        actions = {agent: random_action(infos[agent]["action_mask"], rng) for agent in env.agents}
        acc["random_actions_us"] += time.perf_counter() - start
        _, _, _, _, infos = env.step(actions)
    env.close()
    parts = ("sumo_step_us", "read_back_us", "observation_us", "record_us", "actions_us")
    acc["pz_rest_us"] = acc["pz_step_us"] - sum(acc[p] for p in parts)
    for label in ("pz_step_us", *parts, "pz_rest_us", "random_actions_us"):
        print(f"{label}={acc[label] / steps * 1e6:.1f}")


def rollout_forward_us(numpy_pass: bool, repeats: int = 3000) -> float:
    th.set_num_threads(1)
    policy = SeatPolicy(spaces.Box(-np.inf, np.inf, (50,), np.float32), spaces.Discrete(9),
                        lambda _: 3e-4, net_arch=[64, 64])
    policy.refresh_numpy_nets()
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(32, 50)).astype(np.float32)
    masks = rng.random((32, 9)) > 0.3
    masks[:, 4] = True

    def torch_pass():
        with th.no_grad():
            return policy(th.as_tensor(obs), action_masks=masks)[0].numpy()

    step = (lambda: policy.rollout_step(obs, masks)) if numpy_pass else torch_pass
    for _ in range(200):
        step()
    start = time.perf_counter()
    for _ in range(repeats):
        step()
    return (time.perf_counter() - start) / repeats * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--penetration", type=float, default=0.5)
    args = parser.parse_args()
    seat_step_costs(args.steps, args.penetration)
    pettingzoo_step_costs(args.steps, args.penetration)
    for threads in (1, 2):
        print(f"ppo_minibatch_lean_{threads}threads_us={minibatch_us(SeatPolicy, threads):.0f}")
        print(f"ppo_minibatch_sb3contrib_{threads}threads_us="
              f"{minibatch_us(MaskableActorCriticPolicy, threads):.0f}")
    print(f"rollout_forward_torch_us={rollout_forward_us(False):.0f}")
    print(f"rollout_forward_numpy_us={rollout_forward_us(True):.0f}")


if __name__ == "__main__":
    main()
