"""Top-down RGB frame of the road drawn from vehicle states (no SUMO GUI needed).

What a frame shows: the road's lanes and, at its end, each lane's exit in its colour (left
red, straight green, right blue); CAVs filled in the colour of the exit they want, with a
black outline and a white nose; HDVs in grey; the time, the episode step and this episode's
outcomes so far; a red cross where a CAV collided and an orange bar where one left in a wrong
lane (each shown for ``EVENT_FRAMES`` frames); a legend. Frame sizes are multiples of 16, as
video encoders want them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw, ImageFont

PX_PER_M = 4
LANE_PX = 22
LEFT = 16
HEADER = 26
EXIT_PX = 56  # the exits' column after the road's end
LEGEND = 44
EVENT_FRAMES = 10  # a second at 10 Hz
OBJECTIVES = ("left", "straight", "right")
GOAL_COLOURS = ((215, 48, 39), (26, 152, 80), (49, 104, 207))  # by objective
HDV_COLOUR = (170, 170, 170)
ROAD, LANE_MARK, BACKGROUND, TEXT = (70, 70, 70), (220, 220, 220), (245, 245, 245), (20, 20, 20)
COLLISION, WRONG_LANE = (230, 0, 0), (245, 140, 0)
BARRIER = (235, 235, 235)  # a lane's end without continuation


@dataclass
class Scene:
    """One frame's facts (``HighwayEnv.render`` fills it)."""

    road_length: float
    n_lanes: int
    target_lanes: dict[str, tuple[int, ...]]
    # per vehicle: lists or arrays
    x: Sequence[float] | np.ndarray  # front bumper positions (m)
    lane: Sequence[int] | np.ndarray
    is_cav: Sequence[bool] | np.ndarray
    goal: Sequence[int] | np.ndarray  # objective index per vehicle (HDVs too)
    length: float = 5.0
    time_s: float = 0.0
    step: int = 0
    episode_steps: int = 180
    outcomes: dict[str, int] = field(default_factory=dict)  # this episode's exits so far
    events: list[tuple[str, float, int, int]] = field(default_factory=list)  # (kind, x, lane, age)
    # lane -> (exit label, objective index for its colour); None: each objective's target lanes.
    # A lane without a label ends at the road's end (drawn as a barrier).
    lane_labels: dict[int, tuple[str, int]] | None = None
    cav_labels: tuple[str | None, ...] = ("CAV heading left", "CAV heading straight", "CAV heading right")


