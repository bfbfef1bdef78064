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
"""

from __future__ import annotations

from pathlib import Path

from .claims import judge_claims
from .collect import Collected, collect, run_settings
from .figures import figure
from .markdown import headline, render
from .stats import cell_table, comparison_table, convergence_episodes, stability

__all__ = ["build_report", "collect"]


def build_report(paths: list[Path], out: Path, window: int = 50,
                 threshold: float = 60.0) -> Path:
    """Everything above, into ``out``; returns the path of ``report.md``. Runs of several
    settings (profiles, or what a run changes from its profile: ``sb3_diffrew.settings``) give
    one report per setting in ``out/<profile>[+<digest>]/`` and an index in ``out``.
    ``threshold``: the success (%) every cell's convergence is timed to."""
    settings = run_settings(paths) or ["paper"]
    if len(settings) == 1:
        return _build(collect(paths, settings[0]), paths, out, window, threshold)
    out.mkdir(parents=True, exist_ok=True)
    links = [f"- [{s}]({folder_of(s)}/report.md)" for s in settings
             if _build(collect(paths, s), paths, out / folder_of(s), window, threshold)]
    index = out / "report.md"
    index.write_text("# Reports, one per setting (runs of two settings are never pooled)\n\n"
                     + "\n".join(links) + "\n")
    return index


def folder_of(setting: str) -> str:
    """A setting's report folder: its short name (``sb3_diffrew.settings.setting_id``)."""
    from ..settings import setting_id

    return setting_id(setting)


def _build(data: Collected, paths: list[Path], out: Path, window: int,
           threshold: float) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    cells = cell_table(data)
    comparisons = comparison_table(data)
    convergence = convergence_episodes(data, window, threshold)
    claims = judge_claims(data, window, threshold)
    missing = data.missing()
    for name, frame in (("tables", cells), ("comparisons", comparisons), ("convergence", convergence),
                        ("stability", stability(data, window)), ("claims", claims), ("missing", missing)):
        frame.to_csv(out / f"{name}.csv", index=False)
    figures = {}
    if data.curves:
        for column, name in (("base_return", "fig3_return.png"), ("success_rate", "fig3_success.png"),
                             ("collisions_per_cav", "fig3_collisions.png")):
            figures[column] = figure(data, column, out / name, window).name
    path = out / "report.md"
    path.write_text(render(data, cells, comparisons, claims, missing, figures, paths, window))
    (out / "headline.md").write_text(headline(data, claims, missing))
    return path

