"""The paper's evaluation metrics (Eq. 26-29), from the env's step records.

One accumulator serves both the training logs (one summary per episode) and ``evaluate.py``
(one summary over many episodes), so the numbers are computed the same way.

- **Avg. Speed** (Eq. 26, m/s): the mean over steps of the mean speed of ALL vehicles on the
  250 m road (HDVs included) at that step; steps with an empty road are skipped.
- **Min. Gap** (Eq. 27, m): per episode, the smallest bumper-to-bumper gap between a CAV and
  the vehicle ahead of it in its lane, over all CAVs and steps (a CAV with no vehicle ahead on
  the road does not count); averaged over the episodes that had such a gap. The episodes
  without any CAV-leader pair are counted (``episodes_without_leader``), not dropped silently.
- **LC. Freq.** (Eq. 28): lane-change actions taken by CAVs (after the lane boundary rule of
  Eq. 7) divided by CAV-steps on the road, sum_t n_LC,t / sum_t n_CAV,t (``lc_per_step``, the
  unit the paper's values fit and the report compares), and the same per CAV-minute
  (``lc_freq``, the paper's column header "times/min": 600 times the per-step value at 10 Hz).
- **Succ. Rate** (Eq. 29, %): CAVs that left the road in a target lane divided by all CAVs that
  ended in the period (success, wrong lane, collision or stalled).
- **Collisions per CAV**: CAVs that ended in a collision divided by the same denominator.
- **Success by objective** (``success_rate_left`` / ``_straight`` / ``_right``, %): the success
  rate of the CAVs of one objective (the merging zone's ``right`` are its ramp's CAVs); NaN
  where none of them ended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

METRIC_NAMES = ("avg_speed", "min_gap", "lc_per_step", "lc_freq", "success_rate", "collisions_per_cav")
OBJECTIVE_NAMES = ("left", "straight", "right")  # the step record's goal indices
OBJECTIVE_METRICS = tuple(f"success_rate_{name}" for name in OBJECTIVE_NAMES)
METRIC_LABELS = {
    "avg_speed": "Avg. Speed (m/s)",
    "min_gap": "Min. Gap (m)",
    "lc_per_step": "LC. Freq. (per CAV-step, Eq. 28)",
    "lc_freq": "LC. Freq. (per CAV-min)",
    "success_rate": "Succ. Rate (%)",
    "collisions_per_cav": "Collisions per CAV",
}


@dataclass
class MetricsAccumulator:
    """Feed it every step record with :meth:`add_step`; close episodes with :meth:`end_episode`."""

    step_length: float = 0.1
    d_max: float = 1000.0
    """The env's distance for "no vehicle ahead" (``HighwayConfig.d_max``): such gaps do not count."""
    speed_sum: float = 0.0
    speed_steps: int = 0
    lane_changes: int = 0
    cav_steps: int = 0
    exits: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("success", "wrong_lane", "collision", "stalled"), 0))
    episode_min_gaps: list[float] = field(default_factory=list)
    ended_by_goal: list[int] = field(default_factory=lambda: [0] * len(OBJECTIVE_NAMES))
    success_by_goal: list[int] = field(default_factory=lambda: [0] * len(OBJECTIVE_NAMES))
    collided_vehicles: int = 0
    episodes: int = 0
    _episode_min_gap: float = math.inf

    def add_step(self, record: dict[str, Any]) -> None:
        road_v = record["road_v"]
        if len(road_v):
            self.speed_sum += float(road_v.sum()) / len(road_v)  # not np.mean: its call overhead
            self.speed_steps += 1
        n = len(record["slots"])
        if n:
            self.cav_steps += n
            self.lane_changes += int(np.count_nonzero(record["lane_change_cmd"]))
            gaps = record["gap"]
            leaders = gaps[np.isfinite(gaps) & (gaps < self.d_max)]
            if len(leaders):
                self._episode_min_gap = min(self._episode_min_gap, float(leaders.min()))
            for outcome, goal in zip(record["exit"], record["goal"], strict=True):
                if outcome:
                    self.exits[outcome] += 1
                    self.ended_by_goal[goal] += 1
                    self.success_by_goal[goal] += outcome == "success"
        self.collided_vehicles += int(record["n_collided"])

    def end_episode(self) -> None:
        self.episodes += 1
        if math.isfinite(self._episode_min_gap):
            self.episode_min_gaps.append(self._episode_min_gap)
        self._episode_min_gap = math.inf

    def raw(self) -> dict[str, Any]:
        """The counts behind :meth:`summary`, to merge accumulators from other processes."""
        return {"speed_sum": self.speed_sum, "speed_steps": self.speed_steps,
                "lane_changes": self.lane_changes, "cav_steps": self.cav_steps,
                "exits": dict(self.exits), "episode_min_gaps": list(self.episode_min_gaps),
                "ended_by_goal": list(self.ended_by_goal), "success_by_goal": list(self.success_by_goal),
                "collided_vehicles": self.collided_vehicles, "episodes": self.episodes}

    def merge_raw(self, raw: dict[str, Any]) -> None:
        self.speed_sum += raw["speed_sum"]
        self.speed_steps += raw["speed_steps"]
        self.lane_changes += raw["lane_changes"]
        self.cav_steps += raw["cav_steps"]
        for outcome, n in raw["exits"].items():
            self.exits[outcome] += n
        self.episode_min_gaps.extend(raw["episode_min_gaps"])
        for g in range(len(OBJECTIVE_NAMES)):  # counts written before they existed read as 0
            self.ended_by_goal[g] += raw.get("ended_by_goal", [0] * len(OBJECTIVE_NAMES))[g]
            self.success_by_goal[g] += raw.get("success_by_goal", [0] * len(OBJECTIVE_NAMES))[g]
        self.collided_vehicles += raw["collided_vehicles"]
        self.episodes += raw.get("episodes", 0)

    def summary(self) -> dict[str, float]:
        ended = sum(self.exits.values())
        cav_minutes = self.cav_steps * self.step_length / 60.0
        nan = float("nan")
        return {
            "avg_speed": self.speed_sum / self.speed_steps if self.speed_steps else nan,
            "min_gap": float(np.mean(self.episode_min_gaps)) if self.episode_min_gaps else nan,
            "lc_per_step": self.lane_changes / self.cav_steps if self.cav_steps else nan,
            "lc_freq": self.lane_changes / cav_minutes if cav_minutes else nan,
            "success_rate": 100.0 * self.exits["success"] / ended if ended else nan,
            "collisions_per_cav": self.exits["collision"] / ended if ended else nan,
            **{name: 100.0 * won / n if n else nan for name, won, n in
               zip(OBJECTIVE_METRICS, self.success_by_goal, self.ended_by_goal, strict=True)},
            "cavs_ended": float(ended),
            "collisions": float(self.collided_vehicles),
            "episodes": float(self.episodes),
            "episodes_without_leader": float(self.episodes - len(self.episode_min_gaps)),
        }

