"""Train a set of runs, judge each as a driver, and keep their compact results in the repository.

    python benchmarks/kept_runs.py --name objective --algos mappo madqn --rewards dr gr cr \\
        --seeds 0 1 2 --episodes 2000 --variant "team=--horizon team" --variant "vehicle=--horizon vehicle" \\
        [--args "madqn=--set normalize_reward=true"] [--jobs 2] [-- train.py arguments for every run]

Each (algorithm, reward, variant, seed) is one ``train.py`` run, trained in
``benchmarks/results/<name>_runs/`` (not kept: checkpoints), then its ``best`` and ``final``
models are evaluated greedily with the evaluation protocol (``--trials`` x ``--episodes-eval``
episodes, trial seeds 1000, 1001, ...). What a later reader needs is copied to
``benchmarks/results/<name>/<run>/``, which is committed: ``config.yaml``, ``command.txt``,
``progress.csv``, ``eval_progress.csv`` (the training-time evaluations), ``best.json``,
``final.json``, the two models (small safetensors) and ``driver.csv`` (their rows). A run
whose ``driver.csv`` is kept is skipped, so the command resumes where a stopped one ended, on
this machine or a fresh clone; ``--carry`` keeps an unfinished run's newest checkpoint in its
kept folder too (``sb3_diffrew.sweep.keep``), and the command on a fresh clone resumes it.
``--jobs`` runs that many at a time (speed only: each run is the run ``train.py`` makes alone).

Writes ``benchmarks/results/<name>.csv`` (every kept row) and ``<name>.md``: per algorithm,
reward, variant and model, success, lane changes per CAV-minute and collisions per CAV as the
mean over seeds with the lowest and highest seed.
"""

from __future__ import annotations

import argparse
import multiprocessing
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pandas as pd  # noqa: E402

from sb3_diffrew.persistence import REPLAY_FILE  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
KEPT_FILES = ("config.yaml", "command.txt", "progress.csv", "eval_progress.csv", "best.json", "final.json",
              "best.safetensors", "final.safetensors")  # small models (~127 KB for PPO)
DRIVER = "driver.csv"
METRIC_DIGITS = (("success_rate_mean", 1), ("lc_freq_mean", 1), ("collisions_per_cav_mean", 3))
COLUMNS = ("run", "algo", "reward", "variant", "seed", "model", "model_episodes", "success_rate_mean",
           "lc_freq_mean", "collisions_per_cav_mean", "avg_speed_mean", "trials", "episodes")


def run_name(algo: str, reward: str, variant: str, seed: int) -> str:
    return f"{algo}_{reward}_{variant}_s{seed}"


def train_command(algo: str, reward: str, seed: int, variant_args: str, args, run_dir: Path) -> list[str]:
    # --success-pick needs a checkpoint at each evaluation: both every 200 episodes (train.py's
    # --eval-every), so they fall on the same episode counts
    every = ["--checkpoint-every", "200"] if args.success_pick else []
    return [sys.executable, "-m", "sb3_diffrew.cli.train", "--algo", algo, "--reward", reward,
            "--seed", str(seed), "--episodes", str(args.episodes), "--no-progress", *every,
            "--run-dir", str(run_dir.parent), "--run-name", run_dir.name,
            *shlex.split(args.algo_args.get(algo, "")), *shlex.split(variant_args), *args.extra]


