"""Why a greedy PPO policy fails where the sampled one succeeds: the probability it puts on a
lane change toward the target, per decision, where one is needed.

    python benchmarks/greedy_gap.py RUN [RUN ...] [--episodes 20] [--seed 2000] [--model best]

Drives each run's model greedily (3 decimals of every number below come from these
decisions) and, at every decision of a CAV that is not in a target lane, reads the policy's
probabilities: ``p_toward`` (the mass on the three lateral moves toward the target),
``p_hold`` (the three lane-holding actions) and whether the arg-max is a move toward the
target. A 10 Hz policy can spread a lane change over many decisions, each with a small
probability: sampling then changes lanes within a few seconds, the arg-max never. Prints per
run ``run=<name> decisions=<n> p_toward_mean=<p> p_toward_p90=<p> argmax_toward=<share>
sampled_change_within_2s=<p>`` and the same by quarter of the road.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.greedy_drive import drive, open_model, probe_runs, seat_lane  # noqa: E402


def toward_actions(direction: int) -> list[int]:
    lat = 2 if direction > 0 else 0  # a = 3 * lat + lon; lat 2 = left (+1 lane)
    return [3 * lat + lon for lon in range(3)]


def measure(run: Path, episodes: int, seed: int, model_name: str) -> dict[str, np.ndarray]:
    cfg, venv, model = open_model(run, model_name)
    rows: dict[str, list] = {"p_toward": [], "p_hold": [], "argmax_toward": [], "x": []}

    def decide(obs: np.ndarray) -> np.ndarray:
        masks = venv.action_masks()
        with th.no_grad():
            dist = model.policy.get_distribution(th.as_tensor(obs), action_masks=masks)
            probs = dist.distribution.probs.numpy()
        for i in np.flatnonzero(masks.sum(axis=1) > 1):  # occupied seats
            lane, (lo, hi) = seat_lane(cfg, obs[i])
            if lo <= lane <= hi:
                continue
            toward = toward_actions(1 if lane < lo else -1)
            rows["p_toward"].append(float(probs[i, toward].sum()))
            rows["p_hold"].append(float(probs[i, 3:6].sum()))
            rows["argmax_toward"].append(int(np.argmax(probs[i])) in toward)
            rows["x"].append(float(obs[i, 0]))
        return probs.argmax(axis=1)

    return drive(venv, episodes, seed, decide, rows)


def main() -> None:
    for run, args, m in probe_runs(__doc__.splitlines()[0], measure):
        p = m["p_toward"]
        if not len(p):
            print(f"run={run.name} decisions=0")
            continue
        # the chance that sampling changes toward the target within 2 s (20 decisions) at the
        # median decision's probability, against the arg-max's share of such decisions
        within = 1.0 - (1.0 - np.median(p)) ** 20
        print(f"run={run.name} model={args.model} decisions={len(p)} p_toward_mean={p.mean():.3f} "
              f"p_toward_median={np.median(p):.3f} p_toward_p90={np.quantile(p, 0.9):.3f} "
              f"p_hold_mean={m['p_hold'].mean():.3f} argmax_toward={m['argmax_toward'].mean():.3f} "
              f"sampled_change_within_2s={within:.3f}")
        for q in range(4):
            sel = (m["x"] >= q / 4) & (m["x"] < (q + 1) / 4 if q < 3 else m["x"] <= 1.0)
            if sel.any():
                print(f"  road quarter {q + 1}: decisions={int(sel.sum())} p_toward_mean={p[sel].mean():.3f} "
                      f"argmax_toward={m['argmax_toward'][sel].mean():.3f}")


if __name__ == "__main__":
    main()
