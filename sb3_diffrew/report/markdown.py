"""``report.md``: claims, Tables 3-5 beside the paper's, P(DR > X), Figure 3."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from ..algos import entry
from .collect import Collected
from .stats import TABLE_METRICS

HEADERS = {"avg_speed": "Avg. Speed (m/s)", "min_gap": "Min. Gap (m)",
           "lc_per_step": "LC. Freq. (per CAV-step, Eq. 28)", "success_rate": "Succ. Rate (%)",
           "lc_freq": "LC per CAV-min (ours)", "collisions_per_cav": "Collisions per CAV (ours)"}


def _num(x: float, digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def algo_table(cells: pd.DataFrame, grid: pd.DataFrame, algo: str) -> str:
    expected = grid[grid["algo"] == algo]
    seeds_expected = expected.groupby(["penetration", "reward"])["seed"].nunique()
    lines = ["| Pene. Rate | Rew. Fn. | Seeds | " + " | ".join(HEADERS[m] for m in TABLE_METRICS) + " |",
             "|" + "---|" * (3 + len(TABLE_METRICS))]
    order = {"gr": 0, "cr": 1, "dr": 2}
    keys = sorted(seeds_expected.index, key=lambda k: (k[0], order.get(k[1], 9), k[1]))
    for pen, reward in keys:
        rows = cells[(cells["algo"] == algo) & (cells["penetration"] == pen) & (cells["reward"] == reward)]
        if rows.empty:
            lines.append(f"| {100 * pen:.0f}% | {reward.upper()} | 0/{seeds_expected[(pen, reward)]} | "
                         + " | ".join("missing" for _ in TABLE_METRICS) + " |")
            continue
        parts = []
        for metric in TABLE_METRICS:
            found = rows[rows["metric"] == metric]
            if found.empty:
                parts.append("n/a")
                continue
            r = found.iloc[0]
            d = 4 if metric == "lc_per_step" else 2
            mark = " †" if r["paper_outside_ci"] else ""
            paper = "" if math.isnan(r["paper_mean"]) else \
                f"<br>paper {r['paper_mean']:.2f}±{r['paper_std']:.2f}{mark}"
            note = f"<br>{r['no_leader']}" if metric == "min_gap" and r.get("no_leader") else ""
            interval = "no interval (1 seed)" if math.isnan(r["ci_low"]) else \
                f"[{_num(r['ci_low'], d)}, {_num(r['ci_high'], d)}]"
            parts.append(f"**{_num(r['mean'], d)}±{_num(r['std'], d)}**<br>seeds {_num(r['seed_mean'], d)} "
                         f"{interval}<br>per seed {r['per_seed']}{paper}{note}")
        seeds = int(rows["seeds"].iloc[0])
        lines.append(f"| {100 * pen:.0f}% | {reward.upper()} | {seeds}/{seeds_expected[(pen, reward)]} | "
                     + " | ".join(parts) + " |")
    return "\n".join(lines)


def _paper_table(algo: str) -> int | None:
    e = entry(algo)
    return e.paper_table if e.paper_table is not None or e.beside_paper is None \
        else entry(e.beside_paper).paper_table


def table_order(algo: str) -> tuple[int, str]:
    """The paper's tables first (3-5), an algorithm beside one right after it, others last."""
    number = _paper_table(algo)
    return (9 if number is None else number, "" if entry(algo).paper_table is not None else algo)


def table_title(algo: str) -> str:
    e = entry(algo)
    if e.paper_table is not None:
        return f"Table {e.paper_table}: {algo.upper()}"
    if e.beside_paper is not None:
        return (f"Table {_paper_table(algo)}: {algo.upper()} ({algo.upper()} is not in the paper: its rows "
                f"stand beside the paper's {e.beside_paper.upper()} values)")
    return f"{algo.upper()} (not in the paper: no paper values beside it)"