def _size(scene: Scene) -> tuple[int, int]:
    width = LEFT + int(scene.road_length * PX_PER_M) + EXIT_PX
    height = HEADER + scene.n_lanes * LANE_PX + LEGEND
    return -(-width // 16) * 16, -(-height // 16) * 16


def _lane_top(scene: Scene, lane: int) -> int:
    return HEADER + (scene.n_lanes - 1 - int(lane)) * LANE_PX  # lane 0 (rightmost) at the bottom


def draw_scene(scene: Scene) -> np.ndarray:
    """The frame as an (H, W, 3) uint8 array."""
    width, height = _size(scene)
    img = Image.new("RGB", (width, height), BACKGROUND)
    pen = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    road_end = LEFT + int(scene.road_length * PX_PER_M)
    bottom = HEADER + scene.n_lanes * LANE_PX
    pen.rectangle([LEFT, HEADER, road_end, bottom - 1], fill=ROAD)
    for k in range(1, scene.n_lanes):
        y = HEADER + k * LANE_PX
        for x0 in range(LEFT, road_end, 24):
            pen.line([x0, y, min(x0 + 12, road_end), y], fill=LANE_MARK)
    labels = scene.lane_labels if scene.lane_labels is not None else {
        ln: (name, g) for g, name in enumerate(OBJECTIVES) for ln in scene.target_lanes[name]}
    for ln in range(scene.n_lanes):  # each lane's exit, in its objective's colour
        top = _lane_top(scene, ln)
        if ln not in labels:
            pen.rectangle([road_end - 3, top + 1, road_end + 3, top + LANE_PX - 2], fill=BARRIER)
            continue
        name, g = labels[ln]
        pen.rectangle([road_end, top + 1, road_end + 8, top + LANE_PX - 2], fill=GOAL_COLOURS[g])
        pen.text((road_end + 12, top + 5), name, fill=GOAL_COLOURS[g], font=font)
    car_px = max(3, int(scene.length * PX_PER_M))
    for xi, li, cav, gi in zip(scene.x, scene.lane, scene.is_cav, scene.goal, strict=False):
        x1 = LEFT + int(xi * PX_PER_M)
        x0 = max(LEFT, x1 - car_px)
        top = _lane_top(scene, li)
        box = [x0, top + 5, max(x0 + 1, x1), top + LANE_PX - 6]
        if cav:
            pen.rectangle(box, fill=GOAL_COLOURS[int(gi)], outline=(0, 0, 0))
            pen.rectangle([max(x0, x1 - 3), top + 9, x1 - 1, top + LANE_PX - 10], fill=(255, 255, 255))
        else:
            pen.rectangle(box, fill=HDV_COLOUR)
    for kind, xe, le, _age in scene.events:
        top, xc = _lane_top(scene, le), LEFT + int(min(xe, scene.road_length) * PX_PER_M)
        if kind == "collision":
            r = LANE_PX // 2 - 2
            yc = top + LANE_PX // 2
            pen.line([xc - r, yc - r, xc + r, yc + r], fill=COLLISION, width=3)
            pen.line([xc - r, yc + r, xc + r, yc - r], fill=COLLISION, width=3)
        elif kind == "wrong_lane":
            pen.rectangle([road_end - 6, top + 1, road_end, top + LANE_PX - 2], fill=WRONG_LANE)
    outcome_text = "   ".join(f"{name.replace('_', ' ')} {scene.outcomes.get(name, 0)}"
                               for name in ("success", "wrong_lane", "collision", "stalled"))
    pen.text((LEFT, 7), f"t = {scene.time_s:5.1f} s   step {scene.step}/{scene.episode_steps}   "
                        f"this episode: {outcome_text}", fill=TEXT, font=font)
    _legend(pen, font, bottom + 8, scene.cav_labels)
    return np.asarray(img)


def _legend(pen: ImageDraw.ImageDraw, font, y: int, cav_labels: tuple[str | None, ...]) -> None:
    x = LEFT
    for g, label in enumerate(cav_labels):
        if label is None:  # an objective no CAV of this scenario has
            continue
        pen.rectangle([x, y, x + 18, y + 9], fill=GOAL_COLOURS[g], outline=(0, 0, 0))
        pen.text((x + 24, y - 1), label, fill=TEXT, font=font)
        x += 140
    pen.rectangle([x, y, x + 18, y + 9], fill=HDV_COLOUR)
    pen.text((x + 24, y - 1), "human driver", fill=TEXT, font=font)
    x += 120
    pen.line([x, y, x + 10, y + 10], fill=COLLISION, width=3)
    pen.line([x, y + 10, x + 10, y], fill=COLLISION, width=3)
    pen.text((x + 18, y - 1), "collision", fill=TEXT, font=font)
    x += 90
    pen.rectangle([x, y, x + 6, y + 10], fill=WRONG_LANE)
    pen.text((x + 14, y - 1), "wrong-lane exit", fill=TEXT, font=font)


def draw(road_length: float, n_lanes: int, target_lanes: dict[str, tuple[int, ...]],
         x: np.ndarray, lane: np.ndarray, is_cav: np.ndarray, goal: np.ndarray,
         length: float) -> np.ndarray:
    """A frame of the vehicles alone (no time, outcomes or events)."""
    return draw_scene(Scene(road_length, n_lanes, target_lanes, x, lane, is_cav, goal, length))
