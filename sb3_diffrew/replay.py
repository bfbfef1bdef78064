"""Failures you can replay: find a model's collisions, wrong-lane exits and stalls, and watch one.

    python -m sb3_diffrew.replay RUN --trial-seed 1000 --episode 3 --step 57 --out clip.mp4
        [--condition flow_per_lane=1500]

A greedy evaluation is deterministic for a trial seed (SUMO and the policy both), so a failure
is named by its trial seed, the episode of that trial and the decision at which the vehicle
left: the replay drives the same trial again and films the seconds around it, with the
renderer's marks for collisions and wrong-lane exits. ``evaluate.py RUN --save-failures DIR``
finds every failure of its protocol, writes ``DIR/<run>/failures.csv`` (one line each, with
the command that replays it) and films the first ``--max-clips``; the stress matrix does the
same for its worst cells, under their condition (``--condition AXIS=VALUE``,
``sb3_diffrew.conditions``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .conditions import check_condition, env_overrides, parse_condition

FAILURES = ("collision", "wrong_lane", "stalled")


Condition = tuple[str, float] | None  # (axis, value) the scenario is varied by; None: the run's own


def _drive(run: Path, model_name: str, trial_seed: int, render: bool, condition: Condition = None):
    """(cfg, venv, model) of ``run``'s model on one env copy under ``condition``, seeded for the trial."""
    from .evaluation import open_model
    from .run import load_config, validate_loaded

    cfg = load_config(run)
    validate_loaded(cfg, run)
    overrides = {} if condition is None else env_overrides(*condition)
    env_cfg = cfg.scenario.replace(**overrides, render_mode="rgb_array" if render else None)
    venv, model = open_model(cfg, run / f"{model_name}.safetensors", env_cfg)
    venv.seed(trial_seed)
    return cfg, venv, model


def _steps(venv, model, episodes: int):
    """Yields (episode, decision, infos, obs) of a greedy rollout of ``episodes`` episodes."""
    import inspect

    takes_masks = "action_masks" in inspect.signature(model.predict).parameters
    obs = venv.reset()
    state, starts = None, np.ones(venv.num_envs, dtype=bool)
    episode = decision = 0
    while episode < episodes:
        masks = {"action_masks": venv.action_masks()} if takes_masks else {}
        actions, state = model.predict(obs, state=state, episode_start=starts, deterministic=True, **masks)
        obs, _, starts, infos = venv.step(actions)
        decision += 1
        yield episode, decision, infos
        if venv.episode_ends().any():
            episode, decision = episode + 1, 0


def find_failures(run: Path, trials: int, episodes: int, seed: int, model_name: str = "best",
                  condition: Condition = None) -> list[dict]:
    """Every collision, wrong-lane exit and stall of ``run``'s greedy model on the protocol
    (trial seeds ``seed``..) under ``condition``: trial seed, episode, decision, outcome, and
    the replay command."""
    run = Path(run)
    found: list[dict[str, Any]] = []
    where = "" if condition is None else f"--condition {condition[0]}={condition[1]:g} "
    for trial in range(trials):
        _, venv, model = _drive(run, model_name, seed + trial, render=False, condition=condition)
        try:
            for episode, decision, infos in _steps(venv, model, episodes):
                for info in infos:
                    if info.get("exit") in FAILURES:
                        found.append({"trial_seed": seed + trial, "episode": episode, "step": decision,
                                      "outcome": info["exit"],
                                      "command": f"python -m sb3_diffrew.replay {run} --model {model_name} "
                                                 f"{where}--trial-seed {seed + trial} --episode {episode} "
                                                 f"--step {decision} --out {info['exit']}.mp4"})
        finally:
            venv.close()
    return found


def replay(run: Path, trial_seed: int, episode: int, step: int, out: Path, model_name: str = "best",
           before: int = 30, after: int = 10, condition: Condition = None) -> tuple[Path, bool]:
    """Film decisions ``step - before`` to ``step + after`` of ``episode`` of the trial (under
    ``condition``); returns the video and whether a failure happened at ``step`` again (a
    deterministic replay)."""
    from .video import write_frames

    cfg, venv, model = _drive(Path(run), model_name, trial_seed, render=True, condition=condition)
    frames: list[np.ndarray] = []
    seen = False
    try:
        for ep, decision, infos in _steps(venv, model, episode + 1):
            if ep < episode or decision < step - before:
                continue
            frames.extend(f for f in venv.get_images() if f is not None)
            seen = seen or (decision == step and any(i.get("exit") in FAILURES for i in infos))
            if decision >= step + after:
                break
    finally:
        venv.close()
    if not frames:
        raise ValueError(f"episode {episode} of trial seed {trial_seed} has no decision {step}")
    write_frames(out, frames, fps=1.0 / (cfg.scenario.step_length * cfg.decision_interval))
    return Path(out), seen


def save_failures(run: Path, folder: Path, trials: int, episodes: int, seed: int, max_clips: int = 10,
                  model_name: str = "best", condition: Condition = None) -> Path:
    """``folder/<run>/failures.csv`` and the first ``max_clips`` clips beside it."""
    import pandas as pd

    found = find_failures(run, trials, episodes, seed, model_name, condition)
    target = Path(folder) / Path(run).name
    target.mkdir(parents=True, exist_ok=True)
    for row in found[:max_clips]:
        clip = target / f"{row['outcome']}_t{row['trial_seed']}_e{row['episode']}_d{row['step']}.mp4"
        replay(run, row["trial_seed"], row["episode"], row["step"], clip, model_name, condition=condition)
        row["clip"] = clip.name
    columns = ["trial_seed", "episode", "step", "outcome", "clip", "command"]
    tmp = target / "failures.csv.tmp"  # written whole or not at all: a resumed stress matrix reads it
    pd.DataFrame(found, columns=columns).to_csv(tmp, index=False)
    tmp.replace(target / "failures.csv")
    return target / "failures.csv"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.replay", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a run folder")
    p.add_argument("--model", choices=("best", "final"), default="best")
    p.add_argument("--trial-seed", type=int, required=True)
    p.add_argument("--episode", type=int, required=True, help="the episode of the trial (0 first)")
    p.add_argument("--step", type=int, required=True, help="the decision of the episode (1 first)")
    p.add_argument("--before", type=int, default=30, help="decisions filmed before it")
    p.add_argument("--after", type=int, default=10, help="decisions filmed after it")
    p.add_argument("--out", type=Path, default=Path("failure.mp4"))
    p.add_argument("--condition", default=None, metavar="AXIS=VALUE",
                   help="the stress condition the failure happened under (e.g. flow_per_lane=1500)")
    args = p.parse_args(argv)
    from .run import check_no_symlinks, load_config

    try:
        if args.episode < 0 or args.step < 1 or args.before < 0 or args.after < 0:
            raise ValueError("--episode must be >= 0, --step >= 1, --before and --after >= 0")
        check_no_symlinks(args.run)
        condition = None if args.condition is None else parse_condition(args.condition)
        if condition is not None:
            check_condition(load_config(args.run).scenario, *condition, where=args.run.name)
        out, seen = replay(args.run, args.trial_seed, args.episode, args.step, args.out, args.model,
                           args.before, args.after, condition)
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    print(f"{out}: " + ("the failure happens at that decision again" if seen else
                        "no failure at that decision (another model, or another version of the code?)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
