"""Learning curves to judge a candidate change: success, lane changes and collisions against
episodes, for each algorithm and GR, CR and DR, over seeds, with greedy and sampled actions.

    python benchmarks/learning_curve.py [--algos ippo madqn qmix] [--rewards gr cr dr]
        [--seeds 0 1 2] [--episodes 2000] [--every 500] [--eval-episodes 20] [--jobs 2]
        [--args "madqn=--set normalize_reward=true"] [--out benchmarks/results/learning_curve]
        [-- train.py arguments for every run]
    python benchmarks/learning_curve.py --runs RUN [RUN ...] [--every 500] [--out ...]

Each (algorithm, reward, seed) is one ``train.py`` run in ``<out>_runs/<algo>_<reward>_s<seed>``,
checkpointed every ``--every`` episodes, with the arguments after ``--`` and those ``--args``
gives its algorithm. A run already finished there is evaluated, not trained again, and each
model's rows are kept in the run folder as they are evaluated (``curve_e<eval-episodes>.csv``),
so a benchmark that stopped resumes by repeating its command. ``--runs`` evaluates run folders you
already have instead (algorithm, reward and seed read from their ``config.yaml``). ``--jobs``
trains and evaluates that many runs at a time (speed only: each run is the run ``train.py``
makes alone).

Every checkpoint nearest a multiple of ``--every``, and the ``final`` model, is evaluated with
the evaluation protocol (1 trial of ``--eval-episodes`` episodes on a seed of its own), greedy
and ``--stochastic``, beside ``keep`` and ``sumo`` on the same episodes. Writes ``<out>.csv``
(one row per run, checkpoint and mode), ``<out>.png`` (mean and min-max band over seeds) and
``<out>.md`` (the table for the docs), and prints the final models' numbers, one line per
(algorithm, reward, mode): ``algo=<a> reward=<r> mode=<greedy|stochastic> episodes=<n>
success=<pct> min_success=<pct> lc_freq=<n> collisions_per_cav=<n>``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import shlex
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from sb3_diffrew.evaluation import evaluate_reference, evaluate_run  # noqa: E402
from sb3_diffrew.run import checkpoints, load_config  # noqa: E402

METRICS = (("success_rate_mean", "Succ. Rate (%)"), ("lc_freq_mean", "LC. Freq. (times/min)"),
           ("collisions_per_cav_mean", "Collisions per CAV"))
COLOURS = {"gr": "tab:blue", "cr": "tab:orange", "dr": "tab:green"}
EVAL_SEED = 5000  # + the run's seed: one evaluation seed per training seed, all modes alike


def train_command(algo: str, reward: str, seed: int, args, extra: list[str], run_dir: Path) -> list[str]:
    return [sys.executable, "-m", "sb3_diffrew.cli.train", "--algo", algo, "--reward", reward,
            "--seed", str(seed), "--episodes", str(args.episodes), "--checkpoint-every", str(args.every),
            "--no-progress", "--run-dir", str(run_dir), "--run-name", f"{algo}_{reward}_s{seed}",
            *shlex.split(args.algo_args.get(algo, "")), *extra]


def train(cmd: list[str], run: Path) -> Path:
    """Train one run unless it finished before (its ``final`` model is there)."""
    if not (run / "final.safetensors").exists():
        if run.exists():  # a run cut off before its end: start it again from scratch
            raise SystemExit(f"{run} exists without a final model: remove it or pass --resume "
                             f"to train.py yourself, then repeat this command")
        log = run.with_suffix(".log")
        with open(log, "w") as out:
            done = subprocess.run(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        if done.returncode:
            raise SystemExit(f"training failed (exit {done.returncode}), see {log}")
    return run


def evaluated_models(run: Path, every: int) -> list[tuple[int, Path]]:
    """(episodes, model) for the checkpoint nearest each multiple of ``every``, and ``final``."""
    found = {int(p.stem.split("_")[1]): p for p in checkpoints(run)}
    final_episodes = load_config(run).episodes
    picked = {}
    for target in range(every, final_episodes, every):
        if found:
            nearest = min(found, key=lambda e: abs(e - target))
            picked[nearest] = found[nearest]
    picked[final_episodes] = run / "final.safetensors"
    return sorted(picked.items())


def train_and_evaluate(cmd: list[str] | None, run: Path, every: int, eval_episodes: int) -> list[dict]:
    """One run's rows, in a worker process of its own: libsumo holds one simulation per
    process, so evaluations run beside each other only in separate processes."""
    if cmd is not None:
        train(cmd, run)
    return curve_rows(run, every, eval_episodes)


def curve_rows(run: Path, every: int, eval_episodes: int) -> list[dict]:
    """The run's rows, each model's written to ``<run>/curve_e<eval_episodes>.csv`` as soon as
    it is evaluated: a benchmark cut off keeps what it had and repeating it goes on from there."""
    cfg = load_config(run)
    cache = run / f"curve_e{eval_episodes}.csv"
    done = pd.read_csv(cache) if cache.exists() else pd.DataFrame()
    models = evaluated_models(run, every)
    for episodes, model in models:
        if not done.empty and (done["episodes"] == episodes).any():
            continue
        rows = []
        for mode in ("greedy", "stochastic"):
            row = evaluate_run(model, trials=1, episodes=eval_episodes, seed=EVAL_SEED + cfg.seed,
                               show_progress=False, deterministic=mode == "greedy")
            rows.append({"algo": cfg.algo, "reward": cfg.reward, "seed": cfg.seed, "episodes": episodes,
                         "mode": mode, **{key: row[key] for key, _ in METRICS}})
        done = pd.concat([done, pd.DataFrame(rows)], ignore_index=True)
        done.to_csv(cache, index=False)
    wanted = {episodes for episodes, _ in models}
    return done[done["episodes"].isin(wanted)].sort_values(["episodes", "mode"]).to_dict("records")


def reference_rows(runs: list[Path], eval_episodes: int) -> list[dict]:
    """``keep`` and ``sumo`` on each run's evaluation episodes (its scenario and seed)."""
    rows = []
    for seed, run in {load_config(r).seed: r for r in runs}.items():
        scenario = load_config(run).scenario
        for policy in ("keep", "sumo"):
            row = evaluate_reference(policy, scenario, trials=1, episodes=eval_episodes,
                                     seed=EVAL_SEED + seed, show_progress=False)
            rows.append({"policy": policy, "seed": seed, **{key: row[key] for key, _ in METRICS}})
    return rows


