"""MAPPO training throughput on the highway env next to SB3 PPO on CartPole-v1.

    python benchmarks/train_speed.py [--episodes 20] [--n-envs 2]

Both learn with the same PPO settings and the same number of SB3 sub-envs (K slots x env
copies; CartPole gets that many DummyVecEnv copies), one after the other in this process.
Agent-steps/s count every sub-env step (SB3's ``num_timesteps``). Last line:
``highway_agent_steps_per_s=<n> cartpole_agent_steps_per_s=<n> ratio=<n>``.
"""

from __future__ import annotations

import argparse
import time

from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env as make_gym_vec_env

from envs.highway.config import HighwayConfig
from sb3_diffrew.algos import build_model, default_hyperparams
from sb3_diffrew.vec_env import make_vec_env


def timed_learn(model, timesteps: int) -> float:
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="highway episodes (budget)")
    parser.add_argument("--n-envs", type=int, default=2, help="highway env copies")
    parser.add_argument("--penetration", type=float, default=0.5)
    args = parser.parse_args()
    cfg = HighwayConfig(penetration=args.penetration)
    hp = default_hyperparams("mappo")
    timesteps = args.episodes * cfg.episode_steps * cfg.n_slots
    venv = make_vec_env(cfg, "dr", n_envs=args.n_envs)
    model = build_model("mappo", venv, hp, cfg.episode_steps, cfg.n_slots, seed=0, device="cpu")
    highway = timed_learn(model, timesteps)
    venv.close()
    n_sub = args.n_envs * cfg.n_slots
    cart_env = make_gym_vec_env("CartPole-v1", n_envs=n_sub, seed=0)
    cart = PPO("MlpPolicy", cart_env, n_steps=int(hp["n_steps_episodes"] * cfg.episode_steps),
                       batch_size=hp["batch_size"], n_epochs=hp["n_epochs"], seed=0, device="cpu")
    cartpole = timed_learn(cart, timesteps)
    print(f"highway_agent_steps_per_s={highway:.0f} cartpole_agent_steps_per_s={cartpole:.0f} "
          f"ratio={highway / cartpole:.3f}")


if __name__ == "__main__":
    main()
