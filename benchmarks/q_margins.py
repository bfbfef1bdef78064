"""Why a greedy MADQN policy weaves: how far its Q-values set a lane change apart from holding.

    python benchmarks/q_margins.py RUN [RUN ...] [--episodes 20] [--seed 2000] [--model best|final|ep_NNNNNNN]

Drives each MADQN run's model greedily and, at every decision of a CAV, reads the margin
``max Q(legal lane change) - max Q(hold)`` (positive: the arg-max changes lanes), with the
Q-value scale (``max Q``) beside it. Decisions are split by whether the CAV is in a target
lane already (where a change can only lose) or not. A policy that has learnt that a change
which gains nothing costs something shows negative margins in its target lane; one that is
indifferent shows margins around 0 and breaks the tie toward a change two times in three (six
of the nine actions change lanes). Prints per run and split ``run=<name> where=<in_target|
outside> decisions=<n> argmax_change=<share> margin_median=<q> margin_iqr=<q> q_scale=<q>``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.greedy_drive import drive, open_model, probe_runs, seat_lane  # noqa: E402

HOLD = [3, 4, 5]  # a = 3 * lat + lon; lat 1 keeps the lane


def measure(run: Path, episodes: int, seed: int, model_name: str) -> dict[str, np.ndarray]:
    cfg, venv, model = open_model(run, model_name)
    if cfg.algo != "madqn":
        venv.close()
        raise SystemExit(f"{run}: q_margins reads MADQN's Q-network, not {cfg.algo!r}'s")
    n_actions = int(venv.action_space.n)
    rows: dict[str, list] = {"margin": [], "q_scale": [], "in_target": [], "greedy_change": []}

    def decide(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            q = model.q_net(th.as_tensor(obs)).numpy()
        masks = obs[:, -n_actions:] > 0.5
        actions = np.argmax(np.where(masks, q, -np.inf), axis=1)
        for i in np.flatnonzero(masks.sum(axis=1) > 1):  # occupied seats
            changes = [a for a in range(n_actions) if a not in HOLD and masks[i, a]]
            if not changes:
                continue
            lane, (lo, hi) = seat_lane(cfg, obs[i])
            rows["margin"].append(float(q[i, changes].max() - q[i, HOLD].max()))
            rows["q_scale"].append(float(np.abs(q[i, masks[i]]).max()))
            rows["in_target"].append(lo <= lane <= hi)
            rows["greedy_change"].append(int(actions[i]) not in HOLD)
        return actions

    return drive(venv, episodes, seed, decide, rows)


def main() -> None:
    for run, args, m in probe_runs(__doc__.splitlines()[0], measure):
        for where, sel in (("in_target", m["in_target"] > 0), ("outside", m["in_target"] == 0)):
            margin = m["margin"][sel]
            if not len(margin):
                continue
            q25, q50, q75 = np.quantile(margin, [0.25, 0.5, 0.75])
            print(f"run={run.name} model={args.model} where={where} decisions={len(margin)} "
                  f"argmax_change={(margin > 0).mean():.3f} margin_median={q50:.4f} "
                  f"margin_iqr={q75 - q25:.4f} q_scale={np.median(m['q_scale'][sel]):.3f}")


if __name__ == "__main__":
    main()
