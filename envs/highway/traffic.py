"""The SUMO side of the highway env: (re)starting and warming up the simulation, vehicles
entering and leaving, slots claimed and released, collisions, stalls and jams, and the road
read back after each step. ``HighwayEnv`` (``highway.py``) is the PettingZoo API on top."""

from __future__ import annotations

import bisect
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import sumo_backend
from .config import OBJECTIVES
from .scenario import ROAD, build_network, build_routes

if TYPE_CHECKING:
    from .config import HighwayConfig

# TraCI variable ids (traci.constants): speed, road id, lane index, lane position.
VAR_SPEED, VAR_ROAD_ID, VAR_LANE_INDEX, VAR_LANEPOSITION = 0x40, 0x50, 0x52, 0x56
SUBSCRIBED = (VAR_SPEED, VAR_ROAD_ID, VAR_LANE_INDEX, VAR_LANEPOSITION)
EXITS = ("success", "wrong_lane", "collision", "stalled")
# speedMode 32: every check off (Eq. 5 speed is applied exactly); 31: SUMO's safe defaults.
# laneChangeMode 0: no lane change of SUMO's own, TraCI requests executed without regard for
# others (collisions possible); 512: requests respect the other drivers' safe gaps.
UNSAFE_MODES = (32, 0)
SAFE_MODES = (31, 512)
SUMO_DEFAULT_MODES = (31, 1621)
ROUTE_ZONE_S = 1.5  # seconds at the speed limit before the road's end where routes follow lanes
MAX_EXTRA_WARMUP = 3000  # steps (5 min) waiting for warmup_min_cavs before giving up on them