def markdown(frame: pd.DataFrame, references: pd.DataFrame, command: str) -> str:
    """Success per evaluated checkpoint (mean over seeds, worst seed in brackets), then the
    final model's lane changes and collisions, for each algorithm, reward and mode."""
    columns = sorted(frame["episodes"].unique())
    lines = [f"`{command}`", "",
             "| algorithm | reward | actions | " + " | ".join(f"success at {e} (%)" for e in columns)
             + " | final LC / CAV-min | final collisions / CAV |",
             "|---|---|---|" + "---|" * (len(columns) + 2)]
    for (algo, reward, mode), group in frame.groupby(["algo", "reward", "mode"], sort=False):
        by_episode = group.groupby("episodes")["success_rate_mean"].agg(["mean", "min"])
        cells = [f"{by_episode.loc[e, 'mean']:.1f} ({by_episode.loc[e, 'min']:.1f})"
                 if e in by_episode.index else "" for e in columns]
        final = group[group["episodes"] == group["episodes"].max()]
        lines.append(f"| {algo} | {reward.upper()} | {mode} | " + " | ".join(cells) + _tail(final))
    for policy, group in references.groupby("policy"):
        success = f"{group['success_rate_mean'].mean():.1f} ({group['success_rate_mean'].min():.1f})"
        lines.append(f"| `{policy}` | | | " + " | ".join([success] * len(columns)) + _tail(group))
    seeds = sorted(frame["seed"].unique())
    lines += ["", f"Seeds {', '.join(map(str, seeds))}; each model on 1 x "
              f"{int(frame.attrs.get('eval_episodes', 0))} episodes (seed {EVAL_SEED} + the run's seed)."]
    return "\n".join(lines) + "\n"


