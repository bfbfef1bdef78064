"""Share of CAV decisions without a seat, for several seat counts M, at 100 % penetration.

    python benchmarks/seat_capacity.py [--episodes 300] [--seats 4 6 8 10] [--policy keep]

Runs one env copy through the learner's seat layer (``sb3_diffrew.vec.seats``) and counts CAV
decisions made while the CAV found no free seat (it then keeps speed and lane). ``keep``
drives every seated CAV with "keep speed, hold lane"; ``random`` picks uniformly among legal
actions (slower vehicles stay on the road longer). Also prints the quantiles of seats in use.
Last line per M: ``n_seats=<M> cav_decisions=<n> unseated=<n> share=<pct>% p99_in_use=<n>``.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from envs.highway.config import HighwayConfig
from sb3_diffrew.vec.seats import SeatedEnv


def measure(n_seats: int, episodes: int, penetration: float, policy: str, seed: int):
    env = SeatedEnv(HighwayConfig(penetration=penetration), "dr", n_seats=n_seats)
    rng = np.random.default_rng(seed)
    out = env.reset(seed=seed)
    seated = unseated = 0
    in_use = []
    for _ in tqdm(range(episodes * env.base.config.episode_steps), desc=f"M={n_seats}", leave=False):
        if policy == "keep":
            actions = np.full(n_seats, 4)
        else:
            actions = np.array([rng.choice(np.flatnonzero(m)) for m in out.masks])
        in_use.append(int((out.masks.sum(1) > 1).sum()))
        out = env.step(actions)
        if out.summary is not None:
            n = out.summary["unseated_share"]
            cav = sum(out.summary["raw_metrics"]["cav_steps"] for _ in [0])
            unseated += round(n * cav)
            seated += cav
    env.close()
    return seated, unseated, np.percentile(in_use, [50, 99, 99.9, 100])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--penetration", type=float, default=1.0)
    parser.add_argument("--seats", type=int, nargs="+", default=[4, 6, 8, 10])
    parser.add_argument("--policy", choices=("keep", "random"), default="keep")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for m in args.seats:
        decisions, unseated, q = measure(m, args.episodes, args.penetration, args.policy, args.seed)
        print(f"n_seats={m} cav_decisions={decisions} unseated={unseated} "
              f"share={100 * unseated / max(decisions, 1):.3f}% in_use_p50/p99/p99.9/max="
              f"{q[0]:.0f}/{q[1]:.0f}/{q[2]:.0f}/{q[3]:.0f}")


if __name__ == "__main__":
    main()
