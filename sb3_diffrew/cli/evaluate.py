"""Evaluate trained runs (greedy, or --stochastic) and reference policies; print the paper's table.

    python evaluate.py runs/mappo_dr_p0.5_s0_...                 # the run's best and final models
    python evaluate.py runs/a runs/b --trials 3 --episodes 1000   # the paper's protocol
    python evaluate.py runs/a/checkpoints/ep_0000100.safetensors --gif a.gif
    python evaluate.py runs/a --video drive.mp4          # 30 s of trial 1, with a legend
    python evaluate.py runs/a --plot curves.png                   # also Figure 3-style curves
    python evaluate.py --policy keep --policy sumo --penetration 0.25  # reference policies only
    python evaluate.py --policy keep --policy sumo --env merge-v0      # ... on another scenario
    python evaluate.py runs/a --profile authors                   # in the authors' scenario

Each trial restarts SUMO with its own seed (seed + trial) and runs --episodes episodes of
continuing traffic. The paper uses 3 trials of 1000 episodes; the default here is 3 x 20.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from envs.highway.config import MAX_SEED, HighwayConfig
from envs.highway.profiles import PROFILE_NAMES
from envs.highway.sumo_backend import check_display
from envs.registry import DEFAULT_ENV_ID, check_env_id, scenario, scenario_of
from sb3_diffrew.evaluation import (
    REFERENCE_POLICIES,
    CheckpointError,
    evaluate_reference,
    evaluate_run,
    resolve_checkpoint,
    resolve_models,
    setting_notes,
    table_frame,
    write_tables,
)
from sb3_diffrew.pretrained import PRETRAINED, materialise
from sb3_diffrew.resources import MAX_THREADS
from sb3_diffrew.run import find_run_dir, load_config


def has_model(run: Path) -> bool:
    try:
        resolve_checkpoint(run)
    except CheckpointError:
        return False
    return True


def latest_run(root: Path) -> Path:
    """The newest run folder that holds a model (a run that failed before its first
    checkpoint is skipped)."""
    runs = sorted((p for p in root.glob("*") if (p / "config.yaml").exists() and has_model(p)),
                  key=lambda p: (p / "config.yaml").stat().st_mtime)
    if not runs:
        print(f"error: no run folder with a model in {root}/ (train one with python train.py)",
              file=sys.stderr)
        raise SystemExit(2)
    return runs[-1]


def check_output_path(flag: str, path: Path, suffix: str) -> None:
    """An output path that cannot be written is found before the evaluation, not after it."""
    if path.suffix.lower() != suffix:
        raise ValueError(f"{flag} {path}: the file name must end in {suffix}")
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder, give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"{flag} {path}: not writable")


def check_gif_path(path: Path) -> None:
    check_output_path("--gif", path, ".gif")


def parse_args(argv: list[str] | None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("runs", nargs="*", type=Path, metavar="RUN_OR_CHECKPOINT",
                   help="run folders or checkpoint files; 'latest' is the newest run in runs/")
    p.add_argument("--pretrained", choices=PRETRAINED, default=None,
                   help="evaluate a driver that ships with the package (copied into runs/pretrained_<name>/ "
                        "first): driver, the main job's best model")
    p.add_argument("--policy", choices=REFERENCE_POLICIES, action="append", default=[],
                   help="also (or only) evaluate a reference policy: keep (speed and lane), "
                        "random (legal actions), sumo (SUMO drives the CAVs); repeatable")
    p.add_argument("--stochastic", action="store_true",
                   help="sample actions from the policy instead of the greedy (default) ones")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the keep and sumo rows printed beside evaluated runs")
    p.add_argument("--trials", type=int, default=3, help="independent trials (seeds)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per trial (paper: 1000)")
    p.add_argument("--seed", type=int, default=1000, help="seed of the first trial")
    p.add_argument("--profile", choices=PROFILE_NAMES, default=None,
                   help="evaluate in this profile's scenario (paper, authors) at the run's penetration, "
                        "e.g. a run trained under one profile in the other's (default: the run's own)")
    p.add_argument("--env", dest="env_id", default=None, metavar="ENV_ID",
                   help="with --policy alone: the scenario the reference policies drive (default "
                        "highway-v0; e.g. merge-v0); a run is evaluated in its own")
    p.add_argument("--penetration", type=float, default=None, help="evaluate at another CAV share")
    p.add_argument("--flow-per-lane", type=float, default=None, help="evaluate at another density")
    p.add_argument("--gif", type=Path, default=None, help="record a 30 s top-down GIF of trial 1")
    p.add_argument("--video", type=Path, default=None,
                   help="record the same 30 s as an MP4 video (H.264; the first model of the first run)")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (TraCI)")
    p.add_argument("--plot", type=Path, default=None, help="also draw training curves to this PNG")
    p.add_argument("--save-failures", type=Path, default=None, metavar="DIR",
                   help="also find every collision, wrong-lane exit and stall of each run's best model on "
                        "this protocol: DIR/<run>/failures.csv with a replay command each, and clips of the "
                        "first --max-clips (python -m sb3_diffrew.replay)")
    p.add_argument("--max-clips", type=int, default=10, help="clips filmed per run with --save-failures")
    p.add_argument("--num-threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.pretrained is not None:
        args.runs.append(materialise(args.pretrained))
    if not args.runs and not args.policy:
        p.error("give run folders (or 'latest') and/or --policy keep|random|sumo")
    if not args.runs:  # reference policies only: these flags would do nothing
        given = [flag for flag, on in (("--stochastic", args.stochastic), ("--gif", args.gif),
                                       ("--video", args.video),
                                       ("--plot", args.plot), ("--gui", args.gui)) if on]
        if given:
            p.error(f"{', '.join(given)} apply to trained runs; with --policy alone they would be "
                    "ignored: give a run folder too")
    elif args.env_id is not None:
        p.error("--env names the scenario of --policy alone: a run is evaluated in its own scenario "
                "(its config.yaml's env_id)")
    if not 1 <= args.num_threads <= MAX_THREADS:
        p.error(f"--num-threads={args.num_threads} is out of range: allowed is 1..{MAX_THREADS}")
    if args.trials < 1 or args.episodes < 1:
        p.error("--trials and --episodes must be >= 1")
    if args.max_clips < 0:
        p.error(f"--max-clips={args.max_clips} must be >= 0")
    # trial k runs SUMO with seed + k: every one of them must be a seed SUMO takes
    if not 0 <= args.seed or args.seed + args.trials - 1 > MAX_SEED:
        p.error(f"--seed={args.seed} with --trials={args.trials} is out of range: trial seeds run from "
                f"--seed to --seed + trials - 1, allowed is 0..{MAX_SEED}")
    try:
        if args.gif is not None:
            check_gif_path(args.gif)
        if args.video is not None:
            check_output_path("--video", args.video, ".mp4")
        if args.plot is not None:
            check_output_path("--plot", args.plot, ".png")
        if args.env_id is not None:
            check_env_id(args.env_id)
        if args.gui:
            check_display(HighwayConfig(render_mode="human", backend="traci"))
        for run in args.runs:  # every run folder gets eval/ written into it
            if str(run) != "latest" and run.exists():
                folder = find_run_dir(run)
                if not os.access(folder, os.W_OK):
                    raise ValueError(f"{folder} is not writable: its evaluation tables go into {folder}/eval")
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    return args


def print_table(rows: list[dict], title: str) -> None:
    frame = table_frame(rows)
    table = Table(title=title)
    for col in frame.columns:
        table.add_column(col)
    for _, line in frame.iterrows():
        table.add_row(*map(str, line.values))
    console = Console(width=220)
    console.print(table)
    for line in setting_notes(rows):
        console.print(line, soft_wrap=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch

    torch.set_num_threads(args.num_threads)
    overrides = {k: v for k, v in (("penetration", args.penetration),
                                   ("flow_per_lane", args.flow_per_lane)) if v is not None}
    show = not args.no_progress
    rows, references = [], []
    args.runs = [latest_run(Path("runs")) if str(r) == "latest" else r for r in args.runs]
    try:
        env_configs = []
        for target in args.runs:
            for i, model in enumerate(resolve_models(target)[1]):  # a run folder: best and final
                recordings = [p for p in (args.gif, args.video) if p is not None] if i == 0 else []
                rows.append(evaluate_run(model, args.trials, args.episodes, args.seed, overrides,
                                         recordings, args.gui, show,
                                         deterministic=not args.stochastic,
                                         profile=args.profile, num_threads=args.num_threads))
            cfg = load_config(find_run_dir(target))
            env_cfg = cfg.scenario if args.profile is None else \
                scenario_of(cfg.scenario).config(args.profile, penetration=cfg.scenario.penetration)
            env_configs.append((rows[-1]["profile"], env_cfg.replace(**overrides)))
        wanted = list(args.policy) or ([] if args.no_reference else ["keep", "sumo"])
        if not env_configs:
            # references alone: the scenario --env names (the highway by default)
            entry = scenario(args.env_id or DEFAULT_ENV_ID)
            env_configs = [(args.profile or "paper", entry.config(args.profile or "paper", **overrides))]
        unique = {json.dumps(c.to_dict(), sort_keys=True): (name, c) for name, c in env_configs}
        for name, env_cfg in unique.values():
            for policy in wanted:
                references.append(evaluate_reference(policy, env_cfg.replace(render_mode=None),
                                                     args.trials, args.episodes, args.seed, show,
                                                     profile=name))
    except (CheckpointError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for folder in dict.fromkeys(row["tables"] for row in rows):  # each run's tables: its models
        own = [r for r in rows if r["tables"] == folder]           # and the references of its setting
        same = [r for r in references if (r["penetration"], r["flow_per_lane"], r["profile"]) ==
                (own[0]["penetration"], own[0]["flow_per_lane"], own[0]["profile"])]
        write_tables(Path(folder), [*own, *same])
    mode = "stochastic" if args.stochastic else "greedy"
    print_table(rows + references, f"{mode.capitalize()} evaluation: {args.trials} trials x "
                f"{args.episodes} episodes (reference rows: keep, sumo, random policies)")
    for row in rows + references:
        print(f"collisions per CAV [{row['run']}]: {row['collisions_per_cav_mean']:.3f}"
              f"±{row['collisions_per_cav_std']:.3f}" +
              (f"; tables in {row['tables']}" if row.get("tables") else ""))
    if args.plot is not None and args.runs:
        from sb3_diffrew.plot import plot_runs

        plot_runs([Path(r) for r in args.runs], args.plot)
        print(f"training curves: {args.plot}")
    if args.save_failures is not None and args.runs:
        from sb3_diffrew.evaluation import resolve_checkpoint
        from sb3_diffrew.replay import save_failures

        for target in args.runs:
            run_dir, model = resolve_checkpoint(Path(target))
            table = save_failures(run_dir, args.save_failures, args.trials, args.episodes, args.seed,
                                  args.max_clips, model_name=model.stem if model.stem in ("best", "final")
                                  else "best")
            failures = sum(1 for _ in open(table)) - 1
            print(f"failures of {run_dir.name}: {failures} ({table}; each line's command replays it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
