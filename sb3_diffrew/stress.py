"""The stress matrix: learned drivers, greedy, under conditions they were not trained on.

    python -m sb3_diffrew.stress RUN [RUN ...] [--out stress/] [--trials 3] [--episodes 50] [--jobs 2]
        [--axis penetration=0.25,0.5,0.75,1.0] [--axis flow_per_lane=250,500,1000,1500] ...

Each axis is varied on its own from each run's own scenario (the others stay the run's), and
every model drives the same episodes as ``keep`` and SUMO's driver (``sumo``) there. The
default axes: penetration 25-100 %; flow from free flow to congestion (250-1500 vehicles per
hour per lane); sensor noise on what the CAVs observe of positions and speeds (sigma 0, 0.5,
1, 2 m and m/s at once: ``noise``); human drivers' imperfection (Krauss ``sigma``), headway
(``tau``) and lane-change aggressiveness (``lcAssertive``). Runs of one setting, algorithm and
reward are one driver, their seeds its replicates: each cell is the mean over seeds of the
seeds' ``best`` models with a 95 % Student-t interval, clipped to the metric's range (none
with one seed).

Writes ``stress.csv`` (one row per condition and model or reference), ``stress.md`` (a table
per axis) and ``stress_success.png`` / ``stress_collisions.png`` (heat maps, the interval's
half-width in each cell) into ``--out``. Every evaluated row is kept in
``--out/rows/<protocol>/`` as it finishes, so a stopped command goes on where it was; nothing
is written into the run folders (a stress evaluation is never the run's own table).

The ``--failures`` worst cells (lowest success, then most collisions, of a learned driver) link
to their failures: each seed's model drives that condition's episodes again, and
``--out/failures/<axis>=<value>/<run>/failures.csv`` lists every collision, wrong-lane exit
and stall with the command that replays it (``python -m sb3_diffrew.replay ... --condition``),
the first ``--clips`` of them filmed beside it; ``stress.md`` ends with the table of them.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .conditions import check_condition, env_overrides

DEFAULT_AXES: dict[str, list[float]] = {
    "penetration": [0.25, 0.5, 0.75, 1.0],
    "flow_per_lane": [250.0, 500.0, 1000.0, 1500.0],
    "noise": [0.0, 0.5, 1.0, 2.0],
    "hdv_sigma": [0.0, 0.5, 0.9],
    "hdv_tau": [0.5, 1.0, 2.0],
    "hdv_lc_assertive": [0.5, 1.0, 2.0],
}
REFERENCES = ("keep", "sumo")
METRICS = ("success_rate", "collisions_per_cav", "lc_freq", "avg_speed")
# with --objectives: success per objective (the merging zone's ramp CAVs are ``right``)
OBJECTIVE_COLUMNS = {"success_rate_left": "left", "success_rate_straight": "straight",
                     "success_rate_right": "right"}


def driver_of(run: Path) -> str:
    """The driver a run is a seed of: its algorithm, reward and setting."""
    from .run import load_config
    from .settings import setting_id, setting_label

    cfg = load_config(run)
    return f"{cfg.algo}+{cfg.reward} ({setting_id(setting_label(cfg))})"


def _digest(data: bytes) -> str:
    import hashlib

    return hashlib.sha1(data).hexdigest()[:8]


def row_key(run: Path) -> str:
    """A model's name in ``rows/``: its run folder's name and a digest of its ``best`` model
    (two sweeps' runs may share a name; a clone elsewhere finds its rows again)."""
    return f"{Path(run).name}-{_digest((Path(run) / 'best.safetensors').read_bytes())}"


def scenario_key(run: Path) -> str:
    """A digest of the scenario ``run`` drives: the references' rows are one per scenario."""
    from .run import load_config

    scenario = load_config(Path(run)).scenario.to_dict()
    return _digest(json.dumps(scenario, sort_keys=True, default=str).encode())


def row_path(job: tuple) -> Path:
    """Where a job's row is kept: ``rows/<protocol>/<axis>=<value>__<model or reference>.json``."""
    target, axis, value, *_, rows_dir = job
    name = f"{target[0]}@{scenario_key(Path(target[1]))}" if isinstance(target, tuple) \
        else row_key(Path(target))
    return Path(rows_dir) / f"{axis}={value:g}__{name}.json"


def evaluate_one(job: tuple) -> dict[str, Any]:
    """One (condition, model or reference) on the protocol; the row is kept in ``rows/``."""
    target, axis, value, trials, episodes, seed, rows_dir = job
    path = row_path(job)
    name = path.stem.split("__", 1)[1]
    if path.exists():
        return json.loads(path.read_text())
    import torch

    from .evaluation import evaluate_reference, open_model, run_trials, table_row
    from .run import load_config, validate_loaded

    torch.set_num_threads(1)
    overrides = env_overrides(axis, value)
    if isinstance(target, tuple):  # (reference policy, the run whose scenario it drives)
        policy, run = target
        cfg = load_config(Path(run))
        row = evaluate_reference(policy, cfg.scenario.replace(**overrides, render_mode=None), trials,
                                 episodes, seed, show_progress=False)
        row.update(driver=policy, run=name, seed=cfg.seed)
    else:
        run = Path(target)
        cfg = load_config(run)
        validate_loaded(cfg, run)
        model_path = run / "best.safetensors"
        env_cfg = cfg.scenario.replace(**overrides, render_mode=None)
        venv, model = open_model(cfg, model_path, env_cfg)
        results = run_trials(model, venv, trials, episodes, seed, show_progress=False)  # closes venv
        row = table_row({"run": run.name, "model": "best", "algo": cfg.algo, "reward": cfg.reward},
                        env_cfg, trials, episodes, results, "greedy")
        row.update(driver=driver_of(run), seed=cfg.seed)
    row.update(axis=axis, value=value)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({k: v for k, v in row.items() if k != "checkpoint"}, default=float))
    tmp.replace(path)
    return json.loads(path.read_text())


