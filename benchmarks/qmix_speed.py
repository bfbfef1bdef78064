"""QMIX training throughput on the highway env at the default scenario and Table 2 settings.

    python benchmarks/qmix_speed.py [--episodes 80] [--n-envs 4] [--update-threads 2]

Collects --episodes episodes with learning on (updates start once ``batch_size`` episodes are
stored, so the first 32 episodes are collection only) and reports env steps/s (steps of one
env copy), learner updates/s (over the time spent in updates) and the projected wall time of
1,000 training episodes. Last line:
``env_steps_per_s=<n> updates_per_s=<n> minutes_per_1000_episodes=<n>``.
"""

from __future__ import annotations

import argparse
import time

import torch

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos.qmix import QMIX
from sb3_diffrew.vec.vec_env import make_vec_env


class TimedQMIX(QMIX):
    update_seconds = 0.0

    def train(self) -> float:
        start = time.perf_counter()
        loss = super().train()
        TimedQMIX.update_seconds += time.perf_counter() - start
        return loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=80)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--update-threads", type=int, default=2,
                        help="torch threads during updates (train.py's default)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as train.py's default
    cfg = HighwayConfig()
    # copy 0 in this process, as train.py runs it
    venv = make_vec_env(cfg, "dr", n_envs=args.n_envs, with_state=True, env_in_learner=True)
    model = TimedQMIX("QMIXPolicy", venv, seed=0, device=args.device, update_threads=args.update_threads)
    start = time.perf_counter()
    model.learn(total_timesteps=args.episodes * cfg.episode_steps * venv.n_seats)
    wall = time.perf_counter() - start
    venv.close()
    env_steps = model.num_timesteps / venv.n_seats
    updates_per_s = model._n_updates / max(TimedQMIX.update_seconds, 1e-9)
    # Steady state: every episode pays its env steps and one update.
    collect = (wall - TimedQMIX.update_seconds) / model._episode_num
    per_episode = collect + 1.0 / updates_per_s
    print(f"episodes={model._episode_num} updates={model._n_updates} wall_s={wall:.1f}")
    print(f"env_steps_per_s={env_steps / wall:.0f} updates_per_s={updates_per_s:.2f} "
          f"minutes_per_1000_episodes={1000 * per_episode / 60:.1f}")


if __name__ == "__main__":
    main()
