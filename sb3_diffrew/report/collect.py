"""Read run folders (of a sweep, of ``runs/``, or single ones) into tables the report uses."""

from __future__ import annotations

import dataclasses
import itertools
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..common.safe_files import load_yaml_file
from ..metrics import METRIC_NAMES
from ..run import (
    CONFIG_FILE,
    EVAL_DIR,
    check_no_symlinks,
    eval_protocol,
    load_config,
    named_model,
    own_eval_dir,
)
from ..settings import setting_label

CELL_KEYS = ["algo", "penetration", "reward"]
CURVE_COLUMNS = ["episode", "team_return", "success_rate", "collisions_per_cav"]
TABLE_MODEL = "best"  # the paper's "optimal model"; a run without one evaluated: its final


@dataclass
class Collected:
    """What the run folders hold: one row per evaluation trial, one training curve per run,
    and the grid they belong to (missing cells included)."""

    trials: pd.DataFrame  # algo, penetration, reward, seed, trial, METRIC_NAMES..., run
    curves: dict[tuple[str, float, str, int], pd.DataFrame]  # (algo, pen, reward, seed) -> progress
    grid: pd.DataFrame  # algo, penetration, reward, seed: every cell expected
    runs: list[Path] = field(default_factory=list)
    protocol: set[tuple[int, int]] = field(default_factory=set)  # (trials, episodes) seen
    profile: str = "paper"
    setting: str = "paper"  # sb3_diffrew.settings.setting_label of every run here
    in_progress: list[Path] = field(default_factory=list)  # still training (no final model): left out

    def missing(self) -> pd.DataFrame:
        """Expected cells (with seed) that have no evaluation."""
        have = self.trials[[*CELL_KEYS, "seed"]].drop_duplicates() if len(self.trials) else \
            pd.DataFrame(columns=[*CELL_KEYS, "seed"])
        merged = self.grid.merge(have, how="left", indicator=True)
        return merged[merged["_merge"] == "left_only"].drop(columns="_merge")


def find_run_folders(paths: list[Path]) -> tuple[list[Path], list[dict]]:
    """Run folders under ``paths`` (a run folder, a sweep folder, or a folder of runs), and the
    specs of the sweep folders among them."""
    runs: list[Path] = []
    specs: list[dict] = []
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: give run folders, sweep folders or runs/")
        if (path / CONFIG_FILE).exists():
            runs.append(path)
            continue
        if (path / "sweep.yaml").exists():
            try:
                spec = load_yaml_file(path / "sweep.yaml") or {}
            except ValueError as err:  # a broken spec: its runs are still read, its grid is not
                print(f"warning: {err}; its declared cells are not known", file=sys.stderr)
                spec = {}
            if isinstance(spec, dict) and all(isinstance(spec.get(k), list)
                                              for k in ("algos", "rewards", "penetrations", "seeds")):
                specs.append(spec)
            path = path / "runs"
        runs.extend(sorted(p.parent for p in path.glob(f"*/{CONFIG_FILE}")))
    return runs, specs


def run_settings(paths: list[Path]) -> list[str]:
    """The settings (``sb3_diffrew.settings.setting_label``: a profile and what a run changes
    from it) of the runs under ``paths``, profiles' own first."""
    found = set()
    for run in find_run_folders(paths)[0]:
        try:
            found.add(setting_label(load_config(run)))
        except (ValueError, FileNotFoundError):
            continue
    return sorted(found, key=lambda s: (" + " in s, s))


def collect(paths: list[Path], setting: str | None = None) -> Collected:
    """The runs under ``paths`` (of ``setting`` only, if given: runs of two settings are two
    experiments, never one cell)."""
    runs, specs = find_run_folders(paths)
    if not runs:
        raise FileNotFoundError(f"no run folder (with {CONFIG_FILE}) found in {[str(p) for p in paths]}")
    profile = setting.split(" + ")[0] if setting is not None else None
    if profile is not None:
        specs = [s for s in specs if s.get("profile", "paper") == profile]
    trial_frames: list[pd.DataFrame] = []
    curves: dict[tuple[str, float, str, int], pd.DataFrame] = {}
    seen: dict[tuple[str, float, str, int], Path] = {}
    protocol: set[tuple[int, int]] = set()
    in_progress: list[Path] = []
    for run in runs:
        try:
            cfg = load_config(run)
        except (ValueError, FileNotFoundError) as err:
            print(f"warning: skipped {run}: {err}", file=sys.stderr)
            continue
        if setting is not None and setting_label(cfg) != setting:
            continue
        if named_model(run, "final") is None:  # a partial curve would count as a whole run's
            in_progress.append(run)
            continue
        try:
            check_no_symlinks(run)  # its tables are opened: never a pipe that would block the read
        except ValueError as err:
            print(f"warning: skipped {run}: {err}", file=sys.stderr)
            continue
        key = (cfg.algo, float(cfg.env["penetration"]), cfg.reward, int(cfg.seed))
        if key in seen:  # the same cell twice (runs/* holds repeats): the newer one counts
            print(f"warning: {run} and {seen[key]} are the same cell {key}: using {run}", file=sys.stderr)
            trial_frames = [f for f in trial_frames if f["run"].iloc[0] != str(seen[key])]
        seen[key] = run
        try:
            _read_run(run, cfg, key, curves, trial_frames, protocol)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, KeyError,
                ValueError) as err:  # a damaged progress.csv or trials.csv: said, and left out
            print(f"warning: skipped {run}: a damaged table ({err})", file=sys.stderr)
    trials = pd.concat(trial_frames, ignore_index=True) if trial_frames else \
        pd.DataFrame(columns=[*CELL_KEYS, "seed", "trial", *METRIC_NAMES, "run"])
    return Collected(trials, curves, expected_grid(specs, list(seen)), list(seen.values()), protocol,
                     profile or "paper", setting or profile or "paper", in_progress)


