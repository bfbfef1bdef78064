"""Train shared-policy agents on the SUMO highway with a chosen reward.

    python train.py                                  # MAPPO + DR at 50 % penetration
    python train.py --algo madqn --reward cr --penetration 0.75 --episodes 2000
    python train.py --set learning_rate=1e-4 --set env.flow_per_lane=400 --set reward.dr_sigma=40
    python train.py --resume runs/mappo_dr_p0.5_s0_20261213-080000
    python train.py --profile authors --algo qmix     # the setting of the authors' code
    python train.py --config runs/RUN/config.yaml --seed 1   # another run's settings, another seed
    python train.py --algo ippo --print-config        # the resolved configuration, nothing run
    python train.py --algo ippo --vec-env supersuit   # through SuperSuit's vector env

Budgets and frequencies are in episodes (18 s = 180 decisions of one env copy).
"""

from __future__ import annotations

import argparse
import copy
import errno
import sys
from pathlib import Path
from typing import Any

import yaml

from envs.highway.sumo_backend import check_display
from envs.registry import DEFAULT_ENV_ID, check_env_id, env_ids, scenario
from sb3_diffrew.algos import (
    ALGO_NAMES,
    check_hyperparams,
    check_memory,
    check_vec_env,
    default_hyperparams,
    entry,
    profile_hyperparams,
    resolved_schedule,
)
from sb3_diffrew.common.safe_files import UnsafeWrite, load_yaml_file, load_yaml_text
from sb3_diffrew.configs import BUNDLED, bundled_config
from sb3_diffrew.profiles import PROFILE_NAMES, RUN_PROFILES, profile_settings
from sb3_diffrew.resources import Resources
from sb3_diffrew.rewards import REWARDS, RewardConfig, check_reward
from sb3_diffrew.rewards.wrappers import RewardError
from sb3_diffrew.run import (
    RunConfig,
    check_collision_bound,
    check_no_symlinks,
    check_run_horizon,
    check_run_name,
    check_seed,
    config_text,
    default_run_name,
    find_run_dir,
    load_config,
    lock_run_dir,
    record_command,
    save_config,
    validate_loaded,
)
from sb3_diffrew.trackers import TRACKERS, check_tracker
from sb3_diffrew.vec.seats import (
    HORIZONS,
    SEAT_ORDERS,
    SeatConfig,
    check_decision_interval,
    default_n_seats,
    seat_state_dim,
)
from sb3_diffrew.vec.stack import VEC_ENVS