def headline(data: Collected, claims: pd.DataFrame, missing: pd.DataFrame,
             takeoff: pd.DataFrame | None = None, page: str = "report.md", threshold: float = 60.0) -> str:
    """One paragraph for a front page (the README's block ``<!-- kept: docs/results/headline.md -->``):
    how far the grid (and the long runs, ``takeoff``) have run and the claims' verdicts over its
    cells, never a point estimate. ``page``: the full report, relative to the headline's folder."""
    evaluated = len(data.grid) - len(missing)
    seeds = sorted(int(s) for s in data.trials["seed"].unique()) if len(data.trials) else []
    totals = claims[["supported", "contradicted", "undecided", "untestable"]].sum() if len(claims) else None
    verdicts = ", ".join(f"{int(totals[v])} {v}" for v in totals.index) \
        if totals is not None and totals.sum() else "no cell has what a claim needs yet"
    return (f"**The paper's question, as far as the grid has run:** {evaluated} of {len(data.grid)} runs "
            f"evaluated (seeds {', '.join(map(str, seeds)) or 'none'}; setting `{data.setting}`). The "
            f"paper's claims, judged per cell on intervals over seeds: {verdicts} "
            f"([the full report]({page}): every claim, table and figure; a claim with fewer "
            "than 2 seeds a side is untestable)." + _long_line(takeoff, threshold) + "\n")


def _long_line(takeoff: pd.DataFrame | None, threshold: float) -> str:
    """How far the long runs are, and when each finished one took off (one seed: a description)."""
    if takeoff is None:
        return ""
    done = takeoff[takeoff["status"] == "finished"]
    running = takeoff[takeoff["status"] == "training"]
    far = ", ".join(f"{r.algo} {r.reward.upper()} at episode {int(r.episodes)}" for r in running.itertuples())
    took = "; ".join(f"{r.algo} {r.reward.upper()} " + (
        f"first at episode {int(r.episodes_to_threshold)} of {int(r.episodes)}"
        if pd.notna(r.episodes_to_threshold) else f"not within {int(r.episodes)} episodes")
        for r in done.itertuples())
    return (f" Long runs (Figure 3): {len(done)} finished"
            + (f" (smoothed training success at {threshold:g} %, one seed each: {took})" if took else "")
            + (f"; training: {far}" if far else "") + ".")


def long_section(long: Collected, takeoff: pd.DataFrame, figures: dict[str, str], window: int,
                 threshold: float) -> list[str]:
    """The long runs: when (if ever) each one's training success took off, and their curves,
    which are the paper's Figure 3 (its runs are 50,000 episodes)."""
    finished = takeoff[takeoff["status"] == "finished"]
    budgets = sorted({int(b) for b in finished["episodes"]})
    out = ["## Figure 3, from the long runs: do GR and CR take off, and when?", "",
           f"Setting `{long.setting}`: {len(finished)} finished "
           f"run{'s' if len(finished) != 1 else ''} of {len(long.grid)} declared"
           + (f" ({', '.join(map(str, budgets))} episodes)" if budgets else "")
           + (f"; still training (drawn and listed as far as they have come, not judged): "
              f"{', '.join(p.name for p in long.in_progress)}" if long.in_progress else "") + ". "
           f"`episodes_to_threshold`: the first episode where the training success, smoothed over "
           f"{window} episodes, reaches {threshold:g} % (empty: not within its episodes); "
           "`final_success`: its mean over the last 10 % of them; greedy: the run's evaluated "
           "model (its `best`, else its `final`), mean over trials. One seed per cell: a description "
           "of these runs, not a verdict.", ""]
    out += [takeoff.round(3).to_markdown(index=False) if len(takeoff) else "no long run has started yet", ""]
    out += [f"![long {column}]({name})" for column, name in figures.items()]
    return out + [""]


