"""Share of CAVs that find no free slot, for several K, at 100 % penetration.

    python benchmarks/slot_capacity.py [--episodes 200] [--slots 12 16 20 24]

Drives every CAV with "keep speed, hold lane" (a policy that keeps vehicles on the road for
as long as any reasonable one), counts CAVs that entered without a free slot. Last line per K:
``n_slots=<K> cav_inserted=<n> uncontrolled=<n> share=<pct>%``.
"""

from __future__ import annotations

import argparse

from tqdm import tqdm

from envs import highway_v0


def measure(n_slots: int, episodes: int, penetration: float, seed: int) -> tuple[int, int]:
    env = highway_v0.parallel_env(n_slots=n_slots, penetration=penetration)
    env.reset(seed=seed)
    start_inserted = env.stats["cav_inserted"]
    start_unc = env.stats["cav_uncontrolled"]
    for _ in tqdm(range(episodes), desc=f"K={n_slots}", leave=False):
        env.reset()
        while env.episode_step < env.config.episode_steps:
            env.step({a: 4 for a in env.agents})
    inserted = env.stats["cav_inserted"] - start_inserted
    uncontrolled = env.stats["cav_uncontrolled"] - start_unc
    env.close()
    return inserted, uncontrolled


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--penetration", type=float, default=1.0)
    parser.add_argument("--slots", type=int, nargs="+", default=[12, 16, 20, 24])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for k in args.slots:
        inserted, unc = measure(k, args.episodes, args.penetration, args.seed)
        print(f"n_slots={k} cav_inserted={inserted} uncontrolled={unc} "
              f"share={100 * unc / max(inserted, 1):.2f}%")


if __name__ == "__main__":
    main()