def one_run(job: tuple) -> list[dict]:
    """Train (or finish) one run, evaluate best and final, keep the compact files."""
    algo, reward, variant, variant_args, seed, args = job
    from sb3_diffrew.evaluation import evaluate_run
    from sb3_diffrew.run import load_sidecar

    name = run_name(algo, reward, variant, seed)
    kept = RESULTS / args.name / name
    if (kept / DRIVER).exists():
        return pd.read_csv(kept / DRIVER).to_dict("records")
    run = RESULTS / f"{args.name}_runs" / name
    if not run.exists() and (kept / "checkpoints").is_dir():  # carried from another machine (--carry)
        shutil.copytree(kept, run)
    if not (run / "final.safetensors").exists():
        cmd = train_command(algo, reward, seed, variant_args, args, run)
        if (run / "checkpoints").exists():  # stopped: go on from its newest checkpoint
            cmd = [sys.executable, "-m", "sb3_diffrew.cli.train", "--resume", str(run), "--no-progress"]
        log = RESULTS / f"{args.name}_runs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as fh:
            subprocess.run(cmd, cwd=ROOT, check=True, stdout=fh, stderr=subprocess.STDOUT)
    rows = []
    models = {"best": run / "best.safetensors", "final": run / "final.safetensors"}
    if args.success_pick:
        models["best_on_success"] = success_pick(run)
    evaluated: dict[Path, dict] = {}
    for model, path in models.items():
        if path not in evaluated:  # the same model under two names: evaluated once
            evaluated[path] = evaluate_run(path, trials=args.trials, episodes=args.episodes_eval, seed=1000,
                                           show_progress=False)
        row = evaluated[path]
        rows.append({"run": name, "algo": algo, "reward": reward, "variant": variant, "seed": seed,
                     "model": model, "model_episodes": int(load_sidecar(path)["episodes"]),
                     **{k: row[k] for k in COLUMNS[7:]}})
    kept.mkdir(parents=True, exist_ok=True)
    for file in KEPT_FILES:
        if (run / file).exists():
            shutil.copyfile(run / file, kept / file)
    pd.DataFrame(rows, columns=list(COLUMNS)).to_csv(kept / DRIVER, index=False)
    shutil.rmtree(kept / "checkpoints", ignore_errors=True)  # a carry of its unfinished past
    (kept / REPLAY_FILE).unlink(missing_ok=True)
    print(f"kept {kept.relative_to(ROOT)}", flush=True)
    return rows


def success_pick(run: Path) -> Path:
    """The checkpoint ``best`` is when picked on success alone (``--best-collision-bound -1``),
    from the run's training-time evaluations: the first with the highest success, ties broken
    by team return, as the evaluator compares them."""
    from sb3_diffrew.callbacks import EVAL_LOG, selection_score
    from sb3_diffrew.run import checkpoint_path, load_sidecar

    evals = pd.read_csv(run / EVAL_LOG)
    scores = [selection_score(r.success_rate, r.collisions_per_cav, r.team_return, None)
              for r in evals.itertuples()]
    best = max(range(len(scores)), key=lambda i: (scores[i], -i))
    episodes = int(evals["episodes"].iloc[best])
    if episodes == int(load_sidecar(run / "best.safetensors")["episodes"]):
        return run / "best.safetensors"  # the same pick
    path = checkpoint_path(run, episodes)
    if not path.exists():
        raise SystemExit(f"{path}: no checkpoint at the evaluation picked on success (--checkpoint-every "
                         "must divide --eval-every)")
    return path


def summary(frame: pd.DataFrame, command: str, name: str) -> str:
    """Mean over seeds (lowest - highest seed) per algorithm, reward, variant and model."""
    if frame.empty:
        return f"`{command}`\n\nNo run kept yet.\n"
    header = ("| algorithm | reward | variant | model | seeds | success (%) | LC / CAV-min "
              "| collisions / CAV |")
    lines = [f"`{command}`", "", header, "|---|---|---|---|---|---|---|---|"]
    keys = ["algo", "reward", "variant", "model"]
    for key, group in frame.groupby(keys, sort=False):
        cells = []
        for col, fmt in (("success_rate_mean", ".1f"), ("lc_freq_mean", ".1f"),
                         ("collisions_per_cav_mean", ".3f")):
            v = group[col]
            cells.append(f"{v.mean():{fmt}} ({v.min():{fmt}}-{v.max():{fmt}})")
        seeds = " ".join(str(s) for s in sorted(group["seed"]))
        lines.append(f"| {key[0]} | {key[1].upper()} | {key[2]} | {key[3]} | {seeds} | "
                     + " | ".join(cells) + " |")
    trials, episodes = int(frame["trials"].iloc[0]), int(frame["episodes"].iloc[0])
    lines += ["", f"Greedy, {trials} trials x {episodes} episodes per model (trial seeds "
              f"1000-{999 + trials}); mean over seeds (lowest-highest seed)."]
    named = list(dict.fromkeys(frame["variant"]))
    if len(named) == 2:
        lines += ["", *differences(frame, *named)]
    compared = reward_differences(frame)
    if compared:
        lines += ["", *compared]
    lines += ["", *training_curves(frame, name)]
    return "\n".join(lines) + "\n"


