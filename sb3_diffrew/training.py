"""One training run, start to finish: env, model, callbacks, checkpoints, resume."""

from __future__ import annotations

import os
import signal
import stat
import time
import warnings
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import unwrap_vec_wrapper

from .algos import (
    build_model,
    default_hyperparams,
    entry,
    load_model_file,
    make_algo_env,
    per_decision,
    resolved_schedule,
)
from .callbacks import (
    EVAL_LOG,
    CheckpointSaver,
    EpisodeLogger,
    GreedyEvaluator,
    NamespacedTensorBoard,
    VideoRecorder,
)
from .common.safe_files import UnsafeWrite, open_folder
from .persistence import REPLAY_FILE, UnsafeOrUnreadableModel, load_replay
from .resources import Resources
from .run import MODEL_SUFFIX, RunConfig, checkpoints, load_sidecar, named_model, save_config
from .trackers import open_tracker
from .vec.centering import VecReturnScaling, VecRewardCentering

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


def train(cfg: RunConfig, run_dir: Path, resume: bool | Path = False, show_progress: bool = True,
          save_replay: bool = False, resources: Resources | None = None, track: str | None = None) -> Path:
    """Train (or continue) the run in ``run_dir``; returns the final model's path.

    ``resume``: True continues from the newest readable checkpoint (an unreadable one is
    skipped with a warning), a path continues from that checkpoint. Whatever fails after the
    env's workers started, they are closed; a failure inside ``learn()`` first writes a
    checkpoint. ``resources``: threads and where the env copies run (:class:`Resources`; its
    defaults for ``cfg.algo`` when None), applied here and nowhere else. ``track``: also log
    every episode to that tracker (:mod:`sb3_diffrew.trackers`)."""
    resources = resources or Resources.resolve(cfg.algo, updates_default=entry(cfg.algo).update_threads)
    resources.apply()
    run_dir = Path(run_dir)
    env_cfg = cfg.scenario
    device = resolve_device(cfg.device)
    given = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    decisions = cfg.decisions_per_episode
    cfg.schedule = resolved_schedule(cfg.algo, given, decisions, cfg.n_envs, cfg.decision_interval)
    hp = per_decision(given, cfg.decision_interval)  # what the algorithm and the return scaling use
    steps_per_episode = decisions * cfg.n_seats
    # SuperSuit's vector env runs every copy in a worker; evaluation is always on the seats.
    env_in_learner = resources.env_in_learner and cfg.vec_env == "seats"
    venv = make_training_env(cfg, hp, env_cfg, cfg.n_envs, env_in_learner=env_in_learner, vec_env=cfg.vec_env)
    eval_venv = model = tb_fd = tracker = None
    centering = unwrap_vec_wrapper(venv, VecRewardCentering)
    scaling = unwrap_vec_wrapper(venv, VecReturnScaling)
    try:
        # The evaluation worker is forked now, before the model exists: a worker forked later
        # holds a private copy of the learner's grown heap (benchmarks/memory.py).
        eval_venv = _eval_env(cfg, hp) if cfg.eval_every > 0 or cfg.video_every > 0 else None
        start_episode = 0
        if resume:
            model, side = _resume_model(cfg, hp, run_dir, venv, device, resume)
            start_episode = int(side.get("episodes", model.num_timesteps // steps_per_episode))
            trim_progress(run_dir, start_episode)  # rows past the checkpoint would come twice
            trim_progress(run_dir, start_episode, EVAL_LOG)
            if side.get("reward_state") and centering is not None:
                centering.set_reward_state(side["reward_state"])
            if side.get("return_scaling") and scaling is not None:
                scaling.set_reward_state(side["return_scaling"])
            venv.seed(cfg.seed + start_episode)  # fresh, reproducible traffic after the resume
        else:
            save_config(run_dir, cfg)
            model = build_model(cfg.algo, venv, hp, decisions, cfg.n_seats,
                                cfg.seed, device)
        resources.apply(model)  # a setting of the command (command.txt), not of the run
        tb_dir = run_dir / "tb"
        tb_fd = open_folder(run_dir, "tb")  # never through a link, as every other write
        purge = start_episode + 1 if resume else None  # events after the checkpoint come again
        model.set_logger(Logger(str(tb_dir), [NamespacedTensorBoard(held_folder(tb_fd, tb_dir),
                                                                    steps_per_episode, purge)]))
        check_event_files(tb_dir)  # a link planted as the event file's own name is refused
        tracker = open_tracker(track, run_dir, cfg.to_dict())
        episode_log = EpisodeLogger(run_dir, cfg.episodes, start_episode,
                                    hyperparams_markdown(cfg, given), show_progress, tracker)
        saver = CheckpointSaver(run_dir, cfg.checkpoint_every, episode_log, centering, scaling,
                                keep_replay=entry(cfg.algo).replay_in_checkpoints or save_replay)
        evaluator = GreedyEvaluator(run_dir, eval_venv, cfg.eval_every, cfg.eval_episodes,
                                    episode_log, saver, seed=cfg.seed + EVAL_SEED_OFFSET,
                                    collision_bound=cfg.best_collision_bound)
        callbacks = [episode_log, saver, evaluator]
        if cfg.video_every > 0:
            callbacks.append(VideoRecorder(run_dir, eval_venv, cfg.video_every, episode_log,
                                           cfg.seed + EVAL_SEED_OFFSET, decisions,
                                           fps=1.0 / (env_cfg.step_length * cfg.decision_interval)))
        remaining = max(0, cfg.episodes - start_episode) * steps_per_episode
        _learn(model, remaining, resume, callbacks, saver, run_dir, episode_log)
        saver.save(episode_log.episodes)
        final = run_dir / f"final{MODEL_SUFFIX}"
        saver.save_as(final, episode_log.episodes)
        if named_model(run_dir, "best") is None:
            saver.save_as(run_dir / f"best{MODEL_SUFFIX}", episode_log.episodes)
        return final
    finally:
        if eval_venv is not None:
            eval_venv.close()
        if model is not None and getattr(model, "_logger", None) is not None:  # set_logger was reached
            model.logger.close()
        if tb_fd is not None:
            os.close(tb_fd)
        if tracker is not None:
            tracker.close()
        venv.close()


def held_folder(fd: int, path: Path) -> str:
    """A path that names the folder open as ``fd`` whatever ``path`` becomes later (Linux's
    ``/proc/self/fd``): TensorBoard's writer opens its event file by name, following links, so
    it is given the folder this process holds, not its name; elsewhere ``path`` itself."""
    held = f"/proc/self/fd/{fd}"
    return held if os.path.isdir(held) and os.path.samefile(held, path) else str(path)


def check_event_files(tb_dir: Path) -> None:
    """:class:`UnsafeWrite` unless ``tb_dir`` is a folder (not a link) holding only regular
    files with one name: TensorBoard's writer opens its event file itself, following links, so
    what it opened is checked once it has (it keeps writing to that file)."""
    if tb_dir.is_symlink() or not tb_dir.is_dir():
        raise UnsafeWrite(f"{tb_dir} is a link or not a folder: refusing to write TensorBoard events there")
    for path in tb_dir.iterdir():
        info = path.lstat()
        if stat.S_ISLNK(info.st_mode) or (stat.S_ISREG(info.st_mode) and info.st_nlink > 1):
            raise UnsafeWrite(f"{path} is a link: refusing to write TensorBoard events through it")


def _learn(model, remaining: int, resume, callbacks: list, saver, run_dir: Path, episode_log) -> None:
    previous = signal.signal(signal.SIGTERM, _raise_terminate)
    try:
        model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=not resume)
    except (KeyboardInterrupt, _Terminate):
        if getattr(saver, "model", None) is None:  # before learn() set the callbacks up
            print(f"\ninterrupted before the first step: no checkpoint to resume from; start {run_dir} "
                  f"again (rm -r {run_dir}) or under another --run-name")
            raise KeyboardInterrupt from None
        path = saver.save(episode_log.episodes)
        print(f"\ninterrupted: checkpoint {path} written; continue with --resume {run_dir}")
        raise KeyboardInterrupt from None
    except Exception:
        if getattr(saver, "model", None) is None:  # failed before learn() set the callbacks up
            raise
        try:
            path = saver.save(episode_log.episodes)
        except Exception as save_err:  # noqa: BLE001 - the original error is the one to see
            print(f"\ntraining failed, and so did the checkpoint attempt ({save_err}); the error:")
        else:
            print(f"\ntraining failed: checkpoint {path} written before the error below")
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        if episode_log.bar is not None:
            episode_log._on_training_end()


def _resume_model(cfg: RunConfig, hp: dict[str, Any], run_dir: Path, venv, device: str,
                  resume: bool | Path):
    """(model, sidecar) from the checkpoint asked for, or from the newest readable one."""
    candidates = [Path(resume)] if isinstance(resume, Path) and resume.is_file() else \
        list(reversed(checkpoints(run_dir)))
    if not candidates:
        raise FileNotFoundError(f"no checkpoint in {run_dir / 'checkpoints'} to resume from")
    for ckpt in candidates:
        try:
            if not ckpt.with_suffix(".json").is_file():  # its episode count and reward state
                raise ValueError(f"{ckpt.with_suffix('.json').name} is missing: the checkpoint's episode "
                                 "count and reward state are unknown")
            model = load_model_file(cfg.algo, ckpt, venv, hp, cfg.decisions_per_episode, cfg.n_seats,
                                    cfg.seed, device)
            side = load_sidecar(ckpt)
        except (UnsafeOrUnreadableModel, ValueError) as err:  # ValueError: a broken .json
            if len(candidates) == 1:
                raise UnsafeOrUnreadableModel(f"{ckpt}: {err}") from err
            warnings.warn(f"skipping checkpoint {ckpt.name}: {err}", RuntimeWarning, stacklevel=2)
            continue
        print(f"resuming from {ckpt}")
        set_aside_newer(run_dir, ckpt, int(side.get("episodes", -1)))
        _load_replay(model, run_dir / REPLAY_FILE)
        return model, side
    raise UnsafeOrUnreadableModel(f"no readable checkpoint in {run_dir / 'checkpoints'}")


def set_aside_newer(run_dir: Path, ckpt: Path, episodes: int) -> Path | None:
    """One timeline per run: resuming from ``ckpt`` (``episodes`` done) moves what is newer
    than it (later checkpoints, a ``best`` or ``final`` saved after it, and the replay buffer,
    which belongs to the newest checkpoint) into ``forks/from_ep<N>_<time>/``, and says so.
    Returns that folder, or None when nothing was newer."""
    newer = [p for p in checkpoints(run_dir) if _episodes_of(p) > episodes]
    for name in ("best", "final"):
        path = named_model(run_dir, name)
        if path is not None and _episodes_of(path) > episodes:
            newer.append(path)
    replay = run_dir / REPLAY_FILE
    if replay.exists() and any(p.parent.name == "checkpoints" for p in newer):
        newer.append(replay)  # saved with the newest checkpoint: from this run's future
    if not newer:
        return None
    fork = run_dir / "forks" / f"from_ep{episodes:07d}_{time.strftime('%Y%m%d-%H%M%S')}"
    fork.mkdir(parents=True)
    for path in newer:
        for part in (path, path.with_suffix(".json")):
            if part.exists():
                part.rename(fork / part.name)
    print(f"resuming from episode {episodes}: {len(newer)} newer files (checkpoints, best, final, replay "
          f"buffer) moved to {fork}, so the run has one timeline")
    return fork


def _episodes_of(model_path: Path) -> int:
    try:
        return int(load_sidecar(model_path).get("episodes", -1))
    except (ValueError, TypeError, OSError):
        return -1


def _load_replay(model, path: Path) -> None:
    if getattr(model, "replay_buffer", None) is None or not path.exists():  # MAPPO has none
        return
    try:
        load_replay(model.replay_buffer, path)
    except UnsafeOrUnreadableModel as err:
        raise UnsafeOrUnreadableModel(
            f"{path} cannot be used ({err}); it was not loaded. Move it away to resume with an "
            "empty replay buffer") from err


def trim_progress(run_dir: Path, episodes: int, name: str = "progress.csv") -> None:
    """Drop ``name``'s rows past ``episodes`` (written after the checkpoint resumed from)."""
    path = run_dir / name
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if not lines:
        return
    kept = [lines[0]] + [line for line in lines[1:]
                         if line.strip() and line.split(",", 1)[0].isdigit()
                         and int(line.split(",", 1)[0]) <= episodes]
    if len(kept) != len(lines):
        tmp = path.with_suffix(".csv.tmp")
        tmp.write_text("".join(kept))
        tmp.replace(path)


def make_training_env(cfg: RunConfig, hp: dict[str, Any], env_cfg, n_envs: int,
                      training: bool = True, env_in_learner: bool = False, vec_env: str = "seats"):
    """The run's VecEnv as the algorithm reads it: worker processes, and with ``env_in_learner``
    copy 0 in this process (libsumo: one simulation per process, so only one)."""
    return make_algo_env(cfg.algo, hp, env_cfg, cfg.reward, cfg.reward_settings, n_envs, cfg.n_seats,
                         training=training, env_in_learner=env_in_learner, vec_env=vec_env,
                         decision_interval=cfg.decision_interval, seat_order=cfg.seat_order,
                         horizon=cfg.horizon)


def _eval_env(cfg: RunConfig, hp: dict[str, Any]):
    env_cfg = cfg.scenario.replace(sumo_seed=cfg.seed + EVAL_SEED_OFFSET)
    if cfg.video_every > 0:  # frames are drawn only when a clip asks for them
        env_cfg = env_cfg.replace(render_mode="rgb_array")
    venv = make_training_env(cfg, hp, env_cfg, 1, training=False)
    venv.seed(cfg.seed + EVAL_SEED_OFFSET)
    return venv
