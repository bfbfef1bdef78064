"""Run the paper's grid (algorithms x rewards x penetrations x seeds) on Ray Tune.

    python sweep.py --dry-run                                   # the 108 cells and the CPU plan
    python sweep.py --episodes 20 --eval-episodes 5 --name smoke
    python sweep.py --algos mappo --rewards dr gr --seeds 0 1 2 --episodes 2000 --name mappo
    python sweep.py --profile authors --name authors            # the setting of the authors' code
    python sweep.py --address auto --name paper                 # on a running Ray cluster
    python sweep.py --search optuna --trials 20 --algos ippo --rewards dr --penetrations 0.5 \
        --seeds 0 --set-space learning_rate=1e-4:1e-3:log --name tune   # a search on one cell

Each cell is a ``train.py`` run (a plain run folder under ``sweeps/<name>/runs/``) followed by
``evaluate.py`` (--eval-trials x --eval-episodes, the best checkpoint). Without --address a
local Ray is started and this machine's cores are packed with runs; each run asks for
--cpus-per-run CPUs (default: --n-envs + 1, its learner and its env workers). Running the same
command again resumes: finished cells are skipped, interrupted ones continue from their last
checkpoint, failed ones are tried again. Ctrl-C stops the runs; each saves a checkpoint.
Then: ``python -m sb3_diffrew.report sweeps/<name>``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from sb3_diffrew.algos import paper_names
from sb3_diffrew.cli import train
from sb3_diffrew.profiles import PROFILE_NAMES
from sb3_diffrew.run import SAFE_NAME
from sb3_diffrew.sweep import (
    SweepError,
    SweepSpec,
    cell_minutes,
    cell_status,
    check_fits,
    measured_costs,
    record_failures,
    record_spec,
    sweep_dir,
)
from sb3_diffrew.sweep.search import SEARCHERS, parse_space

PAPER_EPISODES = 50_000  # the paper's budget per run (Table 2)
PAPER_NODE_CPUS = 64  # the cluster node --dry-run prices the grid on

PAPER_GRID = {"algos": list(paper_names()), "rewards": ["gr", "cr", "dr"],
              "penetrations": [0.25, 0.5, 0.75, 1.0], "seeds": [0, 1, 2]}


def parse_args(argv: list[str] | None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--algos", nargs="+", default=PAPER_GRID["algos"], help="algorithms axis")
    p.add_argument("--rewards", nargs="+", default=PAPER_GRID["rewards"], help="rewards axis")
    p.add_argument("--penetrations", nargs="+", type=float, default=PAPER_GRID["penetrations"],
                   help="CAV penetration axis")
    p.add_argument("--seeds", nargs="+", type=int, default=PAPER_GRID["seeds"], help="seeds axis")
    p.add_argument("--episodes", type=int, default=50000, help="training budget of every run (paper: 50000)")
    p.add_argument("--profile", choices=PROFILE_NAMES, default="paper",
                   help="settings profile of every run: paper or authors (see train.py)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="train.py --set passed to every run; repeatable")
    p.add_argument("--eval-trials", type=int, default=3, help="evaluation trials per run (paper: 3)")
    p.add_argument("--eval-episodes", type=int, default=1000, help="episodes per trial (paper: 1000)")
    p.add_argument("--n-envs", type=int, default=1, help="env copies (worker processes) of each run")
    p.add_argument("--cpus-per-run", type=float, default=None,
                   help="CPUs Ray reserves per run (default: n-envs + 1). A learner and its workers "
                        "take turns, so 1 packs two --n-envs 1 runs on 2 cores (see README)")
    p.add_argument("--name", default="grid", help="the sweep's folder: <sweep-dir>/<name>")
    p.add_argument("--sweep-dir", type=Path, default=Path("sweeps"),
                   help="folder of sweeps (on a cluster: a filesystem every node mounts at one path)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join ('auto', 'ray://host:10001'); default: a local Ray")
    p.add_argument("--num-cpus", type=int, default=None,
                   help="CPUs of the local Ray (default: this machine's); ignored with --address")
    p.add_argument("--max-concurrent", type=int, default=None, help="cap on runs at once")
    p.add_argument("--max-retries", type=int, default=2, help="retries of a crashed run")
    p.add_argument("--search", choices=SEARCHERS, default="grid",
                   help="grid: every cell of the axes; optuna: an Optuna search over --set-space on "
                        "one cell (one value per axis), maximising its greedy success")
    p.add_argument("--trials", type=int, default=20, help="--search optuna: trials to run")
    p.add_argument("--set-space", action="append", default=[], metavar="KEY=LOW:HIGH[:log]",
                   help="--search optuna: a --set key to search, uniform (integers if both bounds "
                        "are) or log-uniform; repeatable")
    p.add_argument("--dry-run", action="store_true", help="print the cells and the CPU plan, run nothing")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p, p.parse_args(argv)


def require_ray(search: str = "grid") -> None:
    """Ray (and Optuna for a search) drive the sweep, extras of the package: say how to install."""
    try:
        import ray  # noqa: F401
        if search == "optuna":
            import optuna  # noqa: F401
    except ImportError as err:
        raise SweepError(f'sweep.py needs {err.name}, which is not installed here: '
                         'pip install -e ".[sweep]" (or ".[dev]", which includes it)') from None


def check_args(args: argparse.Namespace) -> SweepSpec:
    """The sweep's spec; ValueError naming the bad value. Every cell's train.py configuration
    is built here, so a bad --set or axis value fails before Ray starts."""
    for name in ("algos", "rewards", "penetrations", "seeds"):
        values = getattr(args, name)
        if len(set(values)) != len(values):
            raise ValueError(f"--{name} lists a value twice: {values}")
    if not SAFE_NAME.fullmatch(args.name or ""):
        raise ValueError(f"--name={args.name!r} is not allowed: use letters, digits and . _ + - "
                         "(not first), e.g. grid or mappo_2000")
    for flag, value in (("eval-trials", args.eval_trials), ("eval-episodes", args.eval_episodes)):
        if value < 1:
            raise ValueError(f"--{flag}={value} must be >= 1")
    if args.max_retries < 0:
        raise ValueError(f"--max-retries={args.max_retries} must be >= 0")
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise ValueError("--max-concurrent must be >= 1")
    if args.cpus_per_run is not None and args.cpus_per_run <= 0:
        raise ValueError("--cpus-per-run must be > 0")
    check_search(args)
    spec = SweepSpec(name=args.name, algos=list(args.algos), rewards=list(args.rewards),
                     penetrations=list(args.penetrations), seeds=list(args.seeds), episodes=args.episodes,
                     sets=list(args.set), eval_trials=args.eval_trials, eval_episodes=args.eval_episodes,
                     n_envs=args.n_envs, profile=args.profile)
    names = [c.name for c in spec.cells()]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise ValueError(f"cells {clashes} would share a run folder (penetrations that round to the "
                         f"same name: {list(args.penetrations)}): give penetrations that differ in 6 "
                         "significant digits")
    for cell in spec.cells():
        argv = ["--algo", cell.algo, "--reward", cell.reward, "--penetration", str(cell.penetration),
                "--seed", str(cell.seed), "--episodes", str(spec.episodes), "--n-envs", str(spec.n_envs),
                "--profile", spec.profile,
                *[a for item in spec.sets for a in ("--set", item)]]
        try:
            train.build_config(train.parse_args(argv)[0])
        except SystemExit:  # argparse rejected a choice (an unknown algorithm or reward)
            raise ValueError(f"cell {cell.name}: train.py rejects {' '.join(argv)}") from None
    return spec


def check_search(args: argparse.Namespace) -> None:
    """A search's arguments (ValueError naming the bad one); each dimension's bounds are tried
    as ``--set`` values of the cell, so a key train.py refuses fails before Ray starts."""
    if args.search == "grid":
        if args.set_space:
            raise ValueError("--set-space needs --search optuna")
        return
    many = [f"--{n}" for n in ("algos", "rewards", "penetrations", "seeds") if len(getattr(args, n)) != 1]
    if many:
        raise ValueError(f"--search optuna searches one cell: give one value each to {', '.join(many)}")
    if args.trials < 1:
        raise ValueError(f"--trials={args.trials} must be >= 1")
    dims = parse_space(args.set_space)
    if not dims:
        raise ValueError("--search optuna needs at least one --set-space KEY=LOW:HIGH[:log]")
    for dim in dims:
        for bound in (dim.low, dim.high):
            argv = ["--algo", args.algos[0], "--reward", args.rewards[0], "--profile", args.profile,
                    *[a for item in args.set for a in ("--set", item)], "--set", f"{dim.key}={bound!r}"]
            try:
                train.build_config(train.parse_args(argv)[0])
            except (SystemExit, ValueError) as err:
                raise ValueError(f"--set-space {dim.key}: train.py refuses {dim.key}={bound!r}"
                                 f"{f' ({err})' if isinstance(err, ValueError) else ''}") from None
    args.space = dims


def print_plan(spec: SweepSpec, folder: Path, cpus_per_run: float, cpus: float,
               max_concurrent: int | None) -> None:
    table = Table(title=f"sweep {spec.name}: {len(spec.cells())} cells in {folder}")
    for col in ("cell", "status", "episodes"):
        table.add_column(col)
    counts: dict[str, int] = {}
    for cell in spec.cells():
        status, episodes = cell_status(folder, spec, cell)
        counts[status] = counts.get(status, 0) + 1
        table.add_row(cell.name, status, f"{episodes}/{spec.episodes}")
    Console(width=120).print(table)
    at_once = int(cpus // cpus_per_run)
    if max_concurrent is not None:
        at_once = min(at_once, max_concurrent)
    print(f"{counts}; each run: {spec.n_envs} env copies, {cpus_per_run:g} CPUs reserved; "
          f"{cpus:g} CPUs -> up to {at_once} runs at once; evaluation {spec.eval_trials} x "
          f"{spec.eval_episodes} episodes per run")
    print_costs(spec, folder, cpus_per_run, at_once)


def print_costs(spec: SweepSpec, folder: Path, cpus_per_run: float, at_once: int) -> None:
    """The finished cells' measured minutes, and what the rest and the paper's budget take."""
    costs = measured_costs(folder, spec)
    if not costs:
        print("cost: no cell has finished yet, so nothing is measured")
        return
    table = Table(title="measured per cell (finished cells; medians over rewards and seeds)")
    for col in ("algo", "penetration", "cells", f"train min ({spec.episodes} ep)", "evaluate min"):
        table.add_column(col)
    for cost in sorted(costs.values(), key=lambda c: (c.algo, c.penetration)):
        table.add_row(cost.algo, f"{cost.penetration:g}", str(cost.cells),
                      f"{cost.train_s_per_episode * spec.episodes / 60:.1f}",
                      "?" if cost.evaluate_s is None else f"{cost.evaluate_s / 60:.1f}")
    Console(width=120).print(table)
    unmeasured = sorted({c.algo for c in spec.cells() if cell_minutes(costs, c, 1) is None})
    todo = [c for c in spec.cells() if cell_status(folder, spec, c)[0] != "done"]
    node = max(1, int(PAPER_NODE_CPUS // cpus_per_run))

    def hours(cells, episodes: int, runs_at_once: int) -> str:
        minutes = sum(cell_minutes(costs, c, episodes) or 0.0 for c in cells)
        return f"{minutes / runs_at_once / 60:.1f} h"

    print(f"cost at this machine's per-run speed ({cpus_per_run:g} CPUs a run), training by "
          f"episodes, the nearest measured penetration standing in for the others:")
    print(f"  the {len(todo)} cells not done: {hours(todo, spec.episodes, at_once)} here ({at_once} at once)")
    for episodes in sorted({spec.episodes, PAPER_EPISODES}):
        here, there = hours(spec.cells(), episodes, at_once), hours(spec.cells(), episodes, node)
        print(f"  all {len(spec.cells())} cells at {episodes} episodes: {here} here, {there} on one "
              f"{PAPER_NODE_CPUS}-core node ({node} at once)")
    if unmeasured:
        print(f"  (without {', '.join(unmeasured)}: no cell of it has finished)")


def main(argv: list[str] | None = None) -> int:
    parser, args = parse_args(argv)
    try:
        spec = check_args(args)
        cpus_per_run = args.cpus_per_run if args.cpus_per_run is not None else spec.n_envs + 1
        folder = sweep_dir(args.sweep_dir, spec.name)
        local_cpus = args.num_cpus or os.cpu_count() or 1
        if args.address is None:
            check_fits(cpus_per_run, local_cpus)
        if args.dry_run:
            if args.search != "grid":
                print(f"search {args.search}: {args.trials} trials of {spec.cells()[0].name} over "
                      + ", ".join(f"{d.key} in [{d.low:g}, {d.high:g}]{' (log)' if d.log else ''}"
                                  for d in args.space) + f"; results in {folder}")
                return 0
            print_plan(spec, folder, cpus_per_run, local_cpus, args.max_concurrent)
            return 0
        require_ray(args.search)
        record_spec(folder, spec)
    except (ValueError, SweepError) as err:
        parser.error(str(err))
    except OSError as err:
        parser.error(f"cannot use sweep folder: {err}")
    if args.search != "grid":
        return search_main(args, spec, folder, cpus_per_run)
    todo = [c for c in spec.cells() if cell_status(folder, spec, c)[0] != "done"]
    if not todo:
        print(f"all {len(spec.cells())} cells of {folder} are done; report: "
              f"python -m sb3_diffrew.report {folder}")
        return 0
    failures = run_cells(args, spec, folder, todo, cpus_per_run,
                         "every run saved a checkpoint; run the same command to go on")
    if isinstance(failures, int):
        return failures
    left = [c for c in spec.cells() if cell_status(folder, spec, c)[0] != "done"]
    print(f"\n{len(spec.cells()) - len(left)}/{len(spec.cells())} cells done in {folder}"
          + (f"; {len(failures)} failed after {args.max_retries} retries (see {folder}/failures.csv)"
             if failures else "")
          + (f"; {len(left)} not done: run the same command to go on" if left else "")
          + f"\nreport: python -m sb3_diffrew.report {folder}")
    return 1 if failures or left else 0


def run_cells(args: argparse.Namespace, spec: SweepSpec, folder: Path, cells: list, cpus_per_run: float,
              stopped: str, search: tuple | None = None) -> list | int:
    """``run_sweep`` with the command's handling: the failures (recorded), or the exit code."""
    from sb3_diffrew.sweep import run_sweep

    try:
        _, failures = run_sweep(spec, folder, cells, cpus_per_run, args.address, args.num_cpus,
                                args.max_concurrent, args.max_retries, not args.no_progress, search=search)
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nstopped: {stopped}", file=sys.stderr)
        return 130
    if failures:
        record_failures(folder, failures)
    return failures


def search_main(args: argparse.Namespace, spec: SweepSpec, folder: Path, cpus_per_run: float) -> int:
    from sb3_diffrew.sweep.search import BEST_CONFIG, SEARCH_FILE, record_results

    failures = run_cells(args, spec, folder, spec.cells(), cpus_per_run,
                         "finished trials are kept; run the same command to add trials",
                         search=(args.space, args.trials))
    if isinstance(failures, int):
        return failures
    best = record_results(folder, spec, args.space)
    if best is None:
        print(f"no trial of {folder} finished", file=sys.stderr)
        return 1
    print(f"\nbest trial: {best.name} (every trial: {folder / SEARCH_FILE})\n"
          f"its configuration: {folder / BEST_CONFIG}; train it again with\n"
          f"  python train.py --config {folder / BEST_CONFIG}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
