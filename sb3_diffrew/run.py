"""A training run's resolved configuration and its folder on disk.

``runs/<algo>_<reward>_p<pen>_s<seed>_<time>/`` holds ``config.yaml`` (everything needed to
rebuild the env and the model), ``command.txt`` (every command that wrote to the run),
``tb/`` (TensorBoard events), ``checkpoints/`` (periodic, with their reward state),
``best.safetensors``, ``final.safetensors`` (no pickle: see ``persistence``) and
``progress.csv`` (one row per training episode).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shlex
import stat
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from envs.highway.config import HighwayConfig
from envs.registry import DEFAULT_ENV_ID, check_env_id, scenario

from .rewards import RewardConfig, reward_label
from .vec.seats import SeatConfig

CONFIG_FILE = "config.yaml"
CHECKPOINT_DIR = "checkpoints"
EVAL_DIR = "eval"
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")  # run names: no shell, CSV or path syntax


# SUMO and NumPy take 32-bit seeds; the toolkit derives others from the run's (evaluation
# + 10000, each env copy, a resume + its episode count, SUMO restarts): headroom for them.
MAX_SEED = 2**30


def check_seed(seed: int, flag: str = "--seed") -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"{flag}={seed!r} is out of range: allowed is 0..{MAX_SEED} (SUMO and NumPy take "
                         "32-bit seeds, and evaluation, env copies and resumes derive seeds from it)")


def validate_loaded(cfg: RunConfig, run_dir: Path) -> None:
    """A config.yaml read back gets the checks a command line gets (it may come from anyone):
    ValueError naming the file, the value and what is allowed."""
    from .algos import check_hyperparams, check_vec_env, entry
    from .rewards import check_reward, check_reward_origin

    where = str(Path(run_dir) / CONFIG_FILE)
    try:
        entry(cfg.algo)
        check_env_id(cfg.env_id)  # load_config checked a module:id's origin
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    try:
        check_reward_origin(cfg.reward, run_dir)  # never code that came with the folder
        check_reward(cfg.reward)  # a user's reward is imported from its recorded path
        check_hyperparams(cfg.algo, cfg.hyperparams)
        check_seed(cfg.seed, "seed")
        check_vec_env(cfg.vec_env, cfg.algo, cfg.reward)
        cfg.seats.for_env(cfg.scenario)
        check_run_horizon(cfg.horizon, cfg.algo, cfg.vec_env)
        if cfg.vec_env == "supersuit" and cfg.n_seats != cfg.scenario.n_slots:
            raise ValueError(f"n_seats={cfg.n_seats!r} with vec_env supersuit: its rows are the env's "
                             f"{cfg.scenario.n_slots} slots (n_seats must be env.n_slots)")
        check_collision_bound(cfg.best_collision_bound)
        cfg.scenario, cfg.reward_settings  # noqa: B018 - their constructors validate every field
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None
    for name in ("episodes", "n_envs", "n_seats"):
        value = getattr(cfg, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{where}: {name}={value!r} must be an integer >= 1")


def check_run_horizon(horizon: str, algo: str, vec_env: str = "seats") -> None:
    """A horizon the algorithm and VecEnv can learn (``RunConfig.horizon``); ValueError if not."""
    from .algos import entry
    from .vec.seats import check_horizon as check

    check(horizon)
    allowed = entry(algo).horizons
    if horizon not in allowed:
        raise ValueError(f"horizon={horizon!r} with {algo}: it learns the team's value over the whole "
                         f"episode, so its horizon is {' or '.join(allowed)}")
    if vec_env == "supersuit" and horizon != "vehicle":
        raise ValueError(f"horizon={horizon!r} with --vec-env supersuit: a SuperSuit row's rewards stop "
                         "when its vehicle leaves (PettingZoo's recipe), so its horizon is vehicle")


def check_collision_bound(bound: float | None) -> None:
    if bound is None:
        return
    if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not 0 <= bound < math.inf:
        raise ValueError(f"best_collision_bound={bound!r} is not allowed: give collisions per CAV >= 0, "
                         "or null to pick best on success alone")


class UnsafeFolder(ValueError):
    """A run or sweep folder the toolkit refuses to write into (a symbolic link inside it)."""


def check_no_symlinks(folder: Path) -> None:
    """Refuse a run or sweep folder that is, or holds anywhere inside it, a symbolic link, a
    hard-linked file, or anything that is neither a regular file nor a folder (a named pipe,
    socket or device): the toolkit writes into these folders, and a link planted in an
    untrusted one would turn a write into an overwrite elsewhere (``eval/`` -> another folder,
    ``.lock`` -> a file to truncate); a named pipe would block the read that opens it. Every
    file the toolkit itself writes there is a regular file with one link, or a folder."""
    folder = Path(folder)
    if folder.is_symlink():
        raise UnsafeFolder(f"{folder} is a symbolic link (to {os.readlink(folder)}): refusing to write "
                           "through it; give the folder it points to, if you trust it")
    if not folder.exists():
        return
    for root, dirs, files in os.walk(folder):  # does not descend into linked folders
        for name in (*dirs, *files):
            path = Path(root) / name
            if path.is_symlink():
                raise UnsafeFolder(f"{path} is a symbolic link (to {os.readlink(path)}): refusing to write "
                                   f"into {folder}, which must hold only regular files and folders; "
                                   "remove the link if the folder is yours")
            if name in dirs:
                continue
            info = path.lstat()
            if not stat.S_ISREG(info.st_mode):
                raise UnsafeFolder(f"{path} is not a regular file (a pipe, socket or device): refusing to "
                                   f"use {folder}, which must hold only regular files and folders")
            if info.st_nlink > 1:
                raise UnsafeFolder(f"{path} is a hard link ({info.st_nlink} names for one file): a write "
                                   f"would change the other names too; refusing to use {folder}")


def check_run_name(name: str) -> None:
    """Run names become folder names, CSV cells and parts of printed commands: letters, digits
    and ``. _ + -`` only, not starting with a dot."""
    if not SAFE_NAME.fullmatch(name or "") or name in (".", ".."):
        raise ValueError(f"--run-name={name!r} is not allowed: use letters, digits and . _ + - "
                         "(not first), e.g. mappo_dr_try1; runs are written inside --run-dir")


# config.yaml's layout. 0 (no ``config_version`` in the file): written before the version was
# recorded, read through ``upgrade_legacy``; a later layout adds its step to ``upgrade``.
CONFIG_VERSION = 1


@dataclass
class RunConfig:
    config_version: int = CONFIG_VERSION
    """The layout this file was written in (``CONFIG_VERSION``); older ones are upgraded on reading."""
    algo: str = "mappo"  # sb3_diffrew.algos.DEFAULT_ALGO (tested to agree)
    reward: str = "dr"
    profile: str = "paper"
    env_id: str = DEFAULT_ENV_ID
    """The scenario (``envs.registry``): its config type reads ``env``, its factory makes the env."""
    seed: int = 0
    episodes: int = 2000
    """The training budget in episodes (the budget of docs/learning.md's 3-seed comparisons)."""
    n_envs: int = 4
    n_seats: int = SeatConfig.n_seats
    device: str = "cpu"
    checkpoint_every: int = 50
    eval_every: int = 200
    eval_episodes: int = 20
    horizon: str = SeatConfig.horizon
    """What a leaving CAV's return runs to (``sb3_diffrew.vec.seats.HORIZONS``): ``team``, the team's
    reward to the team's episode end (the paper's team problem), or ``vehicle``, until it
    leaves. QMIX learns the team's value over the episode: ``team`` only."""
    best_collision_bound: float | None = 0.01
    """``best`` is the most successful training-time evaluation among those with at most this
    many collisions per CAV (none within it: the fewest collisions); None: success alone."""
    seat_order: str = SeatConfig.seat_order
    """How seats follow the CAVs (``sb3_diffrew.vec.seats.SEAT_ORDERS``): ``stable`` or the
    authors' ``position`` (re-sorted every step; looks like a bug, off in every profile)."""
    decision_interval: int = SeatConfig.decision_interval
    """Simulation steps per decision of the learner (1: the paper's decision every 0.1 s;
    k > 1: the action's lane change in the first of k steps, its speed action in all of them,
    beyond the paper; ``sb3_diffrew.vec.seats``)."""
    video_every: int = 0
    """Episodes between greedy clips in ``videos/`` and TensorBoard (0: none)."""
    vec_env: str = "seats"
    """``seats`` (this toolkit's VecEnv) or ``supersuit`` (PettingZoo's SB3 recipe, one row per
    env slot: ``sb3_diffrew.vec.supersuit``)."""
    env: dict[str, Any] = field(default_factory=dict)
    reward_config: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    schedule: dict[str, Any] = field(default_factory=dict)
    """What is learned per episode, resolved for ``n_envs`` (``algos.resolved_schedule``);
    written for the reader, recomputed from the above whenever the run starts or resumes."""

    @property
    def scenario(self) -> Any:
        """``env`` (config.yaml's fields of the scenario) as the validated config of ``env_id``."""
        return scenario(self.env_id).config_type.from_dict(self.env)

    @property
    def seats(self) -> SeatConfig:
        """The seat layer's settings (``n_seats``, ``decision_interval``, ``seat_order``,
        ``horizon``) as the checked SeatConfig."""
        return SeatConfig(self.n_seats, self.decision_interval, self.seat_order, self.horizon)

    @property
    def decisions_per_episode(self) -> int:
        """The learner's steps per episode (what the schedules count)."""
        return self.scenario.episode_steps // self.decision_interval

    @property
    def reward_settings(self) -> RewardConfig:
        """``reward_config`` (config.yaml's reward fields) as the validated RewardConfig."""
        return RewardConfig.from_dict(self.reward_config)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RunConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"unknown run config keys {sorted(unknown)}; allowed are {sorted(names)}")
        return cls(**values)


