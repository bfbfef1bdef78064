"""Training callbacks: per-episode logs (TensorBoard, progress.csv, progress bar),
periodic checkpoints, and a periodic greedy evaluation that keeps the best model.

TensorBoard: one writer in ``tb/`` and one x axis for every tag, **episodes** (finished
episodes of all env copies together, as in ``progress.csv``). Tags: ``charts/`` (team return,
reward components, occupied and unseated shares, SUMO restarts, env steps/s, exploration),
``metrics/`` (Eq. 26-29 and collisions, as in evaluate.py), ``eval/`` (greedy evaluation),
``losses/`` (SB3's ``train/`` keys, at the episode count when they were logged).
"""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat
from stable_baselines3.common.vec_env import unwrap_vec_wrapper
from tqdm import tqdm

from .common.layout import SeatLayout
from .common.safe_files import write_inside
from .metrics import METRIC_NAMES
from .persistence import REPLAY_FILE, save_model, save_replay
from .run import MODEL_SUFFIX, checkpoint_path, save_sidecar
from .vec.centering import VecRewardCentering

TB_RENAMES = (("train/", "losses/"), ("rollout/", "charts/"))


class NamespacedTensorBoard(TensorBoardOutputFormat):
    """SB3's TensorBoard output with CleanRL-style tag namespaces, on the episode axis.

    SB3 logs at ``num_timesteps`` (seat-steps); dividing by the seat-steps of one copy's
    episode gives the episodes finished so far. SB3's ``time/`` keys (seat-steps per second,
    wall time) are left out: ``charts/env_steps_per_s`` counts what a user waits for."""

    def __init__(self, folder: str, steps_per_episode: int, purge_from_episode: int | None = None) -> None:
        """``purge_from_episode``: a resumed run hides the events logged at or after it by the
        interrupted session (torch's ``purge_step``), so every episode is on the axis once."""
        super().__init__(folder)
        self.steps_per_episode = steps_per_episode
        if purge_from_episode is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer.close()
            self.writer = SummaryWriter(log_dir=folder, purge_step=purge_from_episode)

    def write(self, key_values, key_excluded, step: int = 0) -> None:
        renamed_values, renamed_excluded = {}, {}
        for key, value in key_values.items():
            if key.startswith("time/"):
                continue
            new = key
            for old, repl in TB_RENAMES:
                if key.startswith(old):
                    new = repl + key[len(old):]
                    break
            renamed_values[new], renamed_excluded[new] = value, key_excluded[key]
        super().write(renamed_values, renamed_excluded, int(step) // self.steps_per_episode)


def ended_episodes(ends: np.ndarray, infos: list[dict], layout: SeatLayout) -> list[dict[str, Any]]:
    """The episodes that ended with the last step: which copies ended is the VecEnv's
    ``episode_ends()`` (``ends``: the signal to act on, the same the budget, evaluation, QMIX and
    CR read); each one's summary, for the logs, rides in its copy's first row's info."""
    if not ends.any():
        return []
    return [infos[layout.first_row(int(c))]["episode_metrics"] for c in np.flatnonzero(ends)]


class TrainingDiverged(RuntimeError):
    """The model's weights are no longer finite numbers: training cannot go on meaningfully."""


def check_finite(model, episodes: int) -> None:
    """Raise :class:`TrainingDiverged` when any weight of ``model``'s policy is NaN or inf (a
    reward of 1e300 once ended a run with NaN weights and exit code 0)."""
    import torch as th

    with th.no_grad():
        if all(bool(th.isfinite(p).all()) for p in model.policy.parameters()):
            return
    raise TrainingDiverged(f"training diverged by episode {episodes}: the policy's weights are no longer "
                           "finite (NaN or inf). Rewards too large for float32 returns are the usual cause: "
                           "scale them (--set normalize_reward=true, or your reward's own scale)")


class EpisodeLogger(BaseCallback):
    """Logs every finished episode and shows a progress bar over the episode budget."""

    def __init__(self, run_dir: Path, total_episodes: int, start_episode: int,
                 hyperparams_text: str, show_progress: bool = True, tracker=None) -> None:
        """``tracker``: also gets every episode's row (:mod:`sb3_diffrew.trackers`)."""
        super().__init__()
        self.run_dir, self.tracker = Path(run_dir), tracker
        self.total_episodes = total_episodes
        self.episodes = start_episode
        self.hyperparams_text = hyperparams_text
        self.show_progress = show_progress
        self._csv_fields: list[str] | None = None
        self.bar = None
        self._layout: SeatLayout | None = None

    def _on_training_start(self) -> None:
        # The SB3 logger's own writer: one writer, one event file per session in tb/.
        self.writer = next(fmt.writer for fmt in self.model.logger.output_formats
                           if isinstance(fmt, TensorBoardOutputFormat))
        if self.episodes == 0:
            self.writer.add_text("hyperparameters", self.hyperparams_text)
        self.bar = tqdm(total=self.total_episodes, initial=self.episodes, unit="ep",
                        desc="training", disable=not self.show_progress, dynamic_ncols=True)
        self._clock = (time.perf_counter(), self.num_timesteps)
        self._start = self._clock[0]
        self._rate = float("nan")

    def _on_step(self) -> bool:
        if self._layout is None:  # once: a lookup through SB3's wrappers costs much of a step's bookkeeping
            self._layout = SeatLayout.of(self.training_env)
            self._episode_ends = self.training_env.episode_ends
        ended = False
        for summary in ended_episodes(self._episode_ends(), self.locals["infos"], self._layout):
            self._log(summary, self.episodes + 1)
            self.episodes += 1  # after its row: an interrupt never counts an episode without one
            self.bar.update(1)
            ended = True
        if ended:
            check_finite(self.model, self.episodes)
        # the budget is episodes: stop there, even inside a rollout of several episodes
        return self.episodes < self.total_episodes

    def _log(self, s: dict[str, Any], episode: int) -> None:
        now, steps = time.perf_counter(), self.num_timesteps
        if steps > self._clock[1]:  # copies finishing in the same step share one rate
            # seat-decisions -> simulation steps (what a user waits for)
            per_step = getattr(self.training_env, "decision_interval", 1) / self.training_env.n_seats
            self._rate = (steps - self._clock[1]) * per_step / max(now - self._clock[0], 1e-9)
            self._clock = (now, steps)
        env_steps_per_s = self._rate
        row = {"episode": episode, "timesteps": steps, "time_s": now - self._start,
               "team_return": s["team_return"], "occupied_share": s["occupied_share"],
               "unseated_share": s["unseated_share"],
               "uncontrolled_share": s.get("uncontrolled_share", 0.0), "sumo_restarts": s["sumo_restarts"],
               "env_steps_per_s": env_steps_per_s}
        row.update({f"reward_{k}": v for k, v in s["components"].items()})
        row.update({k: s["metrics"][k] for k in (*METRIC_NAMES, "collisions")})
        w, ep = self.writer, episode
        w.add_scalar("charts/team_return", s["team_return"], ep)
        # CR's return with the centering added back, comparable with GR (paper, Figure 3).
        w.add_scalar("charts/base_return", s["team_return"] - s["components"].get("centering", 0.0), ep)
        for name, value in s["components"].items():
            w.add_scalar(f"charts/reward/{name}", value, ep)
        w.add_scalar("charts/occupied_share", s["occupied_share"], ep)
        w.add_scalar("charts/unseated_share", s["unseated_share"], ep)
        w.add_scalar("charts/uncontrolled_share", s.get("uncontrolled_share", 0.0), ep)
        w.add_scalar("charts/sumo_restarts", s["sumo_restarts"], ep)
        w.add_scalar("charts/env_steps_per_s", env_steps_per_s, ep)
        # SB3's and rl-zoo's names for the same, so their dashboards and scripts find them
        # (their ep_rew_mean is a mean over the last 100 episodes; this is the episode's own)
        w.add_scalar("rollout/ep_rew_mean", s["team_return"], ep)
        w.add_scalar("time/fps", env_steps_per_s, ep)
        for name in (*METRIC_NAMES, "collisions"):
            value = s["metrics"][name]
            if not math.isnan(value):
                w.add_scalar(f"metrics/{name}", value, ep)
        for name, value in s.get("reward_state", {}).items():  # CR's estimate (not its window)
            if isinstance(value, (int, float)):
                w.add_scalar(f"charts/reward_state/{name}", value, ep)
        self._append_csv(row)
        if self.tracker is not None:
            self.tracker.log(row, episode)
        self.bar.set_postfix(ret=f"{s['team_return']:.3g}",
                             succ=f"{s['metrics']['success_rate']:.0f}%", refresh=False)

    def _append_csv(self, row: dict[str, Any]) -> None:
        """One row, written by one ``write`` call (an interrupt cannot leave half a row). A
        column first seen later (reward components, when the first episodes had no CAV)
        extends the header: the file is rewritten once with it, earlier rows blank there."""
        path = self.run_dir / "progress.csv"
        if self._csv_fields is None:
            self._csv_fields = _csv_header(path)
            if self._csv_fields is None:
                self._csv_fields = list(row)
                _write_csv(path, self._csv_fields, [])
        new = [k for k in row if k not in self._csv_fields]
        if new:
            with open(path, newline="") as fh:
                old = list(csv.DictReader(fh))
            self._csv_fields += new
            _write_csv(path, self._csv_fields, old)
        line = io.StringIO()
        csv.DictWriter(line, self._csv_fields, extrasaction="ignore").writerow(row)
        write_inside(self.run_dir, path.name, line.getvalue(), append=True)  # one write call

    def _on_training_end(self) -> None:
        if self.bar is None:  # already closed (normal end, then the trainer's finally)
            return
        self.bar.close()
        self.bar = None
        self.writer.flush()


def _csv_header(path: Path) -> list[str] | None:
    if not path.exists() or not path.stat().st_size:
        return None
    with open(path, newline="") as fh:
        return next(csv.reader(fh), None)


def _write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    """The whole file, written inside its folder at that moment (``write_inside``)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_inside(path.parent, path.name, text.getvalue())


class CheckpointSaver(BaseCallback):
    """Every ``every`` episodes: the model, the learner-side reward state (CR's centering,
    MAPPO's return scaling) in the checkpoint's ``.json``, and (DQN, or asked for) the replay
    buffer."""

    def __init__(self, run_dir: Path, every: int, logger_cb: EpisodeLogger, centering=None,
                 scaling=None, keep_replay: bool = False) -> None:
        super().__init__()
        self.run_dir, self.every, self.episode_log = Path(run_dir), every, logger_cb
        self.centering, self.scaling, self.keep_replay = centering, scaling, keep_replay
        self._last = logger_cb.episodes

    def _on_step(self) -> bool:
        if self.every > 0 and self.episode_log.episodes - self._last >= self.every:
            self.save(self.episode_log.episodes)
        return True

    def save(self, episodes: int) -> Path:
        self._last = episodes
        path = checkpoint_path(self.run_dir, episodes)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.keep_replay:  # before the model: a checkpoint never points at an older buffer
            save_replay(self.model.replay_buffer, self.run_dir / REPLAY_FILE)
        self.save_as(path, episodes)
        return path

    def save_as(self, path: Path, episodes: int, extra: dict[str, Any] | None = None) -> None:
        """The model at ``path`` (atomic), then its ``.json``: episodes, reward state, steps
        (and ``extra``, e.g. the evaluation score of ``best``)."""
        save_model(self.model, path)
        state = self.centering.get_reward_state() if self.centering is not None else {}
        scaling = self.scaling.get_reward_state() if self.scaling is not None else {}
        save_sidecar(path, {"episodes": episodes, "reward_state": state, "return_scaling": scaling,
                            "num_timesteps": int(self.model.num_timesteps), **(extra or {})})


EVAL_LOG = "eval_progress.csv"
EVAL_FIELDS = ("episodes", "success_rate", "collisions_per_cav", "lc_freq", "avg_speed", "team_return")


def selection_score(success: float, collisions: float, team_return: float,
                    bound: float | None) -> tuple[float, ...]:
    """What ``best`` maximises. ``bound`` None: success, then team return (a driver that
    collides can win). Otherwise evaluations within ``bound`` collisions per CAV come first,
    ranked by success, then fewer collisions, then return; outside it, fewer collisions first.
    NaN (no CAV ended) ranks lowest."""
    success = float(np.nan_to_num(success, nan=-1.0))
    collisions = float(np.nan_to_num(collisions, nan=math.inf))
    if bound is None:
        return (success, team_return)
    if collisions <= bound:
        return (1.0, success, -collisions, team_return)
    return (0.0, -collisions, success, team_return)


class GreedyEvaluator(BaseCallback):
    """Every ``every`` episodes, ``n_episodes`` greedy episodes on ``venv`` (a separate env
    process, owned by the caller), each time from the same SUMO seed ``seed``, so every
    checkpoint drives the same traffic; keeps ``best`` by :func:`selection_score` (success
    among evaluations within ``collision_bound``) and logs each evaluation to
    ``eval_progress.csv``. The score is saved beside ``best`` (its ``.json``) and read back, so
    a resumed run replaces ``best`` only with a better model."""

    def __init__(self, run_dir: Path, venv, every: int, n_episodes: int,
                 logger_cb: EpisodeLogger, saver: CheckpointSaver, seed: int | None = None,
                 collision_bound: float | None = None) -> None:
        super().__init__()
        self.saver = saver
        self.run_dir, self.venv, self.every, self.n_episodes = Path(run_dir), venv, every, n_episodes
        self.seed, self.collision_bound = seed, collision_bound
        self.episode_log = logger_cb
        self._last = logger_cb.episodes
        self.best: tuple[float, ...] = _saved_score(self.run_dir / f"best{MODEL_SUFFIX}", collision_bound)

    def _on_step(self) -> bool:
        if self.every > 0 and self.episode_log.episodes - self._last >= self.every:
            self.evaluate()
        return True

    def evaluate(self) -> dict[str, float]:
        self._last = self.episode_log.episodes
        own = unwrap_vec_wrapper(self.venv, VecRewardCentering)
        if own is not None and self.saver.centering is not None:  # CR: the estimate so far, frozen
            own.set_reward_state(self.saver.centering.get_reward_state())
        from .evaluation import run_episodes

        if self.seed is not None:
            self.venv.seed(self.seed)  # the same traffic for every checkpoint
        result = run_episodes(self.model, self.venv, self.n_episodes)
        metrics, mean_return = result.metrics, result.mean_return
        w, ep = self.episode_log.writer, self.episode_log.episodes
        w.add_scalar("eval/team_return", mean_return, ep)
        for name in METRIC_NAMES:
            if not math.isnan(metrics[name]):
                w.add_scalar(f"eval/{name}", metrics[name], ep)
        self._log(ep, metrics, mean_return)
        score = selection_score(metrics["success_rate"], metrics["collisions_per_cav"], mean_return,
                                self.collision_bound)
        if score > self.best:
            self.best = score
            best = self.run_dir / f"best{MODEL_SUFFIX}"
            sidecar = {"success_rate": float(np.nan_to_num(metrics["success_rate"], nan=-1.0)),
                     "collisions_per_cav": float(metrics["collisions_per_cav"]),
                     "team_return": float(mean_return), "eval_episodes": self.n_episodes,
                     "collision_bound": self.collision_bound}
            # the sidecar holds finite numbers only: no CAV ended (NaN) or no bound (None) is left out
            self.saver.save_as(best, ep, {"score": {k: v for k, v in sidecar.items()
                                                    if v is not None and math.isfinite(v)}})
        return metrics

    def _log(self, episodes: int, metrics: dict[str, float], mean_return: float) -> None:
        """One row per evaluation (rows past a resumed checkpoint are trimmed like progress.csv)."""
        values = {**metrics, "episodes": episodes, "team_return": mean_return}
        head = "" if (self.run_dir / EVAL_LOG).exists() else ",".join(EVAL_FIELDS) + "\n"
        write_inside(self.run_dir, EVAL_LOG, head + ",".join(str(values[k]) for k in EVAL_FIELDS) + "\n",
                     append=True)


def _saved_score(best: Path, bound: float | None) -> tuple[float, ...]:
    """The score saved beside ``best`` (a run resumed), or minus infinity (none yet)."""
    from .run import load_sidecar

    try:
        score = load_sidecar(best).get("score") if best.exists() else None
        if not score:
            return (-math.inf,)
        return selection_score(float(score["success_rate"]),
                               float(score.get("collisions_per_cav", math.inf if bound is not None else 0)),
                               float(score["team_return"]), bound)
    except (ValueError, TypeError, KeyError):  # an unreadable score: any evaluation beats it
        return (-math.inf,)


class VideoRecorder(BaseCallback):
    """Every ``every`` episodes, one greedy episode on ``venv`` (the evaluation's env, drawn as
    ``rgb_array``) from SUMO seed ``seed``, written to ``videos/ep_<episodes>.mp4`` in the run
    folder and to TensorBoard (``eval/drive``, an animated image)."""

    def __init__(self, run_dir: Path, venv, every: int, logger_cb: EpisodeLogger, seed: int,
                 episode_steps: int, fps: float) -> None:
        super().__init__()
        self.run_dir, self.venv, self.every, self.seed = Path(run_dir), venv, every, seed
        self.episode_log, self.episode_steps, self.fps = logger_cb, episode_steps, fps
        self._last = logger_cb.episodes

    def _on_step(self) -> bool:
        if self.every > 0 and self.episode_log.episodes - self._last >= self.every:
            self.record()
        return True

    def record(self) -> Path:
        from .evaluation import run_episodes
        from .video import tensorboard_video, titled, write_frames

        self._last = ep = self.episode_log.episodes
        frames: list = []
        self.venv.seed(self.seed)
        run_episodes(self.model, self.venv, 1, frames=frames, max_frames=self.episode_steps)
        folder = self.run_dir / "videos"
        folder.mkdir(exist_ok=True)
        frames = titled(frames, f"{self.run_dir.name}: after episode {ep}, greedy, seed {self.seed}")
        path = write_frames(folder / f"ep_{ep:07d}.mp4", frames, self.fps)
        tensorboard_video(self.episode_log.writer, "eval/drive", frames, self.fps, ep)
        return path