def jobs_for(runs: list[Path], axes: dict[str, list[float]], trials: int, episodes: int, seed: int,
             rows_dir: Path) -> list[tuple]:
    """Every (model, condition), and the references on each run's scenario (its seed's traffic
    is the same for every model of that scenario, so one reference per distinct scenario)."""
    from .run import load_config

    jobs: list[tuple] = []
    seen: set[tuple] = set()
    for axis, values in axes.items():
        for value in values:
            for run in runs:
                jobs.append((str(run), axis, value, trials, episodes, seed, str(rows_dir)))
                scenario = json.dumps(load_config(run).scenario.to_dict(), sort_keys=True, default=str)
                for policy in REFERENCES:
                    if (policy, axis, value, scenario) not in seen:
                        seen.add((policy, axis, value, scenario))
                        jobs.append(((policy, str(run)), axis, value, trials, episodes, seed, str(rows_dir)))
    return jobs


def summarise(rows: list[dict[str, Any]]):
    """Per (axis, value, driver): the mean over seeds of each metric with its t interval."""
    import pandas as pd

    from .report.stats import mean_interval

    frame = pd.DataFrame(rows)
    out = []
    for (axis, value, driver), group in frame.groupby(["axis", "value", "driver"], sort=False):
        line = {"axis": axis, "value": float(value), "driver": driver, "seeds": int(group["seed"].nunique())}
        for metric in (*METRICS, *OBJECTIVE_COLUMNS):
            if f"{metric}_mean" not in group:  # a row kept before per-objective success existed
                line.update({metric: np.nan, f"{metric}_lo": np.nan, f"{metric}_hi": np.nan})
                continue
            values = group[f"{metric}_mean"].to_numpy(dtype=float)
            mean, lo, hi = mean_interval(values[np.isfinite(values)]) if np.isfinite(values).any() \
                else (np.nan, np.nan, np.nan)
            top = 100.0 if metric.startswith("success_rate") else np.inf  # a share cannot leave its range
            line.update({metric: mean, f"{metric}_lo": float(np.clip(lo, 0.0, top)),
                         f"{metric}_hi": float(np.clip(hi, 0.0, top))})
        out.append(line)
    return pd.DataFrame(out)