def training_curves(frame: pd.DataFrame, name: str, window: int = 250) -> list[str]:
    """The sampled policy's training success and collisions per CAV (``progress.csv``, the mean
    of the last ``window`` episodes) at each quarter of the budget, mean over seeds."""
    runs = frame.drop_duplicates("run")
    curves = {}
    for r in runs.itertuples():
        path = RESULTS / name / r.run / "progress.csv"
        if path.exists():
            p = pd.read_csv(path, usecols=["episode", "success_rate", "collisions_per_cav"])
            curves[r.run] = p.set_index("episode").rolling(window, min_periods=min(window, 50)).mean()
    if not curves:
        return []
    budget = int(min(c.index.max() for c in curves.values()))
    marks = [budget * q // 4 for q in (1, 2, 3, 4)]
    head = " | ".join(f"{m}" for m in marks)
    lines = [f"Training (sampled actions), success (%) / collisions per CAV over the last {window} episodes "
             f"at episodes {', '.join(map(str, marks))}, mean over seeds:", "",
             f"| algorithm | reward | variant | seeds | {head} |", "|---|---|---|---|" + "---|" * len(marks)]
    for (algo, reward, variant), group in runs.groupby(["algo", "reward", "variant"], sort=False):
        have = [curves[r] for r in group["run"] if r in curves]
        if not have:
            continue
        cells = []
        for m in marks:
            success = sum(float(c["success_rate"].asof(m)) for c in have) / len(have)
            collisions = sum(float(c["collisions_per_cav"].asof(m)) for c in have) / len(have)
            cells.append(f"{success:.1f} / {collisions:.3f}")
        lines.append(f"| {algo} | {reward.upper()} | {variant} | {len(have)} | " + " | ".join(cells) + " |")
    return lines


def curves_figure(frame: pd.DataFrame, name: str) -> Path | None:
    """``<name>.png``: the training-time greedy evaluations (``eval_progress.csv``), success and
    collisions per CAV against episodes, one line per algorithm, reward and variant: the mean
    over seeds, the band the seeds' lowest and highest."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = frame.drop_duplicates("run")
    fig, panels = plt.subplots(1, 2, figsize=(10, 3.6))
    drawn = False
    for (algo, reward, variant), group in runs.groupby(["algo", "reward", "variant"], sort=False):
        paths = [RESULTS / name / r / "eval_progress.csv" for r in group["run"]]
        tables = [pd.read_csv(p).set_index("episodes") for p in paths if p.exists()]
        tables = [t[~t.index.duplicated(keep="last")] for t in tables]  # a resumed run's repeat
        if not tables:
            continue
        label = f"{algo} {reward.upper()}" + ("" if variant == "default" else f" {variant}")
        label += f" ({len(tables)} seeds)"
        for ax, col in zip(panels, ("success_rate", "collisions_per_cav"), strict=True):
            joined = pd.concat([t[col] for t in tables], axis=1).sort_index()
            line = ax.plot(joined.index, joined.mean(axis=1), label=label)[0]
            ax.fill_between(joined.index, joined.min(axis=1), joined.max(axis=1), alpha=0.2,
                            color=line.get_color())
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    for ax, ylabel in zip(panels, ("greedy success (%)", "collisions per CAV"), strict=True):
        ax.set_xlabel("training episodes")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    panels[0].legend(fontsize=7)
    fig.suptitle(f"{name}: training-time greedy evaluations (mean over seeds, band: lowest to highest)",
                 fontsize=9)
    fig.tight_layout()
    path = RESULTS / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def difference_cells(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    """Per metric, the mean of ``a``'s seeds minus ``b``'s with its 95 % Welch interval."""
    from sb3_diffrew.report.stats import difference_interval

    cells = []
    for col, digits in METRIC_DIGITS:
        diff, lo, hi = difference_interval(a[col].to_numpy(float), b[col].to_numpy(float))
        cells.append("n/a" if diff != diff else f"{diff:+.{digits}f}" if lo != lo
                     else f"{diff:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]")
    return cells


def differences(frame: pd.DataFrame, first: str, second: str) -> list[str]:
    """``first`` - ``second`` per algorithm, reward and model: the difference of seed means with
    its 95 % Welch interval (the report's), where both have 2 seeds or more."""
    lines = [f"{first} - {second}, mean over seeds [95 % Welch interval; none below 2 seeds a side]:", "",
             "| algorithm | reward | model | seeds | success (points) | LC / CAV-min | collisions / CAV |",
             "|---|---|---|---|---|---|---|"]
    for (algo, reward, model), group in frame.groupby(["algo", "reward", "model"], sort=False):
        a, b = group[group["variant"] == first], group[group["variant"] == second]
        lines.append(f"| {algo} | {reward.upper()} | {model} | {len(a)} vs {len(b)} | "
                     + " | ".join(difference_cells(a, b)) + " |")
    return lines


def reward_differences(frame: pd.DataFrame) -> list[str]:
    """DR - each other reward per algorithm, variant and model: the difference of seed means with
    its 95 % Welch interval (the report's), where both have 2 seeds or more."""
    others = [r for r in dict.fromkeys(frame["reward"]) if r != "dr"]
    if "dr" not in set(frame["reward"]) or not others:
        return []
    lines = ["DR - the other rewards, mean over seeds [95 % Welch interval; none below 2 seeds a side]:", "",
             "| algorithm | variant | model | DR - | seeds | success (points) | LC / CAV-min "
             "| collisions / CAV |", "|---|---|---|---|---|---|---|---|"]
    for (algo, variant, model), group in frame.groupby(["algo", "variant", "model"], sort=False):
        dr = group[group["reward"] == "dr"]
        for other in others:
            rest = group[group["reward"] == other]
            if dr.empty or rest.empty:
                continue
            lines.append(f"| {algo} | {variant} | {model} | {other.upper()} | {len(dr)} vs {len(rest)} | "
                         + " | ".join(difference_cells(dr, rest)) + " |")
    return lines


def variants(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise SystemExit(f"--variant {pair!r}: expected NAME=TRAIN_ARGS (e.g. 'team=--horizon team')")
        out[name] = value
    return out


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--name", required=True, help="results folder benchmarks/results/<name>/")
    p.add_argument("--algos", nargs="+", default=["mappo"])
    p.add_argument("--rewards", nargs="+", default=["dr", "gr", "cr"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--episodes", type=int, default=2000, help="training budget per run")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=ARGS",
                   help="a named setting (train.py arguments); repeatable; default one, 'default'")
    p.add_argument("--args", dest="algo_args", action="append", default=[], metavar="ALGO=ARGS",
                   help="train.py arguments for one algorithm")
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--episodes-eval", type=int, default=50)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--summary-only", action="store_true",
                   help="train nothing: write <name>.csv and .md from the runs kept so far (the command "
                        "in the .md is the one that trains them, without this flag)")
    p.add_argument("--carry", action="store_true",
                   help="train nothing: copy each unfinished run's newest checkpoint (and its compact files) "
                        "into its kept folder, so the same command on a fresh clone resumes it (printed "
                        "for git add -f; a MADQN run's replay buffer over 5 MB is not carried: it restarts)")
    p.add_argument("--success-pick", action="store_true",
                   help="also evaluate the checkpoint that best would be when picked on success alone")
    args = p.parse_args(argv)
    args.extra = extra
    args.algo_args = dict(pair.split("=", 1) for pair in args.algo_args)
    named = variants(args.variant) or {"default": ""}
    # seed-major: every cell's first seed before any second seed
    jobs = [(a, r, v, named[v], s, args) for s in args.seeds for a in args.algos for r in args.rewards
            for v in named]
    if args.carry:
        from sb3_diffrew.sweep.keep import keep_cell

        for a, r, v, _, seed, _ in jobs:
            name = run_name(a, r, v, seed)
            run, kept = RESULTS / f"{args.name}_runs" / name, RESULTS / args.name / name
            if run.is_dir() and not (kept / DRIVER).exists():
                what, files = keep_cell(run, kept)
                print(f"{name}: {what}")
                for path in files:
                    print(f"carried: {path.relative_to(ROOT)}")
        return
    # spawn: each job's evaluation runs its own SUMO, one simulation per process
    if args.summary_only:
        kept = [RESULTS / args.name / run_name(a, r, v, s) / DRIVER for a, r, v, _, s, _ in jobs]
        rows = [row for path in kept if path.exists() for row in pd.read_csv(path).to_dict("records")]
    else:
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=spawn) as pool:
            rows = [row for rows in pool.map(one_run, jobs) for row in rows]
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    frame.to_csv(RESULTS / f"{args.name}.csv", index=False)
    command = "python benchmarks/kept_runs.py " + shlex.join(a for a in sys.argv[1:] if a != "--summary-only")
    (RESULTS / f"{args.name}.md").write_text(summary(frame, command, args.name))
    curves_figure(frame, args.name)
    print((RESULTS / f"{args.name}.md").read_text())


if __name__ == "__main__":
    main()