def default_run_name(cfg: RunConfig) -> str:
    pen = cfg.env.get("penetration", HighwayConfig().penetration)
    profile = "" if cfg.profile == "paper" else f"_{cfg.profile}"
    reward = reward_label(cfg.reward)
    # another scenario than the highway leads the name (a module path by its last id)
    env = "" if cfg.env_id == DEFAULT_ENV_ID else cfg.env_id.rpartition(":")[2] + "_"
    return f"{env}{cfg.algo}_{reward}{profile}_p{pen:g}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


# Fields added with the profiles whose default changed what older run folders did: a
# config.yaml without them meant these values.
LEGACY_ENV = {"depart_speed": None}
# QMIX hyperparameters renamed when the learner's rows became seats everywhere
LEGACY_HP_NAMES = {"slot_id": "seat_id", "mix_padded_slots": "mix_empty_seats"}


def upgrade_legacy(values: dict[str, Any]) -> dict[str, Any]:
    """A config.yaml written before the profiles, read as what it ran."""
    env = values.get("env")
    if isinstance(env, dict):
        for key, old in LEGACY_ENV.items():
            env.setdefault(key, old)
        if "seat_order" in env:  # a setting of the seat layer, once kept with the env's
            values.setdefault("seat_order", env.pop("seat_order"))
    # before the team horizon and the collision-aware best: what those runs did
    values.setdefault("horizon", "team" if values.get("algo") == "qmix" else "vehicle")
    values.setdefault("best_collision_bound", None)
    hp, copies = values.get("hyperparams"), values.get("n_envs", 1)
    if isinstance(hp, dict):
        for old, new in LEGACY_HP_NAMES.items():
            if old in hp:
                hp.setdefault(new, hp.pop(old))
    if isinstance(hp, dict) and isinstance(copies, int):
        _upgrade_schedule(values, hp, copies)
    reward = values.get("reward_config")
    if isinstance(reward, dict) and reward and "dr_arrival_lane" not in reward:
        # before the bumper-gap headway: dr_headway was front to front
        reward.setdefault("dr_arrival_lane", "post")
        if "dr_headway" in reward:
            length = (env or {}).get("cav_length", HighwayConfig().cav_length)
            reward["dr_headway"] = max(0.0, float(reward["dr_headway"]) - length)
    if isinstance(reward, dict) and reward and "cr_window" not in reward:
        reward.setdefault("cr_mode", "simple")  # the default before oracle centering
    if isinstance(reward, dict) and "dr_high_speed" in reward:  # a share of v_max, before
        share = reward.pop("dr_high_speed")
        limit = (env or {}).get("speed_limit", HighwayConfig().speed_limit)
        reward.setdefault("dr_keep_speed", share * limit)
        reward.setdefault("dr_keep_speed_on", "prev")
    return values