def render(data: Collected, cells: pd.DataFrame, comparisons: pd.DataFrame, claims: pd.DataFrame,
           missing: pd.DataFrame, figures: dict[str, str], paths: list[Path], window: int,
           long_part: list[str] | None = None) -> str:
    protocol = ", ".join(f"{t} trials x {e} episodes" for t, e in sorted(data.protocol)) or "none"
    totals = claims[["supported", "contradicted", "undecided", "untestable"]].sum() if len(claims) else None
    out = [f"# Report: {', '.join(str(p) for p in paths)} (profile {data.profile})", "",
           f"Setting: `{data.setting}` (what these runs change from the profile's defaults; runs of "
           "another setting are in another report).", "",
           f"{len(data.runs)} run folders of this setting; "
           f"{data.trials['run'].nunique() if len(data.trials) else 0} "
           f"evaluated ({protocol}); {len(data.grid)} cells expected, {len(missing)} without an evaluation"
           + (f"; {len(data.in_progress)} still training, left out until they finish "
              f"({', '.join(p.name for p in data.in_progress)})." if data.in_progress else "."),
           "", "Each run is judged by its `best` model (the paper's \"optimal model\", picked on "
           "training's fixed-seed evaluations), or its `final` one where no `best` was evaluated, in the "
           "evaluation of the cell's own setting (greedy, its profile, penetration and density: "
           "`eval/greedy_<profile>_p<pen>_f<flow>/`); side evaluations in other settings are not read. "
           "Each cell: **ours, mean ± std over seeds x trials** (the paper's statistic); the mean of the "
           "seed means with a 95 % Student-t interval over seeds (a seed's trials evaluate one model, so "
           "seeds are the replicates; no interval with one seed); per seed, mean ± std over its trials. "
           "Paper: its Tables 3-5; † marks a paper value outside our interval. The paper's LC. "
           "Freq. values (0.01-0.67) fit lane changes per CAV-step (Eq. 28), not its header's "
           "\"times/min\" (a CAV that needs one change in ~20 s makes >= 1.7 per minute), so they "
           "are compared per CAV-step, with per-minute beside. Collisions per CAV are ours: the paper "
           "has no such column, but a policy that succeeds by colliding is not better.", "",
           "## The paper's claims, judged from these runs", "",
           "In each cell (algorithm, penetration) a claim is *supported* when the 95 % interval of "
           "every difference it needs (DR - GR, DR - CR: Welch, over seeds) excludes 0 on its side, "
           "*contradicted* when one excludes 0 on the other side, *undecided* when one includes 0, "
           "*untestable* with fewer than 2 seeds a side (or, for convergence, no run reaching the "
           "level)."]
    if totals is not None:
        counted = ", ".join(f"{int(totals[v])} {v}" for v in totals.index)
        out += ["", f"Over all claims and cells: {counted}."]
    out += ["", claims.to_markdown(index=False), ""]
    for algo in sorted(data.grid["algo"].unique(), key=table_order):
        out += [f"## {table_title(algo)}", "", algo_table(cells, data.grid, algo), ""]
    out += ["## DR against GR and CR, per cell and metric", "",
            "The difference of seed means with its 95 % Welch interval and the verdict.", ""]
    out += [comparisons.round(4).to_markdown(index=False) if len(comparisons) else "no cell has DR and "
            "another reward evaluated", ""]
    if figures:
        title = "Figure 3: training curves" if long_part is None else \
            "The grid's training curves (Figure 3 is the long runs', below)"
        out += [f"## {title} (rolling mean over {window} episodes)", ""]
        out += [f"![{column}]({name})" for column, name in figures.items()] + [""]
    out += long_part or []
    if len(missing):
        out += ["## What the grid does not cover yet", "",
                f"Seeds evaluated of those declared, per cell: {len(missing)} of the {len(data.grid)} "
                "declared runs have no evaluation yet (each listed in `missing.csv`).", "",
                coverage_table(data.grid, missing), ""]
    return "\n".join(out)


def coverage_table(grid: pd.DataFrame, missing: pd.DataFrame) -> str:
    """Rows algorithm x reward, a column per penetration: evaluated seeds / declared seeds."""
    keys = ["algo", "reward", "penetration"]
    declared = grid.groupby(keys).size()
    lacking = missing.groupby(keys).size().reindex(declared.index, fill_value=0)
    table = ((declared - lacking).astype(str) + "/" + declared.astype(str)).unstack("penetration").fillna("")
    paper_order = {"gr": 0, "cr": 1, "dr": 2}  # the paper's row order; a user's reward after them
    rows = sorted(table.index, key=lambda k: (table_order(k[0]), k[0], paper_order.get(k[1], 3), k[1]))
    header = ["algorithm", "reward", *(f"{p:.0%}" for p in table.columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join([a.upper(), r.upper(), *table.loc[(a, r)].tolist()]) + " |" for a, r in rows]
    return "\n".join(lines)
