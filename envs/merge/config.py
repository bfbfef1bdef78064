"""The merging zone's parameters: the highway's fields, with the road's rightmost lane an
acceleration lane fed by an on-ramp, and the ramp's own inflow."""

from __future__ import annotations

from dataclasses import dataclass

from envs.highway.config import MAX_FLOW_PER_LANE, HighwayConfig

RAMP, MAINLINE = "right", "straight"  # the objectives that name a vehicle's origin


@dataclass(frozen=True)
class MergeConfig(HighwayConfig):
    """Every highway parameter, read for the merging zone (beyond the paper, which names merging
    zones as future work). Lane 0 is the acceleration lane: it starts at the road's entry, where
    the ramp's vehicles enter, and ends at the merge point, the road's end; lanes 1 ..
    ``n_lanes - 1`` are the mainline. ``flow_per_lane`` (the highway's 250) feeds each mainline
    lane, ``ramp_flow`` the acceleration lane. A ramp vehicle's objective is ``right`` (it came
    in on the right), a mainline vehicle's ``straight``; both must reach the mainline."""

    n_lanes: int = 5
    """The acceleration lane and 4 mainline lanes."""
    objective_probs: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Every mainline vehicle's objective is ``straight``; ramp vehicles are ``right``."""
    ramp_flow: float = 400.0
    """Vehicles per hour entering the acceleration lane from the ramp (Poisson, the same
    penetration as the mainline)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.ramp_flow <= MAX_FLOW_PER_LANE:
            raise ValueError(f"ramp_flow={self.ramp_flow!r} is out of range: allowed is "
                             f"0..{MAX_FLOW_PER_LANE:g} veh/h")
        if self.objective_probs[2] != 0.0 or self.objective_probs[0] != 0.0:
            raise ValueError(f"objective_probs={self.objective_probs!r}: in the merging zone every "
                             "mainline vehicle goes straight on (0, 1, 0); the ramp's vehicles are "
                             "set by ramp_flow")
        if self.exits != "by_lane":
            raise ValueError(f"exits={self.exits!r}: the merging zone has one exit, the mainline "
                             "('by_lane')")

    @property
    def target_lanes(self) -> dict[str, tuple[int, ...]]:
        """Every vehicle's target is the mainline: lanes 1 .. n_lanes - 1."""
        mainline = tuple(range(1, self.n_lanes))
        return {"left": mainline, "straight": mainline, "right": mainline}

    @property
    def inflow_per_s(self) -> float:
        """The mainline's inflow (the ramp's is ``ramp_flow``)."""
        return self.flow_per_lane * (self.n_lanes - 1) / 3600.0
