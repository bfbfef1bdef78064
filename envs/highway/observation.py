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
numpy's per-call overhead on arrays of 5 costs more than the loop (benchmarks/step_costs.py).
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
    entry_guard: float = 0.0  # no lane change while the rear is this close to the road's start


def observe(
    egos: list[int], goals: list[int], x: list[float], lane: list[int], v: list[float],
    cav: list[bool], goal: list[int], p: ObsParams,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Observations (M, 10 + 5 n_max), masks (M, 9) and raw front gaps of the egos.

    ``egos`` are indices into the road lists, ``goals`` the egos' goal indices.
    """
    rows, masks, fronts = [], [], []
    # Locals, not attribute lookups, in the O(egos x vehicles) loop (benchmarks/step_costs.py).
    n, length, obs_range, d_max = len(x), p.length, p.obs_range, p.d_max
    min_gap = p.min_gap if p.min_gap is not None else -1.0
    entry_guard = p.entry_guard
    top, width = p.n_lanes - 1, p.n_max * N_NBR_COLS
    pad = [0.0] * width
    v_max, road_length = p.speed_limit, p.road_length
    for e, g_e in zip(egos, goals, strict=False):
        xe, le, ve = x[e], lane[e], v[e]
        gap_l = gap_s = gap_r = d_max  # nearest leader: left, same, right lane
        close_l = close_r = False
        near = []
        for j in range(n):
            dl = lane[j] - le
            if dl < -1 or dl > 1 or j == e:
                continue
            dx = x[j] - xe
            if dx > 0:
                gap = dx - length if dx > length else 0.0
                if dl == 0:
                    gap_s = gap if gap < gap_s else gap_s
                elif dl == 1:
                    gap_l = gap if gap < gap_l else gap_l
                else:
                    gap_r = gap if gap < gap_r else gap_r
            adx = dx if dx >= 0 else -dx
            if dl and adx - length < min_gap:
                if dl == 1:
                    close_l = True
                else:
                    close_r = True
            if adx <= obs_range:
                near.append((adx, j, dx, dl))
        if le == top:
            gap_l = 0.0
        if le == 0:
            gap_r = 0.0
        near.sort()
        row = [xe / road_length, le / top, ve / v_max, 1.0, *GOAL_ONEHOT[g_e],
               (gap_l if gap_l < obs_range else obs_range) / obs_range,
               (gap_s if gap_s < obs_range else obs_range) / obs_range,
               (gap_r if gap_r < obs_range else obs_range) / obs_range]
        for _, j, dx, dl in near[: p.n_max]:
            row += (dx / obs_range, float(dl), (v[j] - ve) / v_max,
                    (1.0 if cav[j] else 0.0) - 1.0, 0.0 if goal[j] == g_e else 1.0)
        row += pad[: N_OWN + width - len(row)]
        rows.append(row)
        may_change = not entry_guard or xe - length >= entry_guard  # 0: the paper's mask
        left_ok = may_change and le < top and not close_l
        right_ok = may_change and le > 0 and not close_r
        masks.append((right_ok,) * 3 + (True,) * 3 + (left_ok,) * 3)
        fronts.append(gap_s)
    obs = np.array(rows, dtype=np.float32).reshape(len(egos), N_OWN + width)
    return obs, np.array(masks, dtype=bool).reshape(len(egos), 9), fronts


def add_sensor_noise(obs: np.ndarray, p: ObsParams, rng: np.random.Generator, sigma_position: float,
                     sigma_speed: float) -> np.ndarray:
    """``obs`` as a sensor with Gaussian noise would give it: positions (own, gaps to leaders
    where the lane exists, neighbours' offsets) with ``sigma_position`` m, speeds (own,
    neighbours' differences) with ``sigma_speed`` m/s, each clipped to its feature's range.
    Lanes, types and goals are exact; empty neighbour rows stay zero."""
    if not len(obs) or (sigma_position <= 0 and sigma_speed <= 0):
        return obs
    out = obs.copy()
    m = len(out)
    out[:, 0] = np.clip(out[:, 0] + rng.normal(0.0, sigma_position, m) / p.road_length, 0.0, 1.0)
    out[:, 2] = np.clip(out[:, 2] + rng.normal(0.0, sigma_speed, m) / p.speed_limit, 0.0, None)
    lane = np.rint(out[:, 1] * (p.n_lanes - 1))
    exists = np.stack([lane < p.n_lanes - 1, np.ones(m, bool), lane > 0], axis=1)  # left, same, right
    gaps = out[:, 7:10] + rng.normal(0.0, sigma_position, (m, 3)) / p.obs_range
    out[:, 7:10] = np.where(exists, np.clip(gaps, 0.0, 1.0), out[:, 7:10])
    nbr = out[:, N_OWN:].reshape(m, p.n_max, N_NBR_COLS)
    filled = np.any(nbr != 0.0, axis=2)
    nbr[:, :, 0] += np.where(filled, rng.normal(0.0, sigma_position, (m, p.n_max)) / p.obs_range, 0.0)
    nbr[:, :, 2] += np.where(filled, rng.normal(0.0, sigma_speed, (m, p.n_max)) / p.speed_limit, 0.0)
    return out