def _tail(rows: pd.DataFrame) -> str:
    return f" | {rows['lc_freq_mean'].mean():.1f} | {rows['collisions_per_cav_mean'].mean():.3f} |"


def plot(frame: pd.DataFrame, out: Path) -> None:
    algos = list(dict.fromkeys(frame["algo"]))
    fig, axes = plt.subplots(len(algos), len(METRICS), figsize=(5 * len(METRICS), 4 * len(algos)),
                             squeeze=False)
    for row, algo in zip(axes, algos):
        _panels(row, frame[frame["algo"] == algo], algo)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _panels(axes, frame: pd.DataFrame, algo: str) -> None:
    for ax, (key, label) in zip(axes, METRICS):
        ax.set_title(algo.upper())
        for (reward, mode), group in frame.groupby(["reward", "mode"]):
            stats = group.groupby("episodes")[key].agg(["mean", "min", "max"])
            style = "-" if mode == "greedy" else "--"
            ax.plot(stats.index, stats["mean"], style, color=COLOURS.get(reward),
                    label=f"{reward.upper()} {mode}")
            ax.fill_between(stats.index, stats["min"], stats["max"], alpha=0.15,
                            color=COLOURS.get(reward))
        ax.set_xlabel("training episodes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)


def algo_args(pairs: list[str]) -> dict[str, str]:
    parsed = {}
    for pair in pairs:
        algo, sep, rest = pair.partition("=")
        if not sep:
            raise SystemExit(f"--args {pair!r}: expected ALGO=ARGUMENTS, "
                             "e.g. 'madqn=--set normalize_reward=true'")
        parsed[algo] = rest
    return parsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["ippo", "madqn", "qmix"])
    parser.add_argument("--rewards", nargs="+", default=["gr", "cr", "dr"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--every", type=int, default=500, help="episodes between evaluated checkpoints")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs trained and evaluated at a time (speed only)")
    parser.add_argument("--args", dest="algo_args", action="append", default=[],
                        help="ALGO=ARGUMENTS: train.py arguments for that algorithm's runs")
    parser.add_argument("--runs", type=Path, nargs="+", help="evaluate these run folders instead of training")
    parser.add_argument("--out", type=Path, default=Path("learning_curve"))
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]
    args.algo_args = algo_args(args.algo_args)
    # Before the first run, not after the last: a missing folder once cost 15 minutes of runs.
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.runs:
        jobs = [(None, run) for run in args.runs]
    else:
        run_dir = args.out.parent / f"{args.out.name}_runs"
        run_dir.mkdir(exist_ok=True)
        jobs = [(train_command(a, r, s, args, extra, run_dir), run_dir / f"{a}_{r}_s{s}")
                for a in args.algos for r in args.rewards for s in args.seeds]
    runs = [run for _, run in jobs]
    # spawn: a worker starts its own libsumo, never a copy of this process's state
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as pool:
        done = [pool.submit(train_and_evaluate, cmd, run, args.every, args.eval_episodes)
                for cmd, run in jobs]
        rows = [row for job in done for row in job.result()]
    frame = pd.DataFrame(rows)
    frame.attrs["eval_episodes"] = args.eval_episodes
    frame.to_csv(args.out.with_suffix(".csv"), index=False)
    plot(frame, args.out.with_suffix(".png"))
    command = "python benchmarks/learning_curve.py " + shlex.join(sys.argv[1:])
    references = pd.DataFrame(reference_rows(runs, args.eval_episodes))
    args.out.with_suffix(".md").write_text(markdown(frame, references, command))
    finals = frame.loc[frame.groupby(["algo", "reward", "seed", "mode"])["episodes"].idxmax()]
    for (algo, reward, mode), group in finals.groupby(["algo", "reward", "mode"], sort=False):
        print(f"algo={algo} reward={reward} mode={mode} episodes={int(group['episodes'].max())} "
              f"success={group['success_rate_mean'].mean():.1f} "
              f"min_success={group['success_rate_mean'].min():.1f} "
              f"lc_freq={group['lc_freq_mean'].mean():.2f} "
              f"collisions_per_cav={group['collisions_per_cav_mean'].mean():.3f}")


if __name__ == "__main__":
    main()