class SumoTraffic:
    """Mixin of ``HighwayEnv``: the simulation and the per-slot vehicle bookkeeping."""

    # what HighwayEnv (highway.py) sets up before the simulation starts
    config: HighwayConfig
    stats: dict[str, int]
    _restart_warned: bool
    _sumo_drives: bool
    _follows_lane_routes: bool
    _in_target: np.ndarray  # (goal, lane) -> is a target lane of that goal
    _exit_of_lane: list[str]
    _lane_end: list[float]  # lane -> where it ends without going on (inf: it reaches an exit)

    if TYPE_CHECKING:
        def close(self) -> None: ...

        def _live_slots(self) -> list[int]: ...

    # --- simulation lifecycle --------------------------------------------------------------
    def _start(self, seed: int, used: set[int] | None = None, keep_stats: bool = False) -> None:
        """(Re)start SUMO with ``seed``, warm up, and claim the CAVs on the road into slots
        other than ``used`` (the slots already used in the running episode). ``stats`` count
        from zero for a new simulation, and go on (lost vehicles counted) after a failure."""
        self.close()
        cfg = self.config
        self._seed = seed
        self._noise_rng = np.random.default_rng([seed, 7])  # sensor noise: its own stream per simulation
        self._sumo = sumo_backend.start(cfg, self, *self._sumo_files(), seed)
        k = cfg.n_slots
        self._slot_vid: list[str | None] = [None] * k
        self._vid_slot: dict[str, int] = {}
        self._last_vid: dict[int, str] = {}
        self._vinfo: dict[str, tuple[bool, int]] = {}  # id -> (is CAV, goal); ids restart with SUMO
        # Per-slot scalars as lists: indexing numpy arrays one element at a time is slower.
        self._live: list[int] = []  # slots holding a vehicle, ascending
        self._x, self._v, self._gap = [0.0] * k, [0.0] * k, [cfg.d_max] * k
        self._lane, self._goal, self._route_lane = [0] * k, [0] * k, [-1] * k
        self._standing = [0.0] * k
        self._last_rows: dict[int, np.ndarray] = {}  # slot -> its latest observation row
        self._last_masks: dict[int, np.ndarray] = {}  # slot -> its latest action mask
        self._used: set[int] = set(used or ())
        self._added = 0
        if not keep_stats:
            self.stats = {}
        for name in ("inserted", "cav_inserted", "cav_uncontrolled", "arrived", "collided",
                     "stalled", "cav_released", "sumo_restarts", "lost_in_restart",
                     "periodic_restarts", "jam_removed",
                     *(f"cav_{e}" for e in EXITS)):
            self.stats.setdefault(name, 0)
        self._road = self._read_road({})
        for _ in range(cfg.warmup_steps):
            self._sumo.simulationStep()
            self._register_departures(claim=False)
        for _ in range(MAX_EXTRA_WARMUP if cfg.warmup_min_cavs else 0):  # the authors' start
            if sum(is_cav for is_cav, _ in self._vinfo.values()) >= cfg.warmup_min_cavs:
                break
            self._sumo.simulationStep()
            self._register_departures(claim=False)
        self._collect(claim_all=True)

    def _recover(self, err: BaseException) -> None:
        if not self._restart_warned:
            warnings.warn(f"SUMO failed mid-run ({type(err).__name__}: {err}); restarting it and carrying on",
                          RuntimeWarning, stacklevel=3)
            self._restart_warned = True
        self.stats["sumo_restarts"] += 1
        self.stats["lost_in_restart"] += len(self._vinfo)
        self._start(self._seed + self.stats["sumo_restarts"], used=self._used, keep_stats=True)

    def _sumo_files(self) -> tuple[Path, Path]:
        """The network and route files of the scenario (a variant of the road overrides it)."""
        return build_network(self.config), build_routes(self.config)

    # --- per-step bookkeeping ----------------------------------------------------------

    def _register_departures(self, claim: bool) -> None:
        veh = self._sumo.vehicle
        cfg = self.config
        half = cfg.full_penetration_half_agents and cfg.penetration == 1.0
        for vid in self._sumo.simulation.getDepartedIDList():
            veh.subscribe(vid, SUBSCRIBED)
            vtype, objective = vid.split(".")[0].split("_")[:2]
            is_cav = vtype == "cav"
            self.stats["inserted"] += 1
            if is_cav and half and self.stats["cav_inserted"] % 2 == 1:
                is_cav = False  # the authors' p = 1.0: this flow's "CAVs" are not agents
                self.stats["cav_inserted"] += 1
                veh.setColor(vid, (200, 200, 200, 255))
            elif is_cav:
                self.stats["cav_inserted"] += 1
            self._vinfo[vid] = (is_cav, OBJECTIVES.index(objective))
            if is_cav and claim:
                self._claim(vid)
            elif not is_cav and cfg.hdv_lc_mode is not None:
                veh.setLaneChangeMode(vid, cfg.hdv_lc_mode)

    def _claim(self, vid: str) -> None:
        free = [k for k in range(self.config.n_slots)
                if self._slot_vid[k] is None and k not in self._used]
        if not free:
            self.stats["cav_uncontrolled"] += 1
            return
        k = free[0]
        self._slot_vid[k], self._vid_slot[vid] = vid, k
        bisect.insort(self._live, k)
        self._used.add(k)
        self._goal[k] = self._vinfo[vid][1]
        self._standing[k] = 0.0
        if self._sumo_drives:  # SUMO's own modes and the objective's route, as an HDV
            return
        speed_mode, lc_mode = SAFE_MODES if self.config.sumo_safety else UNSAFE_MODES
        speed_mode = speed_mode if self.config.cav_speed_mode is None else self.config.cav_speed_mode
        lc_mode = lc_mode if self.config.cav_lc_mode is None else self.config.cav_lc_mode
        self._sumo.vehicle.setSpeedMode(vid, speed_mode)
        self._sumo.vehicle.setLaneChangeMode(vid, lc_mode)
        self._route_lane[k] = -1  # its SUMO route is its objective's: set it by lane near the end

    def _release(self, k: int) -> None:
        vid = self._slot_vid[k]
        assert vid is not None  # a live slot holds a vehicle
        self._last_vid[k] = vid
        self._slot_vid[k] = None
        self._vid_slot.pop(vid, None)
        self._live.remove(k)

    def _collect(self, claim_all: bool = False) -> tuple[dict[int, str], int]:
        """Read the simulation after a step: departures, collisions, exits, stalls."""
        sim, veh, cfg = self._sumo.simulation, self._sumo.vehicle, self.config
        self._register_departures(claim=True)
        colliding = set(sim.getCollidingVehiclesIDList())
        for vid in colliding:
            if self._vinfo.pop(vid, None) is not None:
                self.stats["collided"] += 1
        for vid in sim.getArrivedIDList():  # also lists vehicles removed for a collision
            if self._vinfo.pop(vid, None) is not None:
                self.stats["arrived"] += 1
        results = veh.getAllSubscriptionResults()
        self._road = self._read_road(results)
        if claim_all:
            for vid, (is_cav, _) in self._vinfo.items():
                if is_cav and vid not in self._vid_slot and results.get(vid, {}).get(VAR_ROAD_ID) == ROAD:
                    self._claim(vid)
        exits: dict[int, str] = {}
        route_zone = cfg.road_length - ROUTE_ZONE_S * cfg.speed_limit
        for k in self._live_slots():
            vid = self._slot_vid[k]
            assert vid is not None  # a live slot holds a vehicle
            res = results.get(vid)
            if vid in colliding:
                exits[k] = "collision"
                if cfg.collision_action != "remove" and res is not None:
                    self._hand_back(vid)  # SUMO drives it on (it was teleported or kept)
            elif res is None or res[VAR_ROAD_ID] != ROAD:
                exits[k] = "success" if self._in_target[self._goal[k], self._lane[k]] else "wrong_lane"
                if res is not None:  # hand the vehicle back to SUMO for its exit edge
                    self._hand_back(vid)
                    self.stats["cav_released"] += 1
            else:
                lane, x = res[VAR_LANE_INDEX], res[VAR_LANEPOSITION]
                if lane != self._route_lane[k] and x > route_zone and self._follows_lane_routes:
                    # Route it to the exit its lane feeds, so it never sticks at the road's end.
                    # Only near the end: CAVs make no strategic lane changes, so the route
                    # matters nowhere else, and setRoute on every lane change would cost a step's time.
                    veh.setRoute(vid, [ROAD, self._exit_of_lane[lane]])
                    self._route_lane[k] = lane
                self._x[k], self._lane[k], self._v[k] = x, lane, res[VAR_SPEED]
                self._standing[k] = self._standing[k] + cfg.step_length if res[VAR_SPEED] < 0.1 else 0.0
                if x >= self._lane_end[lane]:  # at the end of a lane that does not go on
                    self._remove(vid)
                    exits[k] = "wrong_lane"
                elif self._standing[k] > cfg.stall_time:
                    self._remove(vid)
                    self.stats["stalled"] += 1
                    exits[k] = "stalled"
        if cfg.jam_removal_cavs and len(self._live) - len(exits) > cfg.jam_removal_cavs:
            self._remove_jam(results, exits)
        for k, outcome in exits.items():
            self.stats[f"cav_{outcome}"] += 1
            self._release(k)
        return exits, len(colliding)

    def _remove(self, vid: str) -> None:
        # SUMO 1.28 keeps the subscription of a vehicle removed by TraCI and fails the next
        # simulationStep with "Vehicle ... is not known": drop the subscription first.
        self._sumo.vehicle.unsubscribe(vid)
        self._sumo.vehicle.remove(vid)
        self._vinfo.pop(vid, None)

    def _hand_back(self, vid: str) -> None:
        veh = self._sumo.vehicle
        veh.setSpeedMode(vid, SUMO_DEFAULT_MODES[0])
        veh.setLaneChangeMode(vid, SUMO_DEFAULT_MODES[1])
        veh.setSpeed(vid, -1)

    def _remove_jam(self, results: dict, exits: dict[int, str]) -> None:
        """The authors' jam clearing: every vehicle on the road slower than
        ``jam_removal_speed`` is removed; a CAV in a slot ends as ``stalled``."""
        for vid, res in results.items():
            if res[VAR_ROAD_ID] != ROAD or res[VAR_SPEED] >= self.config.jam_removal_speed:
                continue
            k = self._vid_slot.get(vid)
            if k is not None and k in exits:
                continue
            self._remove(vid)
            self.stats["jam_removed"] += 1
            if k is not None:
                exits[k] = "stalled"
                self.stats["stalled"] += 1

    def _read_road(self, results: dict) -> dict[str, list]:
        """Vehicles on the controlled road, as parallel lists (ids, x, lane, v, cav, goal)."""
        on_road = [(vid, r) for vid, r in results.items() if r[VAR_ROAD_ID] == ROAD]
        info = self._vinfo
        unknown = (False, 0)
        kinds = [info.get(vid, unknown) for vid, _ in on_road]
        return {
            "ids": [vid for vid, _ in on_road],
            "x": [r[VAR_LANEPOSITION] for _, r in on_road],
            "lane": [r[VAR_LANE_INDEX] for _, r in on_road],
            "v": [r[VAR_SPEED] for _, r in on_road],
            "cav": [c for c, _ in kinds],
            "goal": [g for _, g in kinds],
        }