def _cell(mean: float, lo: float, hi: float, digits: int) -> str:
    if mean != mean:
        return "n/a"
    return f"{mean:.{digits}f}" if lo != lo else f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _as_numbers(fields: dict[str, Any]) -> str:
    """A scenario's fields as one string, 250 and 250.0 alike (an axis sets floats)."""
    same = {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in fields.items()}
    return json.dumps(same, sort_keys=True, default=str)


def worst_cells(summary, count: int, runs: Sequence[Path] = ()) -> list[tuple[str, float, str]]:
    """The ``count`` (axis, value, driver) cells of learned drivers with the lowest success, then
    the most collisions per CAV; only cells where something failed. Two axes' cells that are the
    same scenario (each axis at the run's own value) count once, given the ``runs``."""
    from .run import load_config

    if count <= 0:
        return []
    scenarios = {driver_of(run): load_config(run).scenario for run in runs}
    ours = summary[~summary["driver"].isin(REFERENCES)]
    ours = ours[(ours["success_rate"] < 100.0) | (ours["collisions_per_cav"] > 0.0)]
    ranked = ours.sort_values(["success_rate", "collisions_per_cav"], ascending=[True, False], kind="stable")
    picked: list[tuple[str, float, str]] = []
    seen: set[tuple[str, str]] = set()
    for r in ranked.itertuples():
        scenario = scenarios.get(r.driver)
        same = r.axis if scenario is None else _as_numbers(
            scenario.replace(**env_overrides(r.axis, float(r.value))).to_dict())
        if (r.driver, same) in seen:
            continue
        seen.add((r.driver, same))
        picked.append((r.axis, float(r.value), r.driver))
        if len(picked) >= count:
            break
    return picked


def failure_jobs(cells: list[tuple[str, float, str]], runs: list[Path], trials: int, episodes: int,
                 seed: int, clips: int, out: Path) -> list[tuple]:
    """One job per (worst cell, seed's run of its driver)."""
    by_driver: dict[str, list[Path]] = {}
    for run in runs:
        by_driver.setdefault(driver_of(run), []).append(run)
    return [(str(run), axis, value, trials, episodes, seed, clips,
             str(out / "failures" / f"{axis}={value:g}"))
            for axis, value, driver in cells for run in by_driver.get(driver, [])]


def find_cell_failures(job: tuple, compute: bool = True) -> dict[str, Any] | None:
    """One run's failures under one condition (kept: found again from its ``failures.csv``);
    ``compute=False`` reads what is kept only (None if nothing is)."""
    import pandas as pd

    from .replay import save_failures

    run, axis, value, trials, episodes, seed, clips, folder = job
    table = Path(folder) / Path(run).name / "failures.csv"
    if not table.exists():
        if not compute:
            return None
        import torch

        torch.set_num_threads(1)
        save_failures(Path(run), Path(folder), trials, episodes, seed, clips, condition=(axis, value))
    found = pd.read_csv(table)
    clip = found["clip"].dropna()
    return {"axis": axis, "value": value, "driver": driver_of(Path(run)), "run": Path(run).name,
            "table": table, "counts": found["outcome"].value_counts().to_dict(),
            "clip": table.parent / clip.iloc[0] if len(clip) else None,
            "command": found["command"].iloc[0] if len(found) else None}


