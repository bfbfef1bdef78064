"""Greedy evaluation of a trained model: trials x episodes, the paper's metrics table."""

from __future__ import annotations

import inspect
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from envs.registry import scenario_of

from .algos import default_hyperparams, load_model_file, make_algo_env
from .common.layout import SeatLayout
from .common.safe_files import write_inside
from .common.threads import torch_threads
from .metrics import METRIC_LABELS, METRIC_NAMES, OBJECTIVE_METRICS, MetricsAccumulator
from .persistence import UnsafeOrUnreadableModel
from .run import (
    EVAL_DIR,
    RunConfig,
    check_no_symlinks,
    eval_protocol,
    eval_setting,
    find_run_dir,
    latest_checkpoint,
    load_config,
    load_sidecar,
    named_model,
    protocol_dir,
    validate_loaded,
)
from .settings import setting_id, setting_label
from .vec.vec_env import make_vec_env
from .video import write_frames

if TYPE_CHECKING:
    import pandas as pd


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or made for another env configuration."""


def resolve_models(target: Path) -> tuple[Path, list[Path]]:
    """(run folder, model files) for a run folder (``best`` and ``final``, those that exist;
    else the latest checkpoint) or a file."""
    run_dir, first = resolve_checkpoint(target)
    if Path(target).is_file():
        return run_dir, [first]
    named = [p for p in (named_model(run_dir, "best"), named_model(run_dir, "final")) if p is not None]
    return run_dir, named or [first]


def resolve_checkpoint(target: Path) -> tuple[Path, Path]:
    """(run folder, model file) for a run folder (best, else final, else latest) or a file."""
    target = Path(target)
    if not target.exists():
        raise CheckpointError(f"{target} does not exist: give a run folder or a checkpoint .safetensors")
    run_dir = find_run_dir(target)
    if target.is_file():
        return run_dir, target
    for name in ("best", "final"):
        path = named_model(run_dir, name)
        if path is not None:
            return run_dir, path
    latest = latest_checkpoint(run_dir)
    if latest is None:
        raise CheckpointError(f"{run_dir} holds no model "
                              "(best.safetensors, final.safetensors or checkpoints/)")
    return run_dir, latest


def load_checked_model(cfg: RunConfig, path: Path, venv):
    """The model at ``path`` rebuilt for the VecEnv it will drive (nothing is unpickled)."""
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    try:
        model = load_model_file(cfg.algo, path, venv, hp, venv.episode_steps, venv.n_seats,
                                cfg.seed, "cpu")
    except UnsafeOrUnreadableModel as err:
        raise CheckpointError(f"cannot load {cfg.algo} checkpoint {path}: {err}") from err
    return model


def open_model(cfg: RunConfig, path: Path, env_cfg: Any = None):
    """(VecEnv, model): the model at ``path`` on one env copy in this process, as it drives in
    evaluation (``env_cfg``: another scenario than the run's own). The VecEnv is closed if the
    model cannot be loaded."""
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    venv = make_algo_env(cfg.algo, hp, cfg.scenario if env_cfg is None else env_cfg, cfg.reward,
                         cfg.reward_settings, 1, cfg.n_seats, env_in_learner=True,
                         reward_state=load_sidecar(path).get("reward_state"), training=False,
                         decision_interval=cfg.decision_interval, seat_order=cfg.seat_order,
                         horizon=cfg.horizon)
    try:
        return venv, load_checked_model(cfg, path, venv)
    except CheckpointError:
        venv.close()
        raise


@dataclass
class TrialResult:
    metrics: dict[str, float]
    mean_return: float


def run_episodes(model, venv, episodes: int, deterministic: bool = True,
                 frames: list | None = None, max_frames: int = 0,
                 progress: tqdm | None = None) -> TrialResult:
    """Roll ``model`` out on ``venv`` until ``episodes`` episodes ended (over all copies).

    The one rollout loop: training-time evaluation and ``evaluate.py`` both use it."""
    obs = venv.reset()
    acc = MetricsAccumulator(venv.step_length)
    returns: list[float] = []
    state, starts = None, np.ones(venv.num_envs, dtype=bool)
    # the masks for models that take them (ours, sb3-contrib's MaskablePPO); stock DQN does not
    takes_masks = "action_masks" in inspect.signature(model.predict).parameters
    while len(returns) < episodes:
        masks = {"action_masks": venv.action_masks()} if takes_masks else {}
        actions, state = model.predict(obs, state=state, episode_start=starts,
                                       deterministic=deterministic, **masks)
        obs, _, starts, infos = venv.step(actions)
        if frames is not None and len(frames) < max_frames:
            frames.extend(f for f in venv.get_images() if f is not None)
        for c in np.flatnonzero(venv.episode_ends()):  # the summary rides in the copy's first row
            summary = infos[SeatLayout.of(venv).first_row(int(c))]["episode_metrics"]
            returns.append(summary["team_return"])
            acc.merge_raw(summary["raw_metrics"])
            if progress is not None:
                progress.update(1)
    return TrialResult(acc.summary(), float(np.mean(returns)))


CLIP_SECONDS = 30.0  # of driving in an evaluation's video


def decision_seconds(venv) -> float:
    """Seconds of driving between two decisions of ``venv`` (a frame is drawn at each)."""
    return float(venv.step_length) * int(getattr(venv, "decision_interval", 1))


def run_trials(model, venv, trials: int, episodes: int, seed: int, deterministic: bool = True,
               frames: list | None = None, desc: str = "evaluating",
               show_progress: bool = True) -> list[TrialResult]:
    """The protocol: ``trials`` trials (SUMO restarted with seed + trial) of ``episodes``
    episodes of continuing traffic; frames of trial 1 if asked for."""
    results = []
    bar = tqdm(total=trials * episodes, unit="ep", desc=desc, disable=not show_progress)
    try:
        for trial in range(trials):
            venv.seed(seed + trial)
            results.append(run_episodes(model, venv, episodes, deterministic,
                                        frames=frames if trial == 0 else None,
                                        max_frames=max(1, round(CLIP_SECONDS / decision_seconds(venv))),
                                        progress=bar))
    finally:
        bar.close()
        venv.close()
    return results


def table_row(label: dict[str, Any], env_cfg: Any, trials: int, episodes: int,
              results: list[TrialResult], mode: str) -> dict[str, Any]:
    row: dict[str, Any] = {**label, "penetration": env_cfg.penetration,
                           "flow_per_lane": env_cfg.flow_per_lane, "trials": trials,
                           "episodes": episodes, "mode": mode}
    for name in (*METRIC_NAMES, *OBJECTIVE_METRICS):
        values = np.array([r.metrics[name] for r in results], dtype=float)
        row[f"{name}_mean"] = float(np.nanmean(values)) if np.isfinite(values).any() else math.nan
        row[f"{name}_std"] = float(np.nanstd(values)) if np.isfinite(values).any() else math.nan
    row["return_mean"] = float(np.mean([r.mean_return for r in results]))
    return row


def evaluate_run(target: Path, trials: int = 3, episodes: int = 20, seed: int = 1000,
                 env_overrides: dict[str, Any] | None = None, recordings: Sequence[Path] = (),
                 gui: bool = False, show_progress: bool = True,
                 deterministic: bool = True, profile: str | None = None,
                 num_threads: int | None = 1) -> dict[str, Any]:
    """Evaluate one run; returns its table row (means and stds over trials). ``profile``:
    evaluate in that profile's scenario (at the run's penetration) instead of the run's own.
    ``num_threads``: torch intra-op threads while it evaluates (None: as they are). One copy's
    forward passes are small: a second thread only waits for a busy core
    (``benchmarks/eval_threads.py``)."""
    with torch_threads(num_threads):
        return _evaluate_run(target, trials, episodes, seed, env_overrides, recordings, gui,
                             show_progress, deterministic, profile)


def _evaluate_run(target: Path, trials: int, episodes: int, seed: int,
                  env_overrides: dict[str, Any] | None, recordings: Sequence[Path], gui: bool,
                  show_progress: bool, deterministic: bool, profile: str | None) -> dict[str, Any]:
    run_dir, path = resolve_checkpoint(target)
    check_no_symlinks(run_dir)  # its eval/ is written: never through a planted link
    cfg = load_config(run_dir)
    validate_loaded(cfg, run_dir)
    env_cfg = cfg.scenario if profile is None else \
        scenario_of(cfg.scenario).config(profile, penetration=cfg.scenario.penetration)
    env_cfg = env_cfg.replace(**(env_overrides or {}))
    if gui:
        env_cfg = env_cfg.replace(render_mode="human", backend="traci")
    elif recordings:
        env_cfg = env_cfg.replace(render_mode="rgb_array")
    venv, model = open_model(cfg, path, env_cfg)
    frames: list[np.ndarray] | None = [] if recordings else None
    results = run_trials(model, venv, trials, episodes, seed, deterministic, frames,
                         f"evaluating {run_dir.name}", show_progress)
    mode = "greedy" if deterministic else "stochastic"

    # the run's own scenario is named by its setting (profile + what it changes), another by its profile
    row = table_row({"run": run_dir.name, "checkpoint": str(path), "model": path.stem, "algo": cfg.algo,
                     "reward": cfg.reward, "trained_profile": setting_label(cfg),
                     "profile": profile or setting_label(cfg)}, env_cfg, trials, episodes, results, mode)
    # One folder per setting: a side evaluation (another penetration, density, profile, or
    # sampled actions) never replaces the run's own, which the report and the sweep read.
    setting = run_dir / EVAL_DIR / eval_setting(mode, profile or cfg.profile, env_cfg.penetration,
                                                env_cfg.flow_per_lane)
    # and one per protocol: other trials, episodes or seeds go beside the first one's tables
    folder = protocol_dir(setting, trials, episodes, seed)
    if folder != setting:
        print(f"note: {setting} holds an evaluation of another protocol {eval_protocol(setting)} (trials, "
              f"episodes, seed); this one is kept in {folder}", file=sys.stderr)
    row["tables"] = str(folder)
    write_tables(folder, [row])
    write_trials(folder, row, results, seed)
    title = (f"{run_dir.name}: {path.stem}, {cfg.algo} + {cfg.reward}, "
             f"{100 * env_cfg.penetration:g} % CAVs, {mode}, trial seed {seed}")
    for out in recordings if frames else ():  # after the tables: a failing video never loses them
        # a frame per decision, played in real time
        write_frames(out, frames or [], fps=1.0 / (env_cfg.step_length * cfg.decision_interval), title=title)
    return row


class KeepPolicy:
    """The scenario's keep action for every CAV (the highway's keep speed, hold lane): what a
    policy that learned nothing about lanes does."""

    def __init__(self, keep_action: int) -> None:
        self.keep_action = keep_action

    def predict(self, obs, state=None, episode_start=None, deterministic=True, action_masks=None):
        return np.full(len(obs), self.keep_action), None


class RandomLegalPolicy:
    """Uniform over the legal actions of each CAV."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, obs, state=None, episode_start=None, deterministic=True, action_masks=None):
        return np.array([self.rng.choice(np.flatnonzero(m)) for m in action_masks]), None


