"""Train stock SB3 algorithms on this toolkit's VecEnv: your own algorithm's entry point.

    python examples/stock_sb3.py --algo maskable_ppo --episodes 40
    python examples/stock_sb3.py --algo dqn --episodes 40

``sb3_diffrew.vec.vec_env.make_vec_env`` builds a real SB3 ``VecEnv``: every CAV seat is one of
its envs (``num_envs`` = copies x seats), one policy is shared by all of them, rewards are
the team reward (DR here), and ``action_masks()`` gives the legal actions (sb3-contrib's
``MaskablePPO`` finds them). What stock algorithms get that ours do not: empty seats. A seat
with no CAV has a zero observation, reward 0 and one legal action; ``MAPPO``/``IPPO`` drop
those rows from their minibatches and ``MADQN`` from its replay buffer, stock algorithms train
on them (80-90 % of the rows at the paper's densities), and stock ``DQN`` ignores the masks
(an illegal lane change off the road becomes "hold", Eq. 7). Budgets: SB3 counts seat-steps,
so one episode is ``episode_steps x num_envs`` of them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sb3_contrib import MaskablePPO  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402

from envs.highway.config import HighwayConfig  # noqa: E402
from sb3_diffrew.evaluation import run_episodes  # noqa: E402
from sb3_diffrew.vec.vec_env import make_vec_env  # noqa: E402


def train(algo: str, episodes: int, seed: int = 0, n_envs: int = 2, n_seats: int = 8, progress: bool = False):
    """A stock SB3 model trained for ``episodes`` episodes (of all copies) of DR at 50 %, and
    its greedy evaluation on 2 episodes."""
    import torch

    torch.set_num_threads(1)  # torch's default, a thread per core, fights the env worker processes
    cfg = HighwayConfig(penetration=0.5)
    venv = make_vec_env(cfg, "dr", n_envs=n_envs, n_seats=n_seats)
    venv.seed(seed)
    try:
        if algo == "maskable_ppo":
            model = MaskablePPO("MlpPolicy", venv, n_steps=cfg.episode_steps, batch_size=256,
                                seed=seed, device="cpu", verbose=0)
        else:
            model = DQN("MlpPolicy", venv, learning_starts=cfg.episode_steps * venv.num_envs,
                        seed=seed, device="cpu", verbose=0)
        steps = episodes // n_envs * cfg.episode_steps * venv.num_envs
        model.learn(total_timesteps=steps, progress_bar=progress)
        result = run_episodes(model, venv, episodes=2)
    finally:
        venv.close()
    return model, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=("maskable_ppo", "dqn"), default="maskable_ppo")
    parser.add_argument("--episodes", type=int, default=40)
    args = parser.parse_args()
    _, result = train(args.algo, args.episodes, progress=True)
    m = result.metrics
    print(f"algo={args.algo} episodes={args.episodes} greedy_success={m['success_rate']:.1f} "
          f"collisions_per_cav={m['collisions_per_cav']:.3f} lc_per_min={m['lc_freq']:.2f}")


if __name__ == "__main__":
    main()
