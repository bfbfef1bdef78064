"""The highway scenario's parameters: one typed, validated object with the paper's defaults."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any

from .validation import check_fields

BACKENDS = ("auto", "libsumo", "traci")
CAV_CONTROLS = ("policy", "sumo")
MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit signed integer
RENDER_MODES = (None, "human", "rgb_array")
OBJECTIVES = ("left", "straight", "right")


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not (low <= value <= high):
        raise ValueError(f"{name}={value!r} is out of range: allowed is [{low}, {high}]")


@dataclass(frozen=True)
class HighwayConfig:
    """Every parameter of the scenario (paper Table 1 unless noted).

    Lane indices follow SUMO: 0 is the rightmost lane, ``n_lanes - 1`` the leftmost.
    """

    n_lanes: int = 4
    """Lanes in the driving direction (Table 1: 4)."""
    road_length: float = 250.0
    """Length l of the controlled road in metres (Table 1: 250)."""
    speed_limit: float = 25.0
    """Speed limit and v_max in m/s (Table 1: 25)."""
    flow_per_lane: float = 250.0
    """Poisson inflow in vehicles per hour per lane (Table 1: 250)."""
    penetration: float = 0.5
    """Share of inserted vehicles that are CAVs, in [0, 1] (paper: 0.25, 0.5, 0.75, 1.0)."""
    step_length: float = 0.1
    """Simulation and decision step in seconds (10 Hz)."""
    episode_steps: int = 180
    """Decisions per episode (18 s); every live slot is truncated at the last one."""
    warmup_steps: int = 200
    """Steps simulated after (re)starting SUMO, before the first episode, to fill the road."""
    n_slots: int = 16
    """K, the number of CAV slots (``possible_agents``); see the README for how it was chosen."""
    max_neighbours: int = 8
    """N_max, rows of the neighbour matrix (Eq. 2), nearest first."""
    obs_range: float = 100.0
    """Longitudinal observation range in metres (Table 1: +-100)."""
    d_max: float = 1000.0
    """Distance reported when there is no vehicle ahead in a lane (Table 1: 1000)."""
    acc_step: float = 2.0
    """|a^acc| = |a^dec| in m/s^2 of Eq. 5 (authors' code: 2)."""
    lane_change_min_gap: float = 6.0
    """Mask a lane change if a vehicle in the target lane is this close (m; authors: 6)."""
    mask_unsafe_lane_changes: bool = True
    """Apply the gap mask above (lane changes off the road are always masked)."""
    cav_control: str = "policy"
    """``policy``: the actions drive the CAVs (the paper). ``sumo``: SUMO's Krauss and LC2013
    drive them as they drive HDVs and actions are ignored, a reference for evaluation
    (``evaluate.py --policy sumo``); beyond the paper."""
    sumo_safety: bool = False
    """Turn SUMO's own speed and lane-change safety checks back on for CAVs."""
    stall_time: float = 30.0
    """A CAV standing still (< 0.1 m/s) this many seconds is removed as ``stalled``."""
    cav_length: float = 5.0
    """Vehicle length of CAVs and HDVs in metres."""
    backend: str = "auto"
    """``libsumo`` (fast, one simulation per process), ``traci`` (sockets, sumo-gui) or
    ``auto``: libsumo while this process runs no other highway env, TraCI (with a notice) for
    a second one, so two envs side by side (PettingZoo's seed test, a notebook) just work."""
    render_mode: str | None = None
    """``None``, ``human`` (sumo-gui via TraCI) or ``rgb_array`` (top-down image)."""
    sumo_seed: int | None = None
    """Seed used by ``reset()`` when SUMO was never started and no seed is given."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.sumo_seed is not None and not 0 <= self.sumo_seed <= MAX_SEED:
            raise ValueError(f"sumo_seed={self.sumo_seed!r} is out of range: allowed is 0..{MAX_SEED}")
        if self.n_lanes < 3:
            raise ValueError(
                f"n_lanes={self.n_lanes!r} is out of range: allowed is >= 3 "
                "(left, straight and right exits need distinct lanes)"
            )
        if self.road_length <= 0:
            raise ValueError(f"road_length={self.road_length!r} must be > 0")
        if self.speed_limit <= 0:
            raise ValueError(f"speed_limit={self.speed_limit!r} must be > 0")
        if self.flow_per_lane < 0:
            raise ValueError(
                f"flow_per_lane={self.flow_per_lane!r} is negative: allowed is >= 0 veh/h/lane"
            )
        _check_range("penetration", self.penetration, 0.0, 1.0)
        if not (0 < self.step_length <= 1.0):
            raise ValueError(f"step_length={self.step_length!r} is out of range: allowed is (0, 1]")
        for name in ("episode_steps", "n_slots", "max_neighbours"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} is out of range: allowed is >= 1")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps={self.warmup_steps!r} must be >= 0")
        for name in ("obs_range", "d_max", "acc_step", "stall_time", "cav_length"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be > 0")
        if self.lane_change_min_gap < 0:
            raise ValueError(f"lane_change_min_gap={self.lane_change_min_gap!r} must be >= 0")
        if self.cav_control not in CAV_CONTROLS:
            raise ValueError(f"cav_control={self.cav_control!r} is unknown: allowed are {CAV_CONTROLS}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend={self.backend!r} is unknown: allowed are {BACKENDS}")
        if self.render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={self.render_mode!r} is unknown: allowed are {RENDER_MODES}")

    # --- derived quantities -------------------------------------------------------------
    @property
    def target_lanes(self) -> dict[str, tuple[int, ...]]:
        """Objective -> lanes from which its exit is reached (left: leftmost, right: rightmost)."""
        return {
            "left": (self.n_lanes - 1,),
            "straight": tuple(range(1, self.n_lanes - 1)),
            "right": (0,),
        }

    @property
    def inflow_per_s(self) -> float:
        return self.flow_per_lane * self.n_lanes / 3600.0

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> HighwayConfig:
        unknown = set(values) - set(cls.field_names())
        if unknown:
            raise ValueError(
                f"unknown highway config keys {sorted(unknown)}; allowed are {cls.field_names()}"
            )
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> HighwayConfig:
        return dataclasses.replace(self, **changes)
