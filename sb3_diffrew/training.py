"""One training run, start to finish: env, model, callbacks, checkpoints, resume."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger

from .algos import algo_class, build_model, default_hyperparams, make_algo_env
from .callbacks import (
    CheckpointSaver,
    EpisodeLogger,
    GreedyEvaluator,
    NamespacedTensorBoard,
    replay_file,
    save_model,
)
from .run import RunConfig, latest_checkpoint, load_sidecar, model_suffix, named_model, save_config

EVAL_SEED_OFFSET = 10_000


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if th.cuda.is_available() else "cpu"
    if device == "cuda" and not th.cuda.is_available():
        raise ValueError("--device cuda was asked for but no CUDA device is available")
    return device


def hyperparams_markdown(cfg: RunConfig, hp: dict[str, Any]) -> str:
    rows = [f"|{k}|{v}|" for k, v in cfg.to_dict().items() if k != "hyperparams"]
    rows += [f"|{k}|{v}|" for k, v in hp.items()]
    return "|parameter|value|\n|-|-|\n" + "\n".join(rows)


class _Terminate(Exception):
    pass


def _raise_terminate(signum, frame):  # noqa: ARG001
    raise _Terminate()


def train(cfg: RunConfig, run_dir: Path, resume: bool = False, show_progress: bool = True,
          save_replay: bool = False) -> Path:
    """Train (or continue) the run in ``run_dir``; returns the final model's path."""
    run_dir = Path(run_dir)
    env_cfg = cfg.env_config
    device = resolve_device(cfg.device)
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    steps_per_episode = env_cfg.episode_steps * cfg.n_seats
    venv = make_training_env(cfg, hp, env_cfg, cfg.n_envs)
    start_episode = 0
    if resume:
        ckpt = latest_checkpoint(run_dir)
        if ckpt is None:
            venv.close()
            raise FileNotFoundError(f"no checkpoint in {run_dir / 'checkpoints'} to resume from")
        side = load_sidecar(ckpt)
        model = algo_class(cfg.algo).load(ckpt, env=venv, device=device)
        replay = run_dir / replay_file(model)
        if replay.exists() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(replay)
        start_episode = int(side.get("episodes", model.num_timesteps // steps_per_episode))
        if side.get("reward_state"):
            venv.set_options({"reward_state": side["reward_state"]})
        venv.seed(cfg.seed + start_episode)  # fresh, reproducible traffic after the resume
    else:
        save_config(run_dir, cfg)
        model = build_model(cfg.algo, venv, hp, env_cfg.episode_steps, cfg.n_seats,
                            cfg.seed, device)
    tb_dir = run_dir / "tb"
    tb_dir.mkdir(parents=True, exist_ok=True)
    model.set_logger(Logger(str(tb_dir), [NamespacedTensorBoard(str(tb_dir))]))
    episode_log = EpisodeLogger(run_dir, cfg.episodes, start_episode,
                                hyperparams_markdown(cfg, hp), show_progress)
    saver = CheckpointSaver(run_dir, cfg.checkpoint_every, episode_log,
                            save_replay=cfg.algo == "madqn" or save_replay)
    evaluator = GreedyEvaluator(
        run_dir, lambda: _eval_env(cfg, hp), cfg.eval_every, cfg.eval_episodes, episode_log)
    remaining = max(0, cfg.episodes - start_episode) * steps_per_episode
    previous = signal.signal(signal.SIGTERM, _raise_terminate)
    try:
        model.learn(total_timesteps=remaining, callback=[episode_log, saver, evaluator],
                    reset_num_timesteps=not resume)
    except (KeyboardInterrupt, _Terminate):
        path = saver.save(episode_log.episodes)
        print(f"\ninterrupted: checkpoint {path} written; continue with --resume {run_dir}")
        raise KeyboardInterrupt from None
    finally:
        signal.signal(signal.SIGTERM, previous)
        if episode_log.bar is not None:
            episode_log._on_training_end()
        evaluator._on_training_end()
        venv.close()
    saver.save(episode_log.episodes)
    suffix = model_suffix(model)
    final = run_dir / f"final{suffix}"
    save_model(model, final, episode_log.episodes, episode_log.last_reward_state)
    if named_model(run_dir, "best") is None:
        save_model(model, run_dir / f"best{suffix}", episode_log.episodes, episode_log.last_reward_state)
    return final


def make_training_env(cfg: RunConfig, hp: dict[str, Any], env_cfg, n_envs: int):
    """The run's VecEnv (worker processes), as the algorithm reads it."""
    return make_algo_env(cfg.algo, hp, env_cfg, cfg.reward, cfg.reward_cfg, n_envs, cfg.n_seats)


def _eval_env(cfg: RunConfig, hp: dict[str, Any]):
    env_cfg = cfg.env_config.replace(sumo_seed=cfg.seed + EVAL_SEED_OFFSET)
    venv = make_training_env(cfg, hp, env_cfg, 1)
    venv.seed(cfg.seed + EVAL_SEED_OFFSET)
    return venv
