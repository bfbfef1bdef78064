"""Eq. 26-29 on hand-built step records with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_diffrew.metrics import MetricsAccumulator


def record(road_v, slots=(), lane_change=(), gap=(), exits=(), n_collided=0, goal=()):
    n = len(slots)
    return {"road_v": np.array(road_v, float), "slots": np.array(slots, int),
            "goal": np.array(goal or [1] * n, int),
            "lane_change_cmd": np.array(lane_change or [0] * n, int),
            "gap": np.array(gap or [1000.0] * n, float),
            "exit": np.array(exits or [""] * n, dtype=object), "n_collided": n_collided}


def test_metrics_match_hand_computed_values():
    acc = MetricsAccumulator(step_length=0.1)
    acc.add_step(record([10.0, 20.0], slots=[0], lane_change=[1], gap=[30.0]))
    acc.add_step(record([30.0], slots=[0, 1], lane_change=[0, -1], gap=[12.0, 1000.0],
                        exits=["", "success"]))
    acc.add_step(record([]))  # empty road: not counted in Eq. 26
    acc.end_episode()
    acc.add_step(record([5.0], slots=[2], gap=[1000.0], exits=["collision"], n_collided=2))
    acc.end_episode()  # no leader in this episode: not counted in Eq. 27
    s = acc.summary()
    assert s["avg_speed"] == pytest.approx((15.0 + 30.0 + 5.0) / 3)
    assert s["min_gap"] == pytest.approx(12.0)
    # 2 lane changes over 4 CAV-steps of 0.1 s = 0.4 s = 1/150 min
    assert s["lc_freq"] == pytest.approx(2 / (4 * 0.1 / 60))
    assert s["lc_per_step"] == pytest.approx(2 / 4)  # Eq. 28: per CAV-step, the paper's unit
    assert s["episodes"] == 2 and s["episodes_without_leader"] == 1  # counted, not dropped silently
    assert s["success_rate"] == pytest.approx(50.0)
    assert s["collisions_per_cav"] == pytest.approx(0.5)
    assert s["collisions"] == 2


def test_merging_raw_counts_equals_one_accumulator():
    whole, a, b = MetricsAccumulator(), MetricsAccumulator(), MetricsAccumulator()
    steps = [record([10.0], slots=[0], lane_change=[1], gap=[8.0]),
             record([20.0, 22.0], slots=[0], gap=[5.0], exits=["wrong_lane"])]
    for i, rec in enumerate(steps):
        whole.add_step(rec)
        (a if i == 0 else b).add_step(rec)
        whole.end_episode()
        (a if i == 0 else b).end_episode()
    merged = MetricsAccumulator()
    merged.merge_raw(a.raw())
    merged.merge_raw(b.raw())
    np.testing.assert_equal(merged.summary(), whole.summary())  # NaN (no CAV of a goal) equals NaN


def test_success_by_objective_counts_each_objectives_cavs_alone():
    """The merging zone's ramp CAVs (objective right) beside its mainline CAVs (straight)."""
    acc = MetricsAccumulator()
    acc.add_step(record([10.0] * 3, slots=[0, 1, 2], exits=["success", "wrong_lane", "success"],
                        goal=[2, 2, 1]))
    acc.add_step(record([10.0], slots=[3], exits=["collision"], goal=[1]))
    merged = MetricsAccumulator()
    merged.merge_raw(acc.raw())
    for s in (acc.summary(), merged.summary()):
        assert s["success_rate_right"] == pytest.approx(50.0)
        assert s["success_rate_straight"] == pytest.approx(50.0)
        assert np.isnan(s["success_rate_left"])  # none of them ended
        assert s["success_rate"] == pytest.approx(50.0)
