"""A report beside the paper's Tables 3-5 and Figure 3, from run folders alone.

    python -m sb3_diffrew.report sweeps/<name> [more sweeps, runs/ or run folders] [--out DIR]

Writes (one per profile, when runs of several are given) ``report.md`` and a one-paragraph
``headline.md`` (how far the grid has run, the claims' verdict counts) with, beside them,
``fig3_return.png`` (CR's return bias-corrected: its centering added back, as the paper's
Figure 3), ``fig3_success.png``, ``fig3_collisions.png`` and the tables as CSV (``tables.csv``,
``comparisons.csv``, ``convergence.csv``, ``stability.csv``, ``claims.csv``, ``missing.csv``).
Tables use each run's ``best`` model (the paper's "optimal model"), its ``final`` where a run
has no ``best`` evaluated.
Partial sweeps work: missing cells are listed and shown as missing.

``--long-runs`` adds runs far longer than the grid's (the paper's Figure 3 is over 50,000
episodes): their curves become Figure 3 (``fig3_long_*.png``), the claim about the later
training stages is judged on them, and a table says when each run's training success took off.
"""

from __future__ import annotations

import os
from pathlib import Path

from .claims import judge_claims
from .collect import Collected, collect, run_settings, with_partial_curves
from .figures import figure
from .markdown import headline, long_section, render
from .stats import cell_table, comparison_table, convergence_episodes, long_run_table, stability

__all__ = ["build_report", "collect"]


def build_report(paths: list[Path], out: Path, window: int = 50,
                 threshold: float = 60.0, long_runs: list[Path] | None = None,
                 page: Path | None = None) -> Path:
    """Everything above, into ``out``; returns the path of ``report.md``. Runs of several
    settings (profiles, or what a run changes from its profile: ``sb3_diffrew.settings``) give
    one report per setting in ``out/<profile>[+<digest>]/`` and an index in ``out``.
    ``threshold``: the success (%) every cell's convergence is timed to. ``long_runs``: folders
    of runs of one setting, far longer than the grid's (the module's docstring). ``page``: where
    the report will also be written as a page (the headline links there)."""
    long = collect_long(long_runs) if long_runs else None
    settings = run_settings(paths) or ["paper"]
    if len(settings) == 1:
        return _build(collect(paths, settings[0]), paths, out, window, threshold, long, page)
    out.mkdir(parents=True, exist_ok=True)
    links = [f"- [{s}]({folder_of(s)}/report.md)" for s in settings
             if _build(collect(paths, s), paths, out / folder_of(s), window, threshold, long)]
    index = out / "report.md"
    index.write_text("# Reports, one per setting (runs of two settings are never pooled)\n\n"
                     + "\n".join(links) + "\n")
    return index


def collect_long(paths: list[Path]) -> Collected:
    """The long runs: one setting (two would be two experiments in one figure)."""
    settings = run_settings(paths)
    if len(settings) != 1:
        raise ValueError(f"--long-runs must hold runs of one setting; found {settings or 'none'} "
                         f"in {[str(p) for p in paths]}")
    return collect(paths, settings[0])


def folder_of(setting: str) -> str:
    """A setting's report folder: its short name (``sb3_diffrew.settings.setting_id``)."""
    from ..settings import setting_id

    return setting_id(setting)


FIGURES = (("base_return", "return"), ("success_rate", "success"), ("collisions_per_cav", "collisions"))


def _figures(data: Collected, out: Path, prefix: str, window: int) -> dict[str, str]:
    if not data.curves:
        return {}
    return {column: figure(data, column, out / f"{prefix}_{name}.png", window).name
            for column, name in FIGURES}


def _build(data: Collected, paths: list[Path], out: Path, window: int,
           threshold: float, long: Collected | None = None, page: Path | None = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    cells = cell_table(data)
    comparisons = comparison_table(data)
    convergence = convergence_episodes(data, window, threshold)
    claims = judge_claims(data, window, threshold, long)
    missing = data.missing()
    tables = [("tables", cells), ("comparisons", comparisons), ("convergence", convergence),
              ("stability", stability(data, window)), ("claims", claims), ("missing", missing)]
    long_part, takeoff = None, None
    if long is not None:  # runs still training are drawn and tabulated as such, never judged
        drawn = with_partial_curves(long)
        training = tuple(k for k in drawn.curves if k not in long.curves)
        takeoff = long_run_table(drawn, window, threshold, training)
        tables.append(("long_runs", takeoff))
        long_part = long_section(long, takeoff, _figures(drawn, out, "fig3_long", window), window, threshold)
    for name, frame in tables:
        frame.to_csv(out / f"{name}.csv", index=False)
    figures = _figures(data, out, "fig3", window)
    path = out / "report.md"
    path.write_text(render(data, cells, comparisons, claims, missing, figures, paths, window, long_part))
    link = "report.md" if page is None else Path(os.path.relpath(page, out)).as_posix()
    (out / "headline.md").write_text(headline(data, claims, missing, takeoff, link, threshold))
    return path

