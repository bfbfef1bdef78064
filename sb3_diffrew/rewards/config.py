"""Weights and constants of every reward (GR, CR, DR) in one documented, validated object."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from envs.highway.validation import check_fields

CENTERING_MODES = ("simple", "fixed")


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
    cr_mode: str = "simple"
    """``simple``: subtract r_bar, tracked by r_bar <- r_bar + beta (R - r_bar);
    ``fixed``: subtract ``cr_offset`` (oracle centering with a measured r(pi))."""
    cr_beta: float = 1e-3
    """Step size of simple centering (time scale 1/beta = 1000 steps, about 5.5 episodes)."""
    cr_offset: float = 0.0
    """The constant subtracted in ``fixed`` mode."""
    cr_initial: float = 0.0
    """Initial r_bar of simple centering."""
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
    """"Reward for arrival": added per CAV that left the road in a target lane this step."""
    dr_high_speed: float = 0.8
    """r_a (Eq. 20) is 1 when accelerating, or keeping a speed >= this fraction of v_max."""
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
        if not 0.0 <= self.dr_high_speed <= 1.0:
            raise ValueError(f"dr_high_speed={self.dr_high_speed!r} is out of range: allowed is [0, 1]")
        object.__setattr__(self, "dr_omega", tuple(float(w) for w in self.dr_omega))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RewardConfig:
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = set(values) - set(names)
        if unknown:
            raise ValueError(f"unknown reward config keys {sorted(unknown)}; allowed are {names}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["dr_omega"] = list(self.dr_omega)
        return out
