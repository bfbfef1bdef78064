"""Observations and action masks of all CAVs, computed in one pass over the road's vehicles.

Own features (Eq. 1), 10 values, in this order and scaling:

====  ===================  =========================================================
idx   feature              scaling
====  ===================  =========================================================
0     p_lon                x / road_length                         (0 at entry, 1 at end)
1     p_lat                lane / (n_lanes - 1)                    (0 rightmost, 1 leftmost)
2     v                    speed / speed_limit
3     tau (type)           1 for a CAV (the ego is always a CAV)
4-6   g (goal one-hot)     left, straight, right
7-9   d_left/front/right   min(gap, obs_range) / obs_range: no vehicle ahead (d_max) -> 1,
                           a lane that does not exist -> 0 (a wall)
====  ===================  =========================================================

Neighbour matrix (Eq. 2): ``max_neighbours`` rows, nearest first by |dx| (ties: lower road
index first), of vehicles within +-obs_range metres and +-1 lane; columns dx / obs_range,
dlane (in lanes, +1 = left), dv / speed_limit, dtau (type_j - type_i, CAV 1, HDV 0),
|g_j - g_i|_2 / sqrt(2) (0 same goal, 1 another). Missing rows are zero.

Gaps are bumper to bumper (front of the leader minus its length minus the ego's front).

The road holds about 5 vehicles at the paper's density, so this is plain Python over lists:
numpy's per-call overhead on arrays of 5 costs more than the loop (measured, see README).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_OWN = 10
N_NBR_COLS = 5
GOAL_ONEHOT = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
SQRT2 = 2.0**0.5


def obs_dim(max_neighbours: int) -> int:
    """Length of one observation: own features then ``max_neighbours`` neighbour rows."""
    return N_OWN + max_neighbours * N_NBR_COLS


@dataclass(frozen=True)
class ObsParams:
    road_length: float
    n_lanes: int
    speed_limit: float
    obs_range: float
    d_max: float
    length: float
    n_max: int
    min_gap: float | None  # None: no gap mask


def observe(
    egos: list[int], goals: list[int], x: list[float], lane: list[int], v: list[float],
    cav: list[bool], goal: list[int], p: ObsParams,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Observations (M, 10 + 5 n_max), masks (M, 9) and raw front gaps of the egos.

    ``egos`` are indices into the road lists, ``goals`` the egos' goal indices.
    """
    rows, masks, fronts = [], [], []
    n = len(x)
    width = p.n_max * N_NBR_COLS
    for e, g_e in zip(egos, goals, strict=False):
        xe, le, ve = x[e], lane[e], v[e]
        gaps = [p.d_max, p.d_max, p.d_max]  # left, same, right
        close = [False, False, False]
        near = []
        for j in range(n):
            if j == e:
                continue
            dl = lane[j] - le
            if dl < -1 or dl > 1:
                continue
            dx = x[j] - xe
            col = 1 - dl
            if dx > 0:
                gap = dx - p.length
                gaps[col] = min(gaps[col], gap if gap > 0 else 0.0)
            if dl and abs(dx) - p.length < (p.min_gap if p.min_gap is not None else -1.0):
                close[col] = True
            if abs(dx) <= p.obs_range:
                near.append((abs(dx), j, dx, dl))
        if le == p.n_lanes - 1:
            gaps[0] = 0.0
        if le == 0:
            gaps[2] = 0.0
        near.sort()
        row = [xe / p.road_length, le / (p.n_lanes - 1), ve / p.speed_limit, 1.0,
               *GOAL_ONEHOT[g_e], *(min(d, p.obs_range) / p.obs_range for d in gaps)]
        for _, j, dx, dl in near[: p.n_max]:
            row += (dx / p.obs_range, float(dl), (v[j] - ve) / p.speed_limit,
                    (1.0 if cav[j] else 0.0) - 1.0, 0.0 if goal[j] == g_e else 1.0)
        row += [0.0] * (N_OWN + width - len(row))
        rows.append(row)
        left_ok = le < p.n_lanes - 1 and not close[0]
        right_ok = le > 0 and not close[2]
        masks.append((right_ok,) * 3 + (True,) * 3 + (left_ok,) * 3)
        fronts.append(gaps[1])
    obs = np.array(rows, dtype=np.float32).reshape(len(egos), N_OWN + width)
    return obs, np.array(masks, dtype=bool).reshape(len(egos), 9), fronts
