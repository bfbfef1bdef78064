"""The highway scenario's parameters: one typed, validated object with the paper's defaults."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any

from .validation import check_fields

BACKENDS = ("auto", "libsumo", "traci")
CAV_CONTROLS = ("policy", "sumo")
SUMO_TASKS = ("same", "own_route")
INFLOWS = ("poisson", "periodic")
CAR_FOLLOWING = ("krauss", "idm")
EXIT_LAYOUTS = ("by_lane", "all_lanes")
COLLISION_ACTIONS = ("remove", "teleport", "warn")
MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit signed integer
RENDER_MODES = (None, "human", "rgb_array")
OBJECTIVES = ("left", "straight", "right")


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not (low <= value <= high):
        raise ValueError(f"{name}={value!r} is out of range: allowed is [{low}, {high}]")


# Twice a lane's capacity (~2400 veh/h at a 1.5 s headway): enough for any congestion study,
# and a bound on SUMO's backlog of vehicles waiting to be inserted (1e9 grew without limit).
MAX_FLOW_PER_LANE = 5000.0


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
    """Inflow in vehicles per hour per lane (Table 1: 250; the authors' code ran ~340)."""
    inflow: str = "poisson"
    """``poisson`` (the paper: exponential headways) or ``periodic`` (the authors' code: each
    vehicle type and objective departs at equal intervals)."""
    objective_probs: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    """Shares of the left, straight and right objectives (the paper: a third each; the
    authors' code: 0.243, 0.515, 0.243)."""
    depart_speed: float | None = 5.0
    """Speed (m/s) vehicles enter with. Paper silent; from the authors' code: 5. None: SUMO's
    ``max``, the fastest safe speed (this project's default before the profiles)."""
    road_speed: float | None = None
    """Speed of the road's lanes in SUMO (m/s); None: ``speed_limit``. The authors' network
    has 23 while their speed_limit 25 only normalises speeds."""
    penetration: float = 0.5
    """Share of inserted vehicles that are CAVs, in [0, 1] (paper: 0.25, 0.5, 0.75, 1.0)."""
    step_length: float = 0.1
    """Simulation and decision step in seconds (10 Hz)."""
    episode_steps: int = 180
    """Decisions per episode (18 s); every live slot is truncated at the last one."""
    warmup_steps: int = 200
    """Steps simulated after (re)starting SUMO, before the first episode, to fill the road."""
    n_slots: int = 25
    """K, the number of CAV slots (``possible_agents``). Paper silent; from the authors' code:
    25. With CAVs entering at 5 m/s, 16 left 0.6 / 8.9 / 22 % of CAVs without a slot at
    50 / 75 / 100 % penetration (every CAV keeping speed and lane), 25 leaves 0 / 0.8 / 1.9 %."""
    max_neighbours: int = 8
    """N_max, rows of the neighbour matrix (Eq. 2), nearest first."""
    obs_range: float = 100.0
    """Longitudinal observation range in metres (Table 1: +-100)."""
    d_max: float = 1000.0
    """Distance reported when there is no vehicle ahead in a lane (Table 1: 1000)."""
    acc_step: float = 2.0
    """|a^acc| = |a^dec| in m/s^2 of Eq. 5 (authors' code: 2)."""
    lane_change_min_gap: float = 1.0
    """Mask a lane change if a vehicle in the target lane is closer than this, bumper to
    bumper (m). Paper silent; from the authors' code: 6 m front to front, 1 m bumper gap."""
    mask_unsafe_lane_changes: bool = True
    """Apply the gap mask above (lane changes off the road are always masked)."""
    lane_change_entry_guard: float = 0.0
    """Beyond the paper (0: off): mask a CAV's lane changes while its rear is closer than this
    (m) to the road's start, where SUMO inserts vehicles during the step, unseen by the gap
    mask computed before it (a change there can land on a vehicle entering beside it)."""
    lane_change_yield: bool = False
    """Beyond the paper (False: off): of two CAVs that change into the same lane from both
    sides in the same step, side by side (closer than ``cav_length`` + ``lane_change_min_gap``
    front to front), the rear one holds its lane, as connected vehicles that announce their
    moves would; the gap mask, computed before the step, cannot see the other's change."""
    cav_control: str = "policy"
    """``policy``: the actions drive the CAVs (the paper). ``sumo``: SUMO's Krauss and LC2013
    drive them as they drive HDVs and actions are ignored, a reference for evaluation
    (``evaluate.py --policy sumo``); beyond the paper."""
    sumo_task: str = "same"
    """With ``cav_control="sumo"``: ``same``, the learned CAVs' task: routed to the exit of the
    lane they are in during the last 1.5 s before the road's end (a wrong lane is a
    ``wrong_lane`` exit, not a wait at the lane's end) and accelerating and braking at most
    ``acc_step`` (the action space's bound). ``own_route``: SUMO's driver keeps its objective's
    route (it waits at a lane's end rather than leave wrongly) and SUMO's 2.6 / 4.5 m/s^2."""
    sumo_safety: bool = False
    """Turn SUMO's own speed and lane-change safety checks back on for CAVs."""
    cav_speed_mode: int | None = None
    """SUMO speedMode of the CAVs; None: 32 (no checks), or 31 with ``sumo_safety``. The
    authors' code: 25 (SUMO's safe speed kept)."""
    cav_lc_mode: int | None = None
    """SUMO laneChangeMode of the CAVs; None: 0, or 512 with ``sumo_safety``. Authors: 1."""
    hdv_lc_mode: int | None = None
    """SUMO laneChangeMode of the HDVs; None: SUMO's default (1621). Authors: 1 (strategic
    changes only, which with ``exits="all_lanes"`` means none)."""
    car_following: str = "krauss"
    """``krauss``: SUMO's default model for every vehicle. ``idm``: IDM with Flow's defaults
    (accel 2.6, decel 4.5, tau 1, minGap 2.5, maxSpeed 30, speedDev 0.1), the authors' code."""
    exits: str = "by_lane"
    """``by_lane`` (the paper): each exit is reached only from its target lanes. ``all_lanes``
    (the authors' network): every lane feeds every exit; success is still judged by lane."""
    collision_action: str = "remove"
    """SUMO's ``--collision.action``: ``remove`` (ours), ``teleport`` (SUMO's default, the
    authors' code) or ``warn``. A colliding CAV's slot ends as ``collision`` in every case;
    under teleport and warn SUMO then drives the vehicle on (the authors kept it an agent)."""
    stall_time: float = 30.0
    """A CAV standing still (< 0.1 m/s) this many seconds is removed as ``stalled``."""
    jam_removal_cavs: int = 0
    """0: off. Otherwise, when more than this many CAVs hold slots, every vehicle slower than
    ``jam_removal_speed`` is removed (the authors' code: 15); a CAV so removed ends as
    ``stalled``."""
    jam_removal_speed: float = 1.0
    """Speed (m/s) under which ``jam_removal_cavs`` removes vehicles."""
    warmup_min_cavs: int = 0
    """After ``warmup_steps``, keep simulating until this many CAVs are on the road (at most
    3000 more steps). The authors' code: 2, with ``warmup_steps=0``."""
    restart_every: int = 0
    """0: off. Otherwise restart SUMO (new seed, empty road, then the warm-up) every this many
    episodes, as the authors' code did every 2000."""
    obs_noise_position: float = 0.0
    """Beyond the paper (0: exact): the standard deviation (m) of Gaussian sensor noise on what
    a CAV observes of positions: its own, its gaps to the leaders and its neighbours' offsets.
    Its action mask stays exact (SUMO's own gap check, not a sensor)."""
    obs_noise_speed: float = 0.0
    """Beyond the paper (0: exact): the standard deviation (m/s) of Gaussian sensor noise on
    what a CAV observes of speeds: its own and its neighbours' differences."""
    hdv_sigma: float | None = None
    """Human drivers' imperfection (Krauss ``sigma``, 0..1); None: SUMO's default (0.5)."""
    hdv_tau: float | None = None
    """Human drivers' desired time headway (s, ``tau``); None: SUMO's default (1)."""
    hdv_lc_assertive: float | None = None
    """Human drivers' lane-change aggressiveness (LC2013 ``lcAssertive``, > 0: accepting
    smaller gaps above 1); None: SUMO's default (1)."""
    full_penetration_half_agents: bool = False
    """A reproduction of what looks like a bug in the authors' code, off in every profile: at
    penetration 1.0 every second CAV is driven by SUMO instead of the policy."""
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
        if not 0 <= self.flow_per_lane <= MAX_FLOW_PER_LANE:
            raise ValueError(
                f"flow_per_lane={self.flow_per_lane!r} is out of range: allowed is 0..{MAX_FLOW_PER_LANE:g} "
                "veh/h/lane (a lane holds about 2400 veh/h; more only grows SUMO's insertion backlog)"
            )
        _check_range("penetration", self.penetration, 0.0, 1.0)
        if not (0.001 <= self.step_length <= 1.0):  # SUMO's time resolution is 1 ms
            raise ValueError(f"step_length={self.step_length!r} is out of range: allowed is [0.001, 1] s "
                             "(SUMO counts time in milliseconds)")
        for name in ("episode_steps", "n_slots", "max_neighbours"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} is out of range: allowed is >= 1")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps={self.warmup_steps!r} must be >= 0")
        if self.lane_change_entry_guard < 0:
            raise ValueError(f"lane_change_entry_guard={self.lane_change_entry_guard!r} must be >= 0 m "
                             "(0: off)")
        for name in ("obs_range", "d_max", "acc_step", "stall_time", "cav_length"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be > 0")
        for name, high in (("obs_noise_position", 100.0), ("obs_noise_speed", 25.0)):
            _check_range(name, getattr(self, name), 0.0, high)
        if self.hdv_sigma is not None:
            _check_range("hdv_sigma", self.hdv_sigma, 0.0, 1.0)
        for name in ("hdv_tau", "hdv_lc_assertive"):
            value = getattr(self, name)
            if value is not None and not 0.0 < value <= 100.0:
                raise ValueError(f"{name}={value!r} is out of range: allowed is (0, 100] or None")
        if len(self.objective_probs) != 3 or min(self.objective_probs) < 0 or \
                abs(sum(self.objective_probs) - 1.0) > 1e-6:
            raise ValueError(f"objective_probs={self.objective_probs!r} must be 3 shares >= 0 "
                             "(left, straight, right) summing to 1")
        for name in ("depart_speed", "road_speed"):
            value = getattr(self, name)
            if value is not None and (value < 0 or (name == "road_speed" and value == 0)):
                raise ValueError(f"{name}={value!r} must be {'> 0' if name == 'road_speed' else '>= 0'} "
                                 "m/s or None")
        if self.depart_speed is not None and self.depart_speed > (self.road_speed or self.speed_limit):
            raise ValueError(f"depart_speed={self.depart_speed!r} is above the road's speed "
                             f"{self.road_speed or self.speed_limit!r} m/s: SUMO would refuse to insert "
                             "vehicles; allowed is 0..that speed, or None (SUMO's max)")
        for name in ("cav_speed_mode", "cav_lc_mode", "hdv_lc_mode"):
            value = getattr(self, name)
            if value is not None and not 0 <= value <= 4095:
                raise ValueError(f"{name}={value!r} is not a SUMO mode bit set: allowed is 0..4095 or None")
        for name in ("jam_removal_cavs", "warmup_min_cavs", "restart_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0 (0: off)")
        if self.jam_removal_speed <= 0:
            raise ValueError(f"jam_removal_speed={self.jam_removal_speed!r} must be > 0")
        for name, allowed in (("inflow", INFLOWS), ("car_following", CAR_FOLLOWING),
                              ("exits", EXIT_LAYOUTS), ("collision_action", COLLISION_ACTIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is unknown: allowed are {allowed}")
        if self.lane_change_min_gap < 0:
            raise ValueError(f"lane_change_min_gap={self.lane_change_min_gap!r} must be >= 0")
        if self.sumo_task not in SUMO_TASKS:
            raise ValueError(f"sumo_task={self.sumo_task!r} is unknown: allowed are {SUMO_TASKS}")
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