def failure_section(found: list[dict[str, Any]], summary, out: Path) -> list[str]:
    """The worst cells' failures, linked from ``out/stress.md``."""
    lines = ["### Worst cells: failures you can replay", "",
             "Each seed's model drove the cell's episodes again; every failure is listed with the "
             "command that replays it (the same trial seed, episode and decision), the first filmed.", "",
             "| axis | value | driver | success (%) | run | collisions | wrong lane | stalled | "
             "failures | first, filmed | replay the first |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for f in found:
        cell = summary[(summary["axis"] == f["axis"]) & (summary["value"] == f["value"])
                       & (summary["driver"] == f["driver"])]
        success = f"{cell['success_rate'].iloc[0]:.1f}" if len(cell) else "n/a"
        link = f["table"].relative_to(out).as_posix()
        clip = f"[clip]({f['clip'].relative_to(out).as_posix()})" if f["clip"] is not None else "none"
        command = f"`{f['command']}`" if f["command"] else "no failure in these episodes"
        counts = [f["counts"].get(k, 0) for k in ("collision", "wrong_lane", "stalled")]
        lines.append(f"| {f['axis']} | {f['value']:g} | {f['driver']} | {success} | {f['run']} | "
                     + " | ".join(map(str, counts)) + f" | [failures.csv]({link}) | {clip} | {command} |")
    return [*lines, ""]


def legend(runs: list[Path]) -> dict[str, str]:
    """Each driver's name and the setting it names (its profile and what it changes)."""
    from .run import load_config
    from .settings import setting_label

    return {driver_of(run): setting_label(load_config(run)) for run in runs}


def markdown(summary, command: str, trials: int, episodes: int, seed: int,
             objectives: tuple[str, ...] = (), drivers: dict[str, str] | None = None) -> str:
    """A table per axis; ``objectives``: also the success of those objectives' CAVs alone;
    ``drivers``: each driver's setting, listed under the command."""
    lines = [f"`{command}`", "",
             f"Greedy `best` models, {trials} trials x {episodes} episodes per condition (trial seeds "
             f"{seed}-{seed + trials - 1}), beside `keep` and SUMO's driver on the same episodes; mean "
             "over seeds [95 % t interval; none with one seed]. Each axis varied alone from each run's "
             "scenario.", ""]
    if drivers:
        lines += ["Drivers:", "", *(f"- `{name}`: {label}" for name, label in sorted(drivers.items())), ""]
    for axis, group in summary.groupby("axis", sort=False):
        extra = "".join(f" {name} success (%) |" for name in objectives)
        lines += [f"### {axis}", "", f"| value | driver | seeds | success (%) |{extra} collisions / CAV "
                  "| LC / CAV-min | Avg. Speed (m/s) |", "|---|---|---|---|" + "---|" * len(objectives)
                  + "---|---|---|"]
        for r in group.itertuples():
            cells = [_cell(getattr(r, f"success_rate_{n}"), getattr(r, f"success_rate_{n}_lo"),
                           getattr(r, f"success_rate_{n}_hi"), 1) for n in objectives]
            by_objective = "".join(f" {cell} |" for cell in cells)
            lines.append(f"| {r.value:g} | {r.driver} | {r.seeds} | "
                         f"{_cell(r.success_rate, r.success_rate_lo, r.success_rate_hi, 1)} |{by_objective} "
                         f"{_cell(r.collisions_per_cav, r.collisions_per_cav_lo, r.collisions_per_cav_hi, 3)}"
                         " | "
                         f"{_cell(r.lc_freq, r.lc_freq_lo, r.lc_freq_hi, 1)} | "
                         f"{_cell(r.avg_speed, r.avg_speed_lo, r.avg_speed_hi, 2)} |")
        sumo = group[group["driver"] == "sumo"]
        failing = sumo[sumo["success_rate"] < 99.0]
        if axis == "flow_per_lane" and len(sumo):
            tail = f"; below that from {failing['value'].min():g}." if len(failing) else " (every flow here)."
            lines += ["", "SUMO's driver succeeds for at least 99 % of CAVs up to "
                      f"{sumo[sumo['success_rate'] >= 99.0]['value'].max():g} veh/h/lane" + tail]
        lines.append("")
    return "\n".join(lines)


def heat_maps(summary, out: Path, objectives: tuple[str, ...] = ()) -> list[Path]:
    """One figure per metric (success, collisions, and the success of each of ``objectives``'
    CAVs): a panel per axis, drivers x values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    figures = [("success_rate", "success (%)", "viridis", 0),
               ("collisions_per_cav", "collisions per CAV", "magma_r", 3),
               *((f"success_rate_{name}", f"{name} success (%)", "viridis", 0) for name in objectives)]
    for metric, label, cmap, digits in figures:
        axes_names = list(dict.fromkeys(summary["axis"]))
        fig, panels = plt.subplots(1, len(axes_names), figsize=(4.2 * len(axes_names), 3.2), squeeze=False)
        for ax, name in zip(panels[0], axes_names):
            group = summary[summary["axis"] == name]
            drivers = list(dict.fromkeys(group["driver"]))
            values = sorted(set(group["value"]))
            grid = np.full((len(drivers), len(values)), np.nan)
            half = np.full_like(grid, np.nan)
            for r in group.itertuples():
                i, j = drivers.index(r.driver), values.index(r.value)
                grid[i, j] = getattr(r, metric)
                half[i, j] = (getattr(r, f"{metric}_hi") - getattr(r, f"{metric}_lo")) / 2
            top = float(np.nanmax(grid)) if np.isfinite(grid).any() else 0.0
            vmax = 100.0 if metric.startswith("success_rate") else max(0.05, top)
            ax.imshow(grid, cmap=cmap, vmin=0.0, vmax=vmax, aspect="auto")
            for i in range(len(drivers)):
                for j in range(len(values)):
                    if np.isfinite(grid[i, j]):
                        spread = f"\n±{half[i, j]:.{digits}f}" if np.isfinite(half[i, j]) else ""
                        text = f"{grid[i, j]:.{digits}f}{spread}"
                        ax.text(j, i, text, ha="center", va="center", fontsize=7, color="white")
            ax.set_xticks(range(len(values)), [f"{v:g}" for v in values])
            ax.set_yticks(range(len(drivers)), drivers, fontsize=7)
            ax.set_title(name, fontsize=9)
        fig.suptitle(f"{label} under conditions not trained on (mean over seeds, ± half the 95 % interval)",
                     fontsize=9)
        fig.tight_layout()
        name = metric.split("_")[0] if metric in METRICS else f"success_{metric.rpartition('_')[2]}"
        path = out / f"stress_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def failures_of(summary, runs: list[Path], args: argparse.Namespace, out: Path) -> list[dict[str, Any]]:
    """The worst cells' failures: found now (in parallel), or, with ``--summary-only``, what is kept."""
    cells = worst_cells(summary, args.failures, runs)
    jobs = failure_jobs(cells, runs, args.trials, args.episodes, args.seed, args.clips, out)
    if args.summary_only or not jobs:
        kept = (find_cell_failures(job, compute=False) for job in jobs)
        return [f for f in kept if f is not None]
    from tqdm import tqdm

    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(tqdm(pool.map(find_cell_failures, jobs), total=len(jobs), unit="run",
                         desc="worst cells' failures"))


def parse_axes(items: list[str]) -> dict[str, list[float]]:
    if not items:
        return dict(DEFAULT_AXES)
    axes = {}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep or not name.isidentifier():
            raise ValueError(f"--axis {item!r}: give NAME=V1,V2,... with NAME one of {sorted(DEFAULT_AXES)} "
                             "or a float field of the runs' scenario")
        try:
            axes[name] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"--axis {item!r}: the values must be numbers") from None
        if not axes[name]:
            raise ValueError(f"--axis {item!r}: give at least one value")
    return axes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sb3_diffrew.stress", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders (their best models)")
    p.add_argument("--axis", action="append", default=[], metavar="NAME=V1,V2,...",
                   help=f"an axis and its values (repeatable; default all of {sorted(DEFAULT_AXES)})")
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1000, help="seed of the first trial")
    p.add_argument("--jobs", type=int, default=1, help="conditions evaluated at a time (speed only)")
    p.add_argument("--out", type=Path, default=Path("stress"))
    p.add_argument("--objectives", nargs="+", default=[], choices=list(OBJECTIVE_COLUMNS.values()),
                   help="also tabulate the success of these objectives' CAVs alone (merge-v0: right, "
                        "its ramp's CAVs; straight, the mainline's)")
    p.add_argument("--failures", type=int, default=3,
                   help="link this many worst cells to their failures, each replayable (0: none)")
    p.add_argument("--clips", type=int, default=1, help="failures filmed per run in each worst cell")
    p.add_argument("--summary-only", action="store_true",
                   help="evaluate nothing: the tables and heat maps of the rows kept so far")
    args = p.parse_args(argv)
    from .run import MAX_SEED, check_no_symlinks, find_run_dir

    try:
        axes = parse_axes(args.axis)
        if args.trials < 1 or args.episodes < 1 or args.jobs < 1:
            raise ValueError("--trials, --episodes and --jobs must be >= 1")
        if args.failures < 0 or args.clips < 0:
            raise ValueError("--failures and --clips must be >= 0")
        if not 0 <= args.seed or args.seed + args.trials > MAX_SEED:
            raise ValueError(f"--seed {args.seed} with --trials {args.trials} is out of range")
        runs = [find_run_dir(r) for r in args.runs]
        for run in runs:
            if not (run / "best.safetensors").exists():
                raise ValueError(f"{run} has no best model to stress")
        from .run import load_config

        for run in runs:  # every condition is a valid scenario, checked before anything runs
            scenario = load_config(run).scenario
            for axis, values in axes.items():
                for value in values:
                    try:
                        check_condition(scenario, axis, value, run.name)
                    except ValueError as err:
                        raise ValueError(f"--axis {err}") from None
        check_no_symlinks(args.out)
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    rows_dir = args.out / "rows" / f"t{args.trials}x{args.episodes}_s{args.seed}"  # one protocol each
    rows_dir.mkdir(parents=True, exist_ok=True)
    jobs = jobs_for(runs, axes, args.trials, args.episodes, args.seed, rows_dir)
    from tqdm import tqdm

    rows = []
    if args.summary_only:  # what a stopped command kept, in the order it would have run
        for job in jobs:
            path = row_path(job)
            if path.exists():
                rows.append(json.loads(path.read_text()))
        if not rows:
            p.error(f"no row kept in {rows_dir} yet")
    else:
        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool, \
                tqdm(total=len(jobs), unit="condition", desc="stress") as bar:
            for row in pool.map(evaluate_one, jobs):
                rows.append(row)
                bar.update(1)
    import pandas as pd

    pd.DataFrame(rows).to_csv(args.out / "stress.csv", index=False)
    summary = summarise(rows)
    found = failures_of(summary, runs, args, args.out)
    given = sys.argv[1:] if argv is None else argv
    command = "python -m sb3_diffrew.stress " + " ".join(a for a in given if a != "--summary-only")
    text = markdown(summary, command, args.trials, args.episodes, args.seed, tuple(args.objectives),
                    legend(runs))
    if found:
        text += "\n" + "\n".join(failure_section(found, summary, args.out))
    (args.out / "stress.md").write_text(text)
    figures = heat_maps(summary, args.out, tuple(args.objectives))
    print(f"stress matrix: {args.out / 'stress.md'}, {args.out / 'stress.csv'}, "
          + ", ".join(str(f) for f in figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
