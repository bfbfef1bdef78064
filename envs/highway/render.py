"""Top-down RGB image of the road drawn from vehicle states (no SUMO GUI needed)."""

from __future__ import annotations

import numpy as np

PX_PER_M = 3
LANE_PX = 14
MARGIN = 10
GOAL_COLOURS = np.array([[220, 60, 60], [60, 180, 75], [60, 110, 230]], dtype=np.uint8)
HDV_COLOUR = np.array([235, 235, 235], dtype=np.uint8)


def draw(
    road_length: float, n_lanes: int, target_lanes: dict[str, tuple[int, ...]],
    x: np.ndarray, lane: np.ndarray, is_cav: np.ndarray, goal: np.ndarray, length: float,
) -> np.ndarray:
    """Return an (H, W, 3) uint8 image; CAVs coloured by goal (left red, straight green,
    right blue), HDVs white; the exit end is marked by coloured strips per lane."""
    width = int(road_length * PX_PER_M) + 2 * MARGIN
    height = n_lanes * LANE_PX + 2 * MARGIN
    img = np.full((height, width, 3), 30, dtype=np.uint8)
    road_x1 = MARGIN + int(road_length * PX_PER_M)
    img[MARGIN : height - MARGIN, MARGIN:road_x1] = 90
    for k in range(1, n_lanes):
        y = MARGIN + k * LANE_PX
        img[y, MARGIN:road_x1:8] = 200
    for g, name in enumerate(("left", "straight", "right")):
        for ln in target_lanes[name]:
            row = MARGIN + (n_lanes - 1 - ln) * LANE_PX
            img[row + 2 : row + LANE_PX - 2, road_x1 : road_x1 + 4] = GOAL_COLOURS[g]
    for xi, li, cav, gi in zip(x, lane, is_cav, goal, strict=False):
        x1 = MARGIN + int(xi * PX_PER_M)
        x0 = max(MARGIN, x1 - int(length * PX_PER_M))
        row = MARGIN + (n_lanes - 1 - int(li)) * LANE_PX
        img[row + 3 : row + LANE_PX - 3, x0 : max(x0 + 1, x1)] = (
            GOAL_COLOURS[int(gi)] if cav else HDV_COLOUR
        )
    return img
