"""Where a greedy policy's lane changes take its CAVs: toward a target lane, between target
lanes, further away, or out of a target lane (and whether the road ahead was free).

    python benchmarks/lane_changes.py RUN [RUN ...] [--episodes 20] [--seed 2000] [--model best]

Drives each run's model greedily on one env copy in this process and sorts every decision
whose arg-max changes lanes by where the change takes the CAV. DR pays a change toward a
target lane and charges one away from it, but a change out of a target lane and back costs
nothing but time (the lateral terms cancel), so these counts tell weaving from needed
changes. Prints per run ``run=<name> model=<m> changes=<n> toward=<n> between_targets=<n>
further=<n> out_of_target=<n>`` and, per kind, the median road position (0 entry, 1 end) and
the median gap ahead (share of the observation range; 1 is a free road).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.greedy_drive import drive, open_model, probe_runs, seat_lane  # noqa: E402
from sb3_diffrew.rewards.potential import lateral_distance  # noqa: E402

KINDS = ("toward", "between_targets", "further", "out_of_target")
GAP_AHEAD = 8  # the observation's same-lane gap, a share of the observation range


def kind_of(lane: int, direction: int, lo: int, hi: int) -> int:
    """Index into KINDS of a change from ``lane`` by ``direction`` (+1 left) for targets lo..hi."""
    before, after = (float(lateral_distance(y, lo, hi)) for y in (lane, lane + direction))
    if before:
        return 0 if after < before else 2
    return 1 if not after else 3


def measure(run: Path, episodes: int, seed: int, model_name: str) -> dict[str, np.ndarray]:
    cfg, venv, model = open_model(run, model_name)
    rows: dict[str, list] = {"kind": [], "x": [], "gap_ahead": []}

    def decide(obs: np.ndarray) -> np.ndarray:
        masks = venv.action_masks()
        with th.no_grad():
            dist = model.policy.get_distribution(th.as_tensor(obs), action_masks=masks)
            actions = dist.distribution.probs.numpy().argmax(axis=1)
        for i in np.flatnonzero(masks.sum(axis=1) > 1):  # occupied seats
            lateral = int(actions[i]) // 3  # a = 3 * lat + lon; lat 0 right, 1 hold, 2 left
            if lateral == 1:
                continue
            lane, (lo, hi) = seat_lane(cfg, obs[i])
            rows["kind"].append(kind_of(lane, lateral - 1, lo, hi))
            rows["x"].append(float(obs[i, 0]))
            rows["gap_ahead"].append(float(obs[i, GAP_AHEAD]))
        return actions

    return drive(venv, episodes, seed, decide, rows)


def main() -> None:
    for run, args, m in probe_runs(__doc__.splitlines()[0], measure):
        counts = [int(np.sum(m["kind"] == k)) for k in range(len(KINDS))]
        print(f"run={run.name} model={args.model} changes={len(m['kind'])} "
              + " ".join(f"{name}={n}" for name, n in zip(KINDS, counts)))
        for k, name in enumerate(KINDS):
            sel = m["kind"] == k
            if sel.any():
                print(f"  {name}: median position {np.median(m['x'][sel]):.2f}, "
                      f"median gap ahead {np.median(m['gap_ahead'][sel]):.2f}")


if __name__ == "__main__":
    main()