def _upgrade_schedule(values: dict[str, Any], hp: dict[str, Any], copies: int) -> None:
    """Schedules written per env copy or per vector step, before they were per episode or env
    step; MAPPO's critic as a hyperparameter, before the algorithm's name said it; the value
    methods' linear exploration, before the episodic one."""
    if "n_steps_episodes" in hp:
        hp["episodes_per_update"] = int(round(hp.pop("n_steps_episodes") * copies))
    if "train_freq" in hp:
        hp["train_freq_env_steps"] = int(hp.pop("train_freq")) * copies
    if "central_critic" in hp and values.get("algo") == "mappo":
        values["algo"] = "mappo" if hp.pop("central_critic") else "ippo"
    if values.get("algo") in ("madqn", "qmix"):
        hp.setdefault("epsilon_schedule", "linear")


def config_text(cfg: RunConfig) -> str:
    """``config.yaml``'s text (what ``--print-config`` prints and ``--config`` reads back)."""
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)


def save_config(run_dir: Path, cfg: RunConfig) -> None:
    from .common.safe_files import write_inside

    write_inside(run_dir, CONFIG_FILE, config_text(cfg))


def load_config(run_dir: Path) -> RunConfig:
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: {run_dir} is not a training run folder")
    from .common.safe_files import load_yaml_file

    values = load_yaml_file(path)  # a regular file, no aliases: ValueError naming it otherwise
    if not isinstance(values, dict):
        raise ValueError(f"{path} holds no run configuration (empty or not a mapping)")
    from .rewards import check_reward_origin

    try:
        cfg = RunConfig.from_dict(upgrade(values))
        # before anything resolves the scenario: a module:id is imported only from outside
        # run and sweep folders, as a user's reward
        check_reward_origin(cfg.env_id, Path(run_dir), "env")
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: {err}") from None
    return cfg


