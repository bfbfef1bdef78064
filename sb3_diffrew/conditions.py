"""Conditions a trained model is driven under: an axis of the stress matrix and one value.

An axis is a float field of the run's scenario (``flow_per_lane``, ``hdv_sigma``, ...) or
``noise``, both sensor sigmas at once. The stress matrix varies one axis at a time; a failure it
finds is replayed under the same condition (``python -m sb3_diffrew.replay ... --condition
flow_per_lane=1500``).
"""

from __future__ import annotations

import dataclasses

NAMED_AXES = ("noise",)  # axes that are not one scenario field
NUMBER_TYPES = ("float", "float | None")  # the scenario fields an axis may vary (values are floats)


def env_overrides(axis: str, value: float) -> dict[str, float]:
    """The scenario fields an axis value sets (``noise``: both sensor sigmas at once)."""
    if axis == "noise":
        return {"obs_noise_position": value, "obs_noise_speed": value}
    return {axis: value}


def scenario_axes(scenario) -> list[str]:
    """The axes ``scenario`` can be varied along."""
    numbers = [f.name for f in dataclasses.fields(scenario) if str(f.type) in NUMBER_TYPES]
    return sorted({*NAMED_AXES, *numbers})


def check_condition(scenario, axis: str, value: float, where: str) -> None:
    """``ValueError`` naming what is allowed unless ``axis=value`` is a valid ``scenario``."""
    allowed = scenario_axes(scenario)
    if axis not in allowed:
        raise ValueError(f"{axis}: not an axis of {where}'s scenario: allowed are {allowed}")
    scenario.replace(**env_overrides(axis, value))


def parse_condition(text: str) -> tuple[str, float]:
    """``"AXIS=VALUE"`` as (axis, value)."""
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.isidentifier():
            raise ValueError
        return name, float(value)
    except ValueError:
        raise ValueError(f"--condition {text!r}: give AXIS=VALUE, e.g. flow_per_lane=1500 "
                         "or noise=1") from None