def read_curve(run: Path) -> pd.DataFrame | None:
    """``run``'s training curve (``CURVE_COLUMNS`` and ``base_return``), None without one."""
    if not (run / "progress.csv").exists():
        return None
    progress = pd.read_csv(run / "progress.csv")
    centering = progress["reward_centering"] if "reward_centering" in progress else 0.0
    # CR's return with its centering added back (bias-corrected, the paper's Figure 3)
    return progress[CURVE_COLUMNS].assign(base_return=progress["team_return"] - centering)


def with_partial_curves(data: Collected) -> Collected:
    """``data`` with the curves so far of its runs still training: to draw and to say how far
    they have come, never to judge (a partial curve is not a whole run's)."""
    curves = dict(data.curves)
    for run in data.in_progress:
        try:
            cfg = load_config(run)
            curve = read_curve(run)
        except (ValueError, FileNotFoundError, pd.errors.ParserError, pd.errors.EmptyDataError, KeyError):
            continue
        if curve is not None and len(curve):
            curves[cfg.algo, float(cfg.env["penetration"]), cfg.reward, int(cfg.seed)] = curve
    return dataclasses.replace(data, curves=curves)


def _read_run(run: Path, cfg, key, curves: dict, trial_frames: list, protocol: set) -> None:
    """One run's training curve and the trials of its own setting, into the collections."""
    curve = read_curve(run)
    if curve is not None:
        curves[key] = curve
    # the evaluation of the cell's own setting (greedy, its profile, penetration, density);
    # a folder from before the settings had one eval/ for whatever ran last
    own = own_eval_dir(run, cfg)
    others = sorted(p.name for p in own.parent.glob(f"{own.name}_t*x*_s*"))
    if others:  # evaluations of other protocols at the same setting: never pooled with the first
        print(f"warning: {run}: reading {own.name} ({eval_protocol(own)} trials, episodes, seed); other "
              f"protocols beside it, not read: {', '.join(others)}", file=sys.stderr)
    trials_csv = own / "trials.csv"
    if not trials_csv.exists():
        trials_csv = run / EVAL_DIR / "trials.csv"
    if not trials_csv.exists():
        return
    frame = pd.read_csv(trials_csv)
    if "model" in frame.columns and frame["model"].isin([TABLE_MODEL, "final"]).any():
        pick = TABLE_MODEL if (frame["model"] == TABLE_MODEL).any() else "final"
        frame = frame[frame["model"] == pick]
    frame = frame.assign(algo=cfg.algo, penetration=key[1], reward=cfg.reward, seed=key[3], run=str(run))
    protocol.add((int(frame["trial"].nunique()), int(frame["episodes"].iloc[0])))
    extra = [c for c in ("episodes_without_leader", "episodes") if c in frame.columns]
    trial_frames.append(frame.reindex(columns=[*CELL_KEYS, "seed", "trial", *METRIC_NAMES, *extra, "run"]))


def expected_grid(specs: list[dict], keys: list[tuple[str, float, str, int]]) -> pd.DataFrame:
    """The sweeps' declared cells, or (plain run folders) every combination of the values seen."""
    cells = set(keys)
    for spec in specs:
        cells |= {(a, float(p), r, int(s)) for a, r, p, s in
                  itertools.product(spec["algos"], spec["rewards"], spec["penetrations"], spec["seeds"])}
    if not specs:
        algos, pens, rewards, seeds = (sorted({k[i] for k in keys}) for i in range(4))
        cells |= set(itertools.product(algos, pens, rewards, seeds))  # type: ignore[arg-type]
    return pd.DataFrame(sorted(cells), columns=["algo", "penetration", "reward", "seed"])