def upgrade(values: dict[str, Any]) -> dict[str, Any]:
    """A config.yaml's values in today's layout, by the version it was written in."""
    version = values.get("config_version", 0)
    if isinstance(version, bool) or not isinstance(version, int) or version < 0:
        raise ValueError(f"config_version={version!r} must be an integer >= 0")
    if version > CONFIG_VERSION:
        raise ValueError(f"config_version={version} was written by a newer sb3-diffrew (this one reads up to "
                         f"{CONFIG_VERSION}): upgrade sb3-diffrew to read it")
    if version < 1:
        values = upgrade_legacy(values)
    return {**values, "config_version": CONFIG_VERSION}


def lock_run_dir(run_dir: Path):
    """An exclusive lock on the run folder for this process's lifetime (close the returned
    file to release it); ValueError when another training holds it."""
    import fcntl

    # O_NOFOLLOW: a link planted as .lock is refused, never truncated through
    fd = os.open(Path(run_dir) / ".lock", os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    fh = os.fdopen(fd, "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise ValueError(f"run folder {run_dir} is in use by another training "
                         "(wait for it to end, or pick another --run-name)") from None
    return fh


def record_command(run_dir: Path, module: str, argv: list[str]) -> None:
    """Append the command that reproduces this step (``python -m <module> ...``: the same in a
    clone and in an installed package) to ``command.txt``."""
    fd = os.open(Path(run_dir) / "command.txt", os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o644)
    with os.fdopen(fd, "a") as fh:
        fh.write(shlex.join([sys.executable, "-m", module, *argv]) + "\n")


MODEL_SUFFIX = ".safetensors"  # every algorithm (sb3_diffrew.persistence)


def checkpoint_path(run_dir: Path, episodes: int) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / f"ep_{episodes:07d}{MODEL_SUFFIX}"


def checkpoints(run_dir: Path) -> list[Path]:
    """The run's periodic checkpoints, oldest first (temporary files of a save excluded)."""
    return sorted(p for p in (Path(run_dir) / CHECKPOINT_DIR).glob(f"ep_*{MODEL_SUFFIX}")
                  if ".tmp" not in p.name)


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = checkpoints(run_dir)
    return found[-1] if found else None


def eval_setting(mode: str, profile: str, penetration: float, flow_per_lane: float) -> str:
    """The name an evaluation is stored under, from its setting: ``greedy_paper_p0.5_f250``."""
    return f"{mode}_{profile}_p{penetration:g}_f{flow_per_lane:g}"


def own_eval_dir(run_dir: Path, cfg: RunConfig) -> Path:
    """Where the evaluation of the run's own setting (greedy, its profile, penetration and
    density) lives: what the report and the sweep read; side evaluations live beside it."""
    env = cfg.scenario
    return Path(run_dir) / EVAL_DIR / eval_setting("greedy", cfg.profile, env.penetration, env.flow_per_lane)


def eval_protocol(folder: Path) -> tuple[int, int, int] | None:
    """(trials, episodes, first trial seed) of the evaluation tables in ``folder`` (its
    ``trials.csv``), or None where there are none (or they cannot be read)."""
    import csv

    path = Path(folder) / "trials.csv"
    if not path.is_file():
        return None
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        model = rows[0].get("model", "")
        mine = [r for r in rows if r.get("model", "") == model]
        return len(mine), int(float(mine[0]["episodes"])), min(int(float(r["trial_seed"])) for r in mine)
    except (OSError, csv.Error, IndexError, KeyError, ValueError, UnicodeDecodeError):
        return None


def protocol_dir(folder: Path, trials: int, episodes: int, seed: int) -> Path:
    """Where an evaluation of this protocol is kept: ``folder`` when it is empty or holds the
    same protocol, else ``<folder>_t<trials>x<episodes>_s<seed>`` beside it, so an evaluation
    with other trials, episodes or seeds never replaces a table someone reads."""
    found = eval_protocol(folder)
    if found is None or found == (trials, episodes, seed):
        return Path(folder)
    return Path(folder).with_name(f"{Path(folder).name}_t{trials}x{episodes}_s{seed}")


def named_model(run_dir: Path, name: str) -> Path | None:
    """``best`` or ``final`` model file of a run."""
    path = Path(run_dir) / f"{name}{MODEL_SUFFIX}"
    return path if path.exists() else None


def save_sidecar(model_path: Path, data: dict[str, Any]) -> None:
    """Facts that travel with a checkpoint: episodes done, reward state (CR's estimate)."""
    from .common.safe_files import write_inside

    path = Path(model_path).with_suffix(".json")  # a link planted meanwhile is replaced, not written through
    write_inside(path.parent, path.name, json.dumps(data, indent=1))


SIDECAR_KEYS = {"episodes": int, "num_timesteps": int, "reward_state": dict, "return_scaling": dict,
                "score": dict}


def load_sidecar(model_path: Path) -> dict[str, Any]:
    """A checkpoint's ``.json`` ({} when there is none), checked: only known keys, of known
    types, counts >= 0, numbers finite; ValueError naming the file otherwise."""
    path = Path(model_path).with_suffix(".json")
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if not isinstance(data, dict) or set(data) - set(SIDECAR_KEYS):
        raise ValueError(f"{path}: not a checkpoint sidecar (allowed keys: {sorted(SIDECAR_KEYS)})")
    for key, kind in SIDECAR_KEYS.items():
        value = data.get(key)
        if value is None:
            continue
        if kind is int and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise ValueError(f"{path}: {key}={value!r} must be an integer >= 0")
        if kind is dict and (not isinstance(value, dict)
                             or not all(_finite_numbers(v) for v in value.values())):
            raise ValueError(f"{path}: {key} must map names to finite numbers")
    return data


def _finite_numbers(value: Any) -> bool:
    values = value if isinstance(value, list) else [value]
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)


def find_run_dir(path: Path) -> Path:
    """The run folder of a run folder or of a checkpoint inside one."""
    path = Path(path)
    for candidate in (path, *path.parents):
        if (candidate / CONFIG_FILE).exists():
            return candidate
    raise FileNotFoundError(f"no {CONFIG_FILE} found at or above {path}: not a training run")
