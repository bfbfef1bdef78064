"""Weights and constants of every reward (GR, CR, DR) in one documented, validated object."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from envs.highway.validation import check_fields

CENTERING_MODES = ("oracle", "simple", "fixed")
DR_FLOWS = ("mean", "sum")
DR_NORMS = ("mean", "n+1")
DR_SAFETY = ("collision", "headway", "none")
DR_ARRIVALS = ("once", "zone", "none")
DR_SPEED_REFERENCES = ("post", "prev")
LANE_CHANGE_COSTED = ("all", "not_toward")
# Names that changed: an old config.yaml or --set reads as the new name.
RENAMED = {"dr_lane_change_cost": "lane_change_cost", "dr_lane_change_cost_on": "lane_change_cost_on"}
DR_ARRIVAL_LANES = ("post", "pre")


@dataclass(frozen=True)
class RewardConfig:
    """All reward parameters; defaults from the paper (Table 2) and the authors' configuration."""

    # --- GR, Eq. 18 (authors' configuration) ---------------------------------------------
    gr_w_speed: float = 10.0
    """w1: weight of sum_i v_i / v_max over all vehicles on the road."""
    gr_w_intention: float = 30.0
    """w2: weight per CAV that left the road in a target lane this step (N_sat)."""
    gr_w_collision: float = -50.0
    """w3: weight per vehicle involved in a collision this step (N_col)."""
    gr_w_lane_change: float = -8.0
    """w4: weight per CAV changing lanes "frequently" this step (N_LC)."""
    gr_lane_change_window: int = 20
    """A lane change is frequent if the same CAV changed lanes within this many steps (2 s)."""
    # --- CR: reward centering of GR (Naik et al. 2024) -----------------------------------
    cr_mode: str = "oracle"
    """``oracle`` (the paper's "oracle centering"): subtract the average reward per step of the
    current policy, measured over its last ``cr_window`` finished episodes and held fixed
    within an episode (Naik et al.'s oracle knows r(pi) of a fixed policy in advance; a learning
    policy has no such constant, so its latest measured average is the closest faithful value).
    ``simple``: subtract r_bar, tracked by r_bar <- r_bar + beta (R - r_bar) every step;
    ``fixed``: subtract ``cr_offset`` (r(pi) measured beforehand, e.g. by ``evaluate.py``)."""
    cr_window: int = 10
    """Finished episodes (of all env copies) whose average reward ``oracle`` subtracts."""
    cr_beta: float = 1e-3
    """Step size of simple centering (time scale 1/beta = 1000 steps, about 5.5 episodes)."""
    cr_offset: float = 0.0
    """The constant subtracted in ``fixed`` mode."""
    cr_initial: float = 0.0
    """Initial r_bar of simple centering, and of oracle centering before its first episode."""
    # --- DR, Eq. 19-25 (Table 2) -----------------------------------------------------------
    dr_omega: tuple[float, float, float, float] = (10.0, 1e3, 1.0, -5.0)
    """omega_1..4 of Eq. 19: action reward, position reward, flow, safety."""
    dr_sigma: float = 60.0
    """Longitudinal decay sigma of the potential field (Eq. 21)."""
    dr_zeta: float = 1.0
    """Lateral decay zeta of the potential field (Eq. 21)."""
    dr_road_length: float | None = None
    """l of Eq. 21; None takes the env's road length (250 m)."""
    dr_arrival: float = 30.0
    """"Reward for arrival" (Table 2: 30), paid as ``dr_arrival_mode`` says."""
    dr_arrival_mode: str = "once"
    """``once``: per CAV that left the road in a target lane this step (our reading of the
    paper; flagged: the paper does not say). ``zone``: the authors' code, per CAV per step in
    the last ``dr_arrival_zone`` metres, in a target lane, faster than
    ``dr_arrival_min_speed``. ``none``: no arrival reward."""
    dr_arrival_lane: str = "post"
    """Which lane ``zone`` checks: ``post``, the lane after the step, paying on the exit step
    too; ``pre`` (the authors' code, where only vehicles still on the road are paid): the lane
    before the step, and nothing on the step the CAV leaves."""
    dr_arrival_zone: float = 30.0
    """Length (m) of the zone before the road's end in which ``zone`` pays."""
    dr_arrival_min_speed: float = 5.0
    """Speed (m/s) a CAV must exceed in the zone for ``zone`` to pay."""
    dr_keep_speed: float = 18.0
    """r_a (Eq. 20) is 1 when accelerating, or keeping a speed above this (m/s). Paper silent
    ("keep high speed"); from the authors' code: post-step speed + 2 > 20."""
    dr_keep_speed_on: str = "post"
    """``post``: the speed after the step (the authors' code); ``prev``: before it."""
    dr_flow: str = "mean"
    """r_flow (Eq. 24): ``mean`` of v / norm over the road's vehicles (the paper) or ``sum``
    (the authors' code)."""
    dr_flow_norm: float | None = None
    """The speed r_flow divides by; None: v_max (the paper). The authors' code: 30."""
    dr_norm: str = "mean"
    """How the per-CAV action and position terms become the team's: ``mean`` over the acting
    CAVs (the paper's 1/N) or ``n+1``: sum / (N + 1) (the authors' code)."""
    dr_safety: str = "collision"
    """r_safe (Eq. 25): ``collision``, vehicles in a collision this step (the paper);
    ``headway``: CAVs closer than ``dr_headway`` to their leader, every step (the authors'
    code, which never penalised collisions); ``none``."""
    dr_headway: float = 10.0
    """Bumper-to-bumper gap (m) to the leader under which ``headway`` counts: Flow's
    ``get_headway``, which the authors' code compares with 10."""
    # --- every reward alike -----------------------------------------------------------------
    lane_change_cost: float = 0.0
    """Beyond the paper (0: the paper's rewards): a cost per lane change of a CAV, added to GR,
    CR (before the centering), DR and a user's reward as component ``lane_change_cost``:
    summed over the acting CAVs and divided by their number (DR: as ``dr_norm`` says, like its
    action term). DR's lateral term pays for a move toward a target lane, but a change that
    gains nothing costs nothing, so a value method's greedy policy is indifferent between
    holding and weaving; this breaks the tie (docs/learning.md)."""
    lane_change_cost_on: str = "all"
    """Which lane changes ``lane_change_cost`` charges: ``all``, or ``not_toward``: only
    those that do not bring the CAV closer to its target lanes (leaving them, moving further
    away, or moving between them), so the changes a CAV needs stay free to explore."""
    dr_team: bool = True
    """True (the paper): every CAV gets the team reward mean_i(w1 r_a + w2 r_p) + shared terms.
    False (beyond the paper): per-CAV credit, each CAV gets its own w1 r_a + w2 r_p and its own
    arrival reward plus the shared flow and safety terms."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free parameters for a user's own reward callable."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.gr_lane_change_window < 1:
            raise ValueError(f"gr_lane_change_window={self.gr_lane_change_window!r} must be >= 1 step")
        if self.cr_mode not in CENTERING_MODES:
            raise ValueError(f"cr_mode={self.cr_mode!r} is unknown: allowed are {CENTERING_MODES}")
        if self.cr_window < 1:
            raise ValueError(f"cr_window={self.cr_window!r} must be >= 1 episode")
        if not 0.0 < self.cr_beta <= 1.0:
            raise ValueError(f"cr_beta={self.cr_beta!r} is out of range: allowed is (0, 1]")
        if len(self.dr_omega) != 4:
            raise ValueError(f"dr_omega={self.dr_omega!r} must have 4 weights (omega_1..4 of Eq. 19)")
        if self.dr_sigma <= 0:
            raise ValueError(f"dr_sigma={self.dr_sigma!r} must be > 0 (longitudinal decay of Eq. 21)")
        if self.dr_zeta < 0:
            raise ValueError(f"dr_zeta={self.dr_zeta!r} must be >= 0 (lateral decay of Eq. 21)")
        if self.dr_road_length is not None and self.dr_road_length <= 0:
            raise ValueError(f"dr_road_length={self.dr_road_length!r} must be > 0 or None")
        if self.lane_change_cost < 0:
            raise ValueError(f"lane_change_cost={self.lane_change_cost!r} must be >= 0 "
                             "(a cost per lane change)")
        for name in ("dr_keep_speed", "dr_arrival_zone", "dr_arrival_min_speed", "dr_headway"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0")
        if self.dr_flow_norm is not None and self.dr_flow_norm <= 0:
            raise ValueError(f"dr_flow_norm={self.dr_flow_norm!r} must be > 0 m/s or None")
        for name, allowed in (("dr_arrival_mode", DR_ARRIVALS), ("dr_arrival_lane", DR_ARRIVAL_LANES),
                              ("dr_keep_speed_on", DR_SPEED_REFERENCES),
                              ("lane_change_cost_on", LANE_CHANGE_COSTED),
                              ("dr_flow", DR_FLOWS), ("dr_norm", DR_NORMS), ("dr_safety", DR_SAFETY)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is unknown: allowed are {allowed}")
        object.__setattr__(self, "dr_omega", tuple(float(w) for w in self.dr_omega))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RewardConfig:
        names = [f.name for f in dataclasses.fields(cls)]
        values = dict(values)
        for old, new in RENAMED.items():
            if old in values:
                if new in values and values[new] != values[old]:
                    raise ValueError(f"reward config sets both {old} (the old name) and {new}: keep {new}")
                values[new] = values.pop(old)
        unknown = set(values) - set(names)
        if unknown:
            raise ValueError(f"unknown reward config keys {sorted(unknown)}; allowed are {names}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["dr_omega"] = list(self.dr_omega)
        return out