DEFAULT_EPISODES = RunConfig().episodes  # one default budget, RunConfig's


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, argparse.ArgumentParser]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run = RunConfig()  # the run settings' defaults live in one place
    p.add_argument("--algo", choices=ALGO_NAMES, default=run.algo,
                   help="learning algorithm: " + "; ".join(f"{n}: {entry(n).doc}" for n in ALGO_NAMES))
    p.add_argument("--reward", default="dr",
                   help=f"reward function: {', '.join(sorted(REWARDS))}, or a function of yours as "
                        "module.path:function (called with the step record and the RewardConfig)")
    p.add_argument("--profile", choices=PROFILE_NAMES, default="paper",
                   help="settings profile: paper (the paper's text; the authors' code where it is "
                        "silent) or authors (what their released code ran); flags and --set override it")
    p.add_argument("--env", dest="env_id", default=DEFAULT_ENV_ID,
                   help=f"scenario: {', '.join(env_ids())}, or package.module:id for one that module "
                        "registers (envs.registry); its config fields are --set env.NAME=VALUE")
    p.add_argument("--penetration", type=float, default=None,
                   help="CAV share of inserted vehicles, in [0, 1] (default: the profile's, 0.5)")
    p.add_argument("--flow-per-lane", type=float, default=None,
                   help="inflow in veh/h/lane (default: the profile's: paper 250, authors 340)")
    p.add_argument("--episodes", type=int, default=None,
                   help=f"training budget in episodes (default {DEFAULT_EPISODES}; with --resume: "
                        "a new, longer budget)")
    p.add_argument("--seed", type=int, default=0, help="seed of SUMO, torch and numpy")
    p.add_argument("--n-envs", type=int, default=run.n_envs,
                   help="env copies (4 measured fastest on 2 cores): copy 0 steps in this process "
                        "while worker processes step the others")
    p.add_argument("--vec-env", choices=VEC_ENVS, default=run.vec_env,
                   help="seats: this toolkit's VecEnv (8 learner rows per copy, pipelined); "
                        "supersuit: PettingZoo's SB3 recipe through SuperSuit (one row per env slot; "
                        "ippo and madqn, not CR: docs/supersuit.md)")
    p.add_argument("--env-in-learner", action=argparse.BooleanOptionalAction, default=True,
                   help="step env copy 0 in the learner process while workers step the others "
                        "(faster on few cores); --no-env-in-learner puts every copy in a worker, so a "
                        "SUMO crash cannot take the learner down")
    p.add_argument("--env-in-workers", dest="env_in_learner", action="store_false",
                   help=argparse.SUPPRESS)  # the old name of --no-env-in-learner
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="cpu", help="torch device")
    p.add_argument("--num-threads", type=int, default=1,
                   help="torch intra-op threads of the learner (1 measured fastest on 2 cores: "
                        "more fight the env workers)")
    p.add_argument("--update-threads", type=int, default=None,
                   help="QMIX: torch threads during its updates, which the env copies wait out "
                        "(default 2 on any machine: the count changes float rounding, so the same "
                        "command gives the same run; MAPPO's and MADQN's updates stay on "
                        "--num-threads; measured in docs/training.md)")
    p.add_argument("--n-seats", type=int, default=None,
                   help="learner seats per env copy (rows the learner computes on; docs/vector-layer.md; "
                        "default: 8 up to 50 %% penetration, 20 above; authors profile: 25)")
    p.add_argument("--run-dir", type=Path, default=Path("runs"), help="folder of run folders")
    p.add_argument("--run-name", default=None,
                   help="run folder name (default: <algo>_<reward>_p<pen>_s<seed>_<time>)")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN", help="continue this run folder")
    p.add_argument("--checkpoint-every", type=int, default=run.checkpoint_every,
                   help="episodes between checkpoints (0: only at the end)")
    p.add_argument("--eval-every", type=int, default=run.eval_every,
                   help="episodes between greedy evaluations (0: off)")
    p.add_argument("--eval-episodes", type=int, default=run.eval_episodes,
                   help="episodes per greedy evaluation")
    p.add_argument("--seat-order", choices=SEAT_ORDERS, default=run.seat_order,
                   help="how seats follow the CAVs: stable, or the authors' position (re-sorted by "
                        "position every step; looks like a bug, off in every profile)")
    p.add_argument("--horizon", choices=HORIZONS, default=None,
                   help="what a leaving CAV's return runs to: team (the team's reward to the team's "
                        "episode end, the paper's team problem) or vehicle (until it leaves); default "
                        "team, vehicle with --vec-env supersuit (docs/training.md)")
    p.add_argument("--best-collision-bound", type=float, default=run.best_collision_bound,
                   help="best: the most successful training-time evaluation with at most this many "
                        "collisions per CAV (none within it: the fewest collisions); a negative value "
                        "picks on success alone")
    p.add_argument("--decision-interval", type=int, default=run.decision_interval, metavar="K",
                   help="simulation steps (0.1 s) per decision: 1 is the paper's; K > 1 takes a lane "
                        "change in the first of K steps and the speed action in all (beyond the paper, "
                        "docs/learning.md)")
    p.add_argument("--video-every", type=int, default=run.video_every,
                   help="episodes between 18 s greedy clips in the run's videos/ and TensorBoard (0: none)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a hyperparameter (learning_rate=1e-4), env field (env.n_slots=20) "
                        "or reward field (reward.dr_sigma=40); repeatable")
    p.add_argument("--save-replay", action="store_true",
                   help="also keep QMIX's replay buffer with checkpoints (MADQN's is always kept)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--track", choices=TRACKERS, default=None,
                   help="also log every episode to Weights & Biases or MLflow (offline, into the run "
                        "folder, unless WANDB_MODE / MLFLOW_TRACKING_URI say otherwise)")
    p.add_argument("--config", type=Path, default=None, metavar="YAML",
                   help="start from this file's settings (the keys of a run's config.yaml; "
                        f"flags and --set override it), or a bundled one by name: {', '.join(BUNDLED)}")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration (config.yaml) and exit; nothing is written")
    return p.parse_args(argv), p


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {"hyperparams": {}, "env": {}, "reward_config": {}}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        try:
            value = load_yaml_text(raw)
        except yaml.YAMLError as err:
            raise ValueError(f"--set {item!r}: the value is not valid YAML ({err})") from None
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string: a number here
            try:
                value = float(raw)
            except ValueError:
                pass
        if key.startswith("env."):
            out["env"][key[4:]] = value
        elif key.startswith("reward."):
            out["reward_config"][key[7:]] = value
        else:
            out["hyperparams"][key] = value
    return out


