"""The merging zone's ParallelEnv: the highway env on the merge's road; its documentation
is ``envs/merge_v0.py``'s docstring."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from envs.highway.highway import HighwayEnv

from . import scenario
from .config import MergeConfig

LANE_END_TOLERANCE = 1e-3  # m: SUMO holds such a vehicle's front at the lane's end


class MergeEnv(HighwayEnv):
    metadata = {**HighwayEnv.metadata, "name": "merge_v0"}

    def __init__(self, config: MergeConfig | None = None, **kwargs: Any) -> None:
        cfg = config.replace(**kwargs) if config is not None else MergeConfig(**kwargs)
        if not isinstance(cfg, MergeConfig):
            raise TypeError(f"MergeEnv needs a MergeConfig, not {type(cfg).__name__}")
        super().__init__(cfg)
        # SUMO stops a vehicle at the end of a lane without continuation: a CAV that gets there
        # in the acceleration lane has missed its merge and leaves the road as wrong_lane.
        self._lane_end[0] = cfg.road_length - LANE_END_TOLERANCE

    def _sumo_files(self) -> tuple[Path, Path]:
        cfg = self.config
        assert isinstance(cfg, MergeConfig)  # checked in __init__
        return scenario.build_network(cfg), scenario.build_routes(cfg)

    def _exit_for(self, lane: int) -> str:
        return scenario.MAINLINE_EDGE

    def _render_labels(self) -> dict[str, Any]:
        mainline = {lane: ("mainline", 1) for lane in range(1, self.config.n_lanes)}
        return {"lane_labels": mainline, "cav_labels": (None, "CAV on the mainline", "CAV from the ramp")}