REFERENCE_POLICIES = ("keep", "random", "sumo", "sumo_own_route")


def evaluate_reference(policy: str, env_cfg: Any, trials: int = 3, episodes: int = 20,
                       seed: int = 1000, show_progress: bool = True,
                       profile: str = "paper") -> dict[str, Any]:
    """A reference policy through the same protocol and table (no run folder): ``keep``,
    ``random``, ``sumo`` (SUMO's Krauss and LC2013 drive the CAVs on the learned CAVs' task:
    the same exit rule and acceleration bounds) or ``sumo_own_route`` (SUMO's driver with its
    objective's route and SUMO's own acceleration limits). Every
    CAV gets a seat (``n_seats = n_slots``), so the policy drives all of them."""
    if policy not in REFERENCE_POLICIES:
        raise ValueError(f"--policy {policy!r} is unknown: allowed are {REFERENCE_POLICIES}")
    if policy.startswith("sumo"):  # sumo: the learned CAVs' task; sumo_own_route: SUMO's own
        env_cfg = env_cfg.replace(cav_control="sumo",
                                  sumo_task="own_route" if policy == "sumo_own_route" else "same")
    venv = make_vec_env(env_cfg, "dr", n_seats=env_cfg.n_slots, env_in_learner=True)
    agent = RandomLegalPolicy(seed) if policy == "random" else KeepPolicy(scenario_of(env_cfg).keep_action)
    results = run_trials(agent, venv, trials, episodes, seed, desc=f"reference {policy}",
                         show_progress=show_progress)
    return table_row({"run": f"reference:{policy}", "checkpoint": "", "model": "", "algo": policy,
                      "reward": "-", "trained_profile": "-", "profile": profile}, env_cfg, trials,
                     episodes, results, "reference")