# The config.yaml keys a --config file may set that are flags too (the flag, if given, wins).
DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)  # a full disk, a quota, a read-only mount

FILE_FLAGS = ("algo", "reward", "profile", "env_id", "seed", "episodes", "n_envs", "n_seats", "device",
              "checkpoint_every", "eval_every", "eval_episodes", "video_every", "decision_interval",
              "seat_order", "vec_env", "horizon", "best_collision_bound")
FILE_SECTIONS = ("env", "reward_config", "hyperparams")
FILE_NULLABLE = ("best_collision_bound",)  # null: best on success alone
FILE_IGNORED = ("schedule", "config_version")  # recomputed from the rest; today's layout


def read_config_file(path: Path, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """A --config file's settings, checked for keys and types; ValueError naming what is wrong.
    A name that is no file here but a bundled config's (``driver``) reads the bundled one."""
    bundled = bundled_config(str(path)) if not path.exists() else None
    if bundled is not None:
        path = bundled
    if not path.exists():
        raise ValueError(f"--config {path}: no such file (bundled configs by name: {', '.join(BUNDLED)})")
    try:
        values = load_yaml_file(path)
    except ValueError as err:
        raise ValueError(f"--config {err}") from None
    if not isinstance(values, dict):
        raise ValueError(f"--config {path} holds no settings (empty or not a mapping)")
    allowed = (*FILE_FLAGS, *FILE_SECTIONS, *FILE_IGNORED)
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise ValueError(f"--config {path}: unknown keys {unknown}; allowed are {sorted(allowed)}")
    actions = {a.dest: a for a in parser._actions}
    for key in FILE_FLAGS:
        if key not in values:
            continue
        value, action = values[key], actions[key]
        kind: type = action.type if isinstance(action.type, type) else str  # flags' types are classes
        if value is None and (action.default is None or key in FILE_NULLABLE):
            continue
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = values[key] = float(value)
        if isinstance(value, bool) or not isinstance(value, kind):
            raise ValueError(f"--config {path}: {key}={value!r} must be {kind.__name__}")
        if action.choices is not None and value not in action.choices:
            raise ValueError(f"--config {path}: {key}={value!r} is not one of {list(action.choices)}")
    for key in FILE_SECTIONS:
        if not isinstance(values.get(key, {}), dict):
            raise ValueError(f"--config {path}: {key} must be a mapping of field: value")
    return values


def apply_config_file(args: argparse.Namespace, given: set[str], values: dict[str, Any]) -> dict[str, dict]:
    """The file's flag settings onto ``args`` where the command line did not give them; its
    env, reward and hyperparameter sections (layered under flags and --set by build_config)."""
    for key in FILE_FLAGS:
        if key in values and key not in given:
            setattr(args, key, values[key])
    return {key: dict(values.get(key) or {}) for key in FILE_SECTIONS}


def build_config(args: argparse.Namespace, base: dict[str, dict] | None = None) -> RunConfig:
    """The resolved run configuration; raises ValueError on any bad value. ``base``: a
    --config file's env, reward_config and hyperparams, above the profile and below the flags."""
    base = base or {key: {} for key in FILE_SECTIONS}
    overrides = parse_overrides(args.set)
    check_reward(args.reward)  # a user's reward imports now, or exits 2
    check_env_id(args.env_id)  # a user's scenario too
    env_profile, reward_profile = profile_settings(args.profile, args.env_id)
    hp_profile = profile_hyperparams(args.algo, args.profile)
    flags = {k: v for k, v in (("penetration", args.penetration), ("flow_per_lane", args.flow_per_lane))
             if v is not None}
    # defaults < profile < flags and --set. Resolved: every field with its value, defaults
    # included, so config.yaml says it all.
    env_scenario = scenario(args.env_id)
    env_config = env_scenario.config_type.from_dict({**env_profile, **base["env"], **flags,
                                                     **overrides["env"]})
    env = env_config.to_dict()
    reward_config = RewardConfig.from_dict({**reward_profile, **base["reward_config"],
                                            **overrides["reward_config"]}).to_dict()
    check_hyperparams(args.algo, {**hp_profile, **base["hyperparams"], **overrides["hyperparams"]})
    hyperparams = {**default_hyperparams(args.algo), **hp_profile, **base["hyperparams"],
                   **overrides["hyperparams"]}
    check_vec_env(args.vec_env, args.algo, args.reward)
    episodes = DEFAULT_EPISODES if args.episodes is None else args.episodes
    for name, value in (("episodes", episodes), ("n_envs", args.n_envs)):
        if value < 1:
            raise ValueError(f"--{name.replace('_', '-')}={value} must be >= 1")
    check_seed(args.seed)
    if args.checkpoint_every < 0 or args.eval_every < 0 or args.video_every < 0:
        raise ValueError("--checkpoint-every, --eval-every and --video-every must be >= 0 (0: off)")
    if args.eval_every > 0 and args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes={args.eval_episodes} must be >= 1 while --eval-every > 0")
    check_decision_interval(args.decision_interval, env_config)
    schedule = resolved_schedule(args.algo, hyperparams, env_config.episode_steps // args.decision_interval,
                                 args.n_envs, args.decision_interval)
    check_display(env_config)
    if args.vec_env == "supersuit":  # one row per env slot
        if args.n_seats not in (None, env_config.n_slots):
            raise ValueError(f"--n-seats={args.n_seats} with --vec-env supersuit: its rows are the env's "
                             f"{env_config.n_slots} slots (set env.n_slots instead)")
        n_seats = env_config.n_slots
    else:
        n_seats = args.n_seats if args.n_seats is not None else \
            RUN_PROFILES[args.profile].get("n_seats") or default_n_seats(env_config)
    horizon = args.horizon or ("vehicle" if args.vec_env == "supersuit" else "team")
    SeatConfig(n_seats, args.decision_interval, args.seat_order, horizon).for_env(env_config)
    decisions = env_config.episode_steps // args.decision_interval
    check_memory(args.algo, hyperparams, env_scenario.obs_dim(env_config),
                 seat_state_dim(env_config, n_seats), n_seats, decisions)
    if args.vec_env == "supersuit" and (args.decision_interval != 1 or args.seat_order != "stable"):
        raise ValueError("--decision-interval and --seat-order apply to the seat VecEnv, not to "
                         "--vec-env supersuit's rows: leave them at their defaults, or use --vec-env seats")
    check_run_horizon(horizon, args.algo, args.vec_env)
    bound = args.best_collision_bound
    bound = None if bound is None or bound < 0 else float(bound)
    check_collision_bound(bound)
    return RunConfig(algo=args.algo, reward=args.reward, profile=args.profile, env_id=args.env_id,
                     seed=args.seed, episodes=episodes,
                     n_envs=args.n_envs, n_seats=n_seats, device=args.device,
                     checkpoint_every=args.checkpoint_every,
                     eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                     video_every=args.video_every, decision_interval=args.decision_interval,
                     seat_order=args.seat_order, horizon=horizon, best_collision_bound=bound,
                     vec_env=args.vec_env, env=env,
                     reward_config=reward_config, hyperparams=hyperparams, schedule=schedule)


RESUME_FLAGS = {"resume", "episodes", "no_progress", "num_threads", "update_threads", "device",
                "save_replay", "env_in_learner", "print_config", "track"}


def given_options(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """The options written on the command line (whatever their value), by dest name."""
    quiet = copy.deepcopy(parser)
    for action in quiet._actions:
        action.default = argparse.SUPPRESS
    return set(vars(quiet.parse_args(argv)))


def resolve_run(args: argparse.Namespace, parser: argparse.ArgumentParser,
                argv: list[str]) -> tuple[RunConfig, Path]:
    """(configuration, run folder) of a new or a resumed run; ValueError on bad input."""
    if args.resume is None:
        base = None
        if args.config is not None:
            base = apply_config_file(args, given_options(parser, argv), read_config_file(args.config, parser))
        cfg = build_config(args, base)
        if args.run_name is not None:
            check_run_name(args.run_name)
        if args.run_dir.exists() and not args.run_dir.is_dir():
            raise ValueError(f"--run-dir {args.run_dir} is a file, not a folder")
        run_dir = args.run_dir / (args.run_name or default_run_name(cfg))
        check_no_symlinks(run_dir)
        if run_dir.exists() and any(run_dir.iterdir()):
            if not any((run_dir / "checkpoints").glob("ep_*.safetensors")):
                raise ValueError(f"run folder {run_dir} exists but holds no checkpoint (it stopped before "
                                 f"its first): nothing can resume it; remove it (rm -r {run_dir}) to "
                                 "start again under this name, or pick another --run-name")
            raise ValueError(f"run folder {run_dir} exists already; use --resume {run_dir} "
                             "to continue it or pick another --run-name")
        return cfg, run_dir
    given = given_options(parser, argv)
    ignored = given - RESUME_FLAGS
    if ignored:
        flags = ", ".join(sorted("--" + name.replace("_", "-") for name in ignored))
        raise ValueError(f"{flags} cannot change a resumed run (its config.yaml decides); "
                         f"allowed with --resume: {sorted('--' + f.replace('_', '-') for f in RESUME_FLAGS)}")
    if not args.resume.exists():
        raise ValueError(f"--resume {args.resume} does not exist: give a run folder or one of its "
                         "checkpoints/ep_*.safetensors")
    run_dir = find_run_dir(args.resume)
    check_no_symlinks(run_dir)
    cfg = load_config(run_dir)
    validate_loaded(cfg, run_dir)  # a config.yaml may come from anyone: the flags' checks
    if args.episodes is not None:
        if args.episodes < 1:
            raise ValueError(f"--episodes={args.episodes} must be >= 1")
        cfg.episodes = args.episodes  # extend the budget of a resumed run (saved below)
    if "device" in given:
        cfg.device = args.device  # where to go on training is the resuming machine's choice
    hp = {**default_hyperparams(cfg.algo), **cfg.hyperparams}
    cfg.schedule = resolved_schedule(cfg.algo, hp, cfg.decisions_per_episode, cfg.n_envs,
                                     cfg.decision_interval)
    return cfg, run_dir


def evaluate_command() -> str:
    """How the user who ran this calls evaluation: the clone's script, or the installed command."""
    return "python evaluate.py" if Path(sys.argv[0]).name == "train.py" else "sb3-diffrew evaluate"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args, parser = parse_args(argv)
    try:
        cfg, run_dir = resolve_run(args, parser, argv)
        if args.print_config:
            print(config_text(cfg), end="")
            return 0
        resources = Resources.resolve(cfg.algo, args.num_threads, args.update_threads, args.env_in_learner,
                                      entry(cfg.algo).update_threads)
        check_tracker(args.track)
        from sb3_diffrew.training import resolve_device

        resolve_device(cfg.device)
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = lock_run_dir(run_dir)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))  # exit code 2, before anything starts
    except OSError as err:
        parser.error(f"cannot use run folder: {err}")
    try:
        record_command(run_dir, "sb3_diffrew.cli.train", argv)
        if args.resume is not None:
            save_config(run_dir, cfg)  # a longer --episodes is part of the run from now on
    except OSError as err:  # a full disk or a read-only folder: the run's files stay as they were
        lock.close()
        parser.error(f"cannot write to run folder {run_dir}: {err}")
    from sb3_diffrew.callbacks import TrainingDiverged
    from sb3_diffrew.persistence import UnsafeOrUnreadableModel
    from sb3_diffrew.training import train

    resume: bool | Path = False
    if args.resume is not None:
        resume = args.resume if args.resume.is_file() else True
    try:
        final = train(cfg, run_dir, resume=resume, show_progress=not args.no_progress,
                      save_replay=args.save_replay, resources=resources, track=args.track)
    except KeyboardInterrupt:
        return 130
    except (UnsafeOrUnreadableModel, FileNotFoundError, RewardError, TrainingDiverged, UnsafeWrite) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno not in DISK_ERRORS:
            raise
        print(f"error: cannot write to run folder {run_dir}: {err}; the files already written are "
              f"kept: free space (or make it writable), then --resume {run_dir}", file=sys.stderr)
        return 2
    finally:
        lock.close()
    print(f"\nrun folder: {run_dir}\nfinal model: {final}\n"
          f"evaluate it with:\n  {evaluate_command()} {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
