"""The DR potential field (Eq. 21) and position reward (Eq. 22), as pure vectorised functions.

Coordinates: ``x`` metres from the road's entry, ``lane`` the SUMO lane index (0 rightmost),
targets a band of lanes ``[target_lo, target_hi]`` (two lanes for "straight" count as one
band). The lateral distance to the targets is d = max(target_lo - lane, 0, lane - target_hi).

    f_p(x, y) = exp(-(l - x)^2 / (2 sigma^2)) / (zeta * d(y) + 1)                  (Eq. 21)
    r_p       = v . grad f_p = v_x * df/dx + v_y * df/dy                          (Eq. 22)
    df/dx     = f_p * (l - x) / sigma^2        (exact; Eq. 23 as printed drops 1/sigma^2)
    df/dy     = -zeta * f_p / (zeta * d + 1) * dd/dy,  dd/dy = -1 below, +1 above the band

Inside the band d has a kink; as in the paper (sign(y - y_tar) := -v_y there) any lateral
move from a target lane is taken as leaving it: dd/dy = sign(v_y), so the lateral term is
-zeta * f_p * |v_y| < 0. v_x is in m/s, v_y in lanes per decision (-1, 0, +1; +1 = left).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def lateral_distance(lane: ArrayLike, target_lo: ArrayLike, target_hi: ArrayLike) -> np.ndarray:
    """Distance in lanes to the nearest target lane (0 inside the band)."""
    y = np.asarray(lane, dtype=np.float64)
    return np.maximum(np.maximum(np.asarray(target_lo) - y, 0.0), y - np.asarray(target_hi))


def potential(
    x: ArrayLike, lane: ArrayLike, target_lo: ArrayLike, target_hi: ArrayLike,
    road_length: float = 250.0, sigma: float = 60.0, zeta: float = 1.0,
) -> np.ndarray:
    """f_p of Eq. 21: 1 at the road's end in a target lane, decaying backwards and sideways."""
    x = np.asarray(x, dtype=np.float64)
    longitudinal = np.exp(-((road_length - x) ** 2) / (2.0 * sigma**2))
    return longitudinal / (zeta * lateral_distance(lane, target_lo, target_hi) + 1.0)


def potential_gradient(
    x: ArrayLike, lane: ArrayLike, target_lo: ArrayLike, target_hi: ArrayLike,
    v_y: ArrayLike = 0.0, road_length: float = 250.0, sigma: float = 60.0, zeta: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(df/dx, df/dy) of Eq. 21; ``v_y`` picks the one-sided derivative inside the band."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(lane, dtype=np.float64)
    lo, hi = np.asarray(target_lo, dtype=np.float64), np.asarray(target_hi, dtype=np.float64)
    d = lateral_distance(y, lo, hi)
    f = potential(x, y, lo, hi, road_length, sigma, zeta)
    dfdx = f * (road_length - x) / sigma**2
    dd_dy = np.where(y < lo, -1.0, np.where(y > hi, 1.0, np.sign(np.asarray(v_y, dtype=np.float64))))
    dfdy = -zeta * f / (zeta * d + 1.0) * dd_dy
    return dfdx, dfdy


def position_reward(
    x: ArrayLike, lane: ArrayLike, v_x: ArrayLike, v_y: ArrayLike,
    target_lo: ArrayLike, target_hi: ArrayLike,
    road_length: float = 250.0, sigma: float = 60.0, zeta: float = 1.0,
) -> np.ndarray:
    """r_p = v . grad f_p (Eq. 22) for each CAV; arrays broadcast."""
    dfdx, dfdy = potential_gradient(x, lane, target_lo, target_hi, v_y, road_length, sigma, zeta)
    return np.asarray(v_x, dtype=np.float64) * dfdx + np.asarray(v_y, dtype=np.float64) * dfdy


def position_reward_one(
    x: float, lane: float, v_x: float, v_y: float, target_lo: float, target_hi: float,
    road_length: float = 250.0, sigma: float = 60.0, zeta: float = 1.0,
) -> float:
    """:func:`position_reward` of one CAV, in Python floats: the same operations in the same
    order as :func:`potential` and :func:`potential_gradient`, and NumPy's ``exp``, so the same
    value to the last bit (tested). DR computes each step's handful of CAVs this way: ~2 us a
    CAV against ~25 us of NumPy calls a step."""
    below, above = target_lo - lane, lane - target_hi
    lateral = zeta * max(max(below, 0.0), above) + 1.0
    ahead = road_length - x
    f = float(np.exp(-(ahead * ahead) / (2.0 * sigma**2))) / lateral
    dfdx = f * ahead / sigma**2
    dd_dy = -1.0 if below > 0.0 else 1.0 if above > 0.0 else math.copysign(1.0, v_y) if v_y else 0.0
    dfdy = -zeta * f / lateral * dd_dy
    return v_x * dfdx + v_y * dfdy