def setting_notes(rows: list[dict[str, Any]]) -> list[str]:
    """One line per setting a table names by its short name: what that setting changes."""
    labels = dict.fromkeys(str(r.get("profile", "paper")) for r in rows)
    return [f"{setting_id(label)}: {label}" for label in labels if " + " in label]


def table_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Tables 3-5 layout: one row per run, metrics as mean +- std across trials."""
    import pandas as pd  # here, not at import: training's evaluation would hold it (benchmarks/memory.py)

    out = []
    for r in rows:
        line = {"Algo": r["algo"], "Model": r.get("model") or "-",
                "Pene. Rate": f"{100 * r['penetration']:.0f}%",
                "Rew. Fn.": r["reward"].upper(), "Profile": setting_id(str(r.get("profile", "paper"))),
                "Actions": r.get("mode", "greedy")}
        for name in METRIC_NAMES:
            digits = 4 if name == "lc_per_step" else 2  # per step: 0.0080, not 0.01
            line[METRIC_LABELS[name]] = f"{r[f'{name}_mean']:.{digits}f}±{r[f'{name}_std']:.{digits}f}"
        out.append(line)
    return pd.DataFrame(out)


def write_trials(folder: Path, row: dict[str, Any], results: list[TrialResult], seed: int) -> None:
    """One line per trial (``eval/trials.csv``): what a report needs to aggregate over seeds
    and trials (mean +- std, intervals over seeds)."""
    import pandas as pd

    lines = [{"run": row["run"], "checkpoint": row["checkpoint"], "model": row["model"], "algo": row["algo"],
              "reward": row["reward"], "penetration": row["penetration"],
              "flow_per_lane": row["flow_per_lane"], "mode": row["mode"], "trial": i,
              "trial_seed": seed + i, "episodes": row["episodes"], **r.metrics,
              "return": r.mean_return} for i, r in enumerate(results)]
    frame = pd.DataFrame(lines)
    path = folder / "trials.csv"
    if path.exists():  # the other model's trials (best beside final) stay
        try:
            old = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            old = pd.DataFrame()
        if "model" in old.columns:
            frame = pd.concat([old[old["model"] != row["model"]], frame], ignore_index=True)
    write_inside(folder.parent.parent, Path(folder.parent.name) / folder.name / "trials.csv",
                 frame.to_csv(index=False))


def write_tables(folder: Path, rows: list[dict[str, Any]]) -> None:
    """``metrics.csv`` and ``metrics.md`` of one setting: these rows, and the rows of other
    models (a checkpoint evaluated alone) kept from before."""
    import pandas as pd

    path = folder / "metrics.csv"
    if path.exists():
        try:
            old = pd.read_csv(path).to_dict("records")
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            old = []
        new = {(r["run"], str(r.get("model") or "")) for r in rows}
        kept = [r for r in old if (r.get("run"), "" if pd.isna(r.get("model")) else str(r.get("model")))
                not in new and not str(r.get("run", "")).startswith("reference:")]
        models = [r for r in rows if not str(r["run"]).startswith("reference:")]
        rows = [*models, *kept, *(r for r in rows if str(r["run"]).startswith("reference:"))]
    notes = "".join(f"\n- {line}" for line in setting_notes(rows))
    # the run folder's eval/<setting>/: written so that a link planted meanwhile is replaced,
    # never written through (the run folder itself was checked when the command started)
    root, rel = folder.parent.parent, Path(folder.parent.name) / folder.name
    write_inside(root, rel / "metrics.csv", pd.DataFrame(rows).to_csv(index=False))
    write_inside(root, rel / "metrics.md", table_frame(rows).to_markdown(index=False) + "\n" + notes
                 + ("\n" if notes else ""))
