"""What a greedy policy's collisions are: who hit whom, how fast, and after which lane change.

    python benchmarks/collisions.py RUN [RUN ...] [--episodes 20] [--seed 2000]
        [--model best|final|ep_NNNNNNN]

Drives each run's model greedily (any algorithm) on one env copy in this process and reads
SUMO's own collision list after every simulation step, also inside a decision of several
steps (libsumo, the simulation the env runs, in this process): the collider (the vehicle SUMO
blames, the follower in a rear-end) and the victim by type (CAV or HDV), both speeds, where on
the road (m from its start) and in which lane, each vehicle's lane a step before (a change in
the collision's own step shows only there: SUMO removes the pair), SUMO's collision type
(``collision``: rear-end, ``side``: a lateral overlap), and how many steps before each vehicle
last changed lanes. A rear-end by a CAV that held its lane for seconds is a car-following
failure; one within a second of a lane change is a cut-in. Prints one line per collision,
then per run ``run=<name> collisions=<n> episodes=<n> cav_rear_end=<n> after_lane_change=<n>
(within 10 steps) closing_speed_median=<m/s>``.
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.greedy_drive import drive, open_model, probe_runs  # noqa: E402

RECENT = 10  # steps (1 s): a lane change this recent makes the collision a cut-in


def lane_index(lane_id: str) -> int:
    """A SUMO lane ID's index ("e0_2" -> 2); -1 where SUMO gives none."""
    tail = lane_id.rsplit("_", 1)[-1]
    return int(tail) if tail.isdigit() else -1


def measure(run: Path, episodes: int, seed: int, model_name: str) -> dict[str, np.ndarray]:
    import libsumo  # the env copy runs in this process, on libsumo

    _, venv, model = open_model(run, model_name)
    takes_masks = "action_masks" in inspect.signature(model.predict).parameters
    lanes: dict[str, int] = {}
    changed_at: dict[str, int] = {}
    step = [0]
    rows: dict[str, list] = {"cav_collider": [], "cav_victim": [], "rear_end": [], "collider_speed": [],
                             "victim_speed": [], "collider_lc_age": [], "victim_lc_age": [], "position": [],
                             "lane": [], "collider_lane_before": [], "victim_lane_before": []}
    simulation_step = libsumo.simulationStep

    def step_and_read(*args):
        """SUMO lists only the last simulation step's collisions: read them after every step,
        also inside a decision of several steps (``--decision-interval``)."""
        simulation_step(*args)
        step[0] += 1
        for c in libsumo.simulation.getCollisions():
            for key, value in (("cav_collider", c.colliderType == "cav"),
                               ("cav_victim", c.victimType == "cav"), ("rear_end", c.type == "collision"),
                               ("collider_speed", c.colliderSpeed), ("victim_speed", c.victimSpeed),
                               ("collider_lc_age", step[0] - changed_at.get(c.collider, -10**6)),
                               ("victim_lc_age", step[0] - changed_at.get(c.victim, -10**6)),
                               ("position", c.pos), ("lane", lane_index(c.lane)),
                               ("collider_lane_before", lanes.get(c.collider, -1)),
                               ("victim_lane_before", lanes.get(c.victim, -1))):
                rows[key].append(float(value))
        for vid in libsumo.vehicle.getIDList():
            lane = libsumo.vehicle.getLaneIndex(vid)
            if lanes.get(vid, lane) != lane:
                changed_at[vid] = step[0]
            lanes[vid] = lane

    def decide(obs: np.ndarray) -> np.ndarray:
        masks = {"action_masks": venv.action_masks()} if takes_masks else {}
        return model.predict(obs, deterministic=True, **masks)[0]

    libsumo.simulationStep = step_and_read  # the env calls it through the module
    try:
        return drive(venv, episodes, seed, decide, rows)
    finally:
        libsumo.simulationStep = simulation_step


def main() -> None:
    for run, args, m in probe_runs(__doc__.splitlines()[0], measure):
        n = len(m["rear_end"])
        for i in range(n):
            collider, victim = ("cav" if m[key][i] else "hdv" for key in ("cav_collider", "cav_victim"))
            print(f"  {collider} -> {victim} "
                  f"{'rear-end' if m['rear_end'][i] else 'side'} "
                  f"speeds {m['collider_speed'][i]:.1f} -> {m['victim_speed'][i]:.1f} m/s, "
                  f"lane changes {min(m['collider_lc_age'][i], 999):.0f} / "
                  f"{min(m['victim_lc_age'][i], 999):.0f} steps before, at {m['position'][i]:.1f} m "
                  f"in lane {m['lane'][i]:.0f} (a step before: {m['collider_lane_before'][i]:.0f} / "
                  f"{m['victim_lane_before'][i]:.0f})")
        recent = np.minimum(m["collider_lc_age"], m["victim_lc_age"]) <= RECENT
        closing = m["collider_speed"] - m["victim_speed"]
        print(f"run={run.name} model={args.model} episodes={args.episodes} collisions={n} "
              f"cav_rear_end={int(np.sum((m['cav_collider'] > 0) & (m['rear_end'] > 0)))} "
              f"after_lane_change={int(recent.sum())} "
              f"closing_speed_median={np.median(closing) if n else float('nan'):.2f}")


if __name__ == "__main__":
    main()
