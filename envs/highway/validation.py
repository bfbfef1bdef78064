"""Type checks for the frozen config dataclasses, driven by their annotations.

Range checks alone let NaN through (``nan < 0`` is False) and accept ``episode_steps=2.5`` or
``mask_unsafe_lane_changes="no"``; this one mechanism checks every field's type first:
``int`` is an integer (not a bool), ``float`` a finite real number, ``bool`` a real boolean,
``str`` a string, ``X | None`` also None, ``tuple[float, ...]`` finite numbers.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_value(name: str, value: Any, annotation: str) -> Any:
    """``value`` converted to its annotated type; ValueError naming the field otherwise."""
    kinds = [part.strip() for part in annotation.split("|")]
    if value is None:
        if "None" in kinds:
            return None
        raise ValueError(f"{name}=None is not allowed: expected {annotation}")
    kind = kinds[0]
    if kind == "int":
        if not _is_int(value):
            raise ValueError(f"{name}={value!r} must be an integer")
        return value
    if kind == "float":
        if not _is_finite_number(value):
            raise ValueError(f"{name}={value!r} must be a finite number")
        return float(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{name}={value!r} must be true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{name}={value!r} must be a string")
        return value
    if kind.startswith("tuple[float"):
        if not isinstance(value, (list, tuple)) or not all(_is_finite_number(v) for v in value):
            raise ValueError(f"{name}={value!r} must be a list of finite numbers")
        return tuple(float(v) for v in value)
    return value  # dict and other free-form fields


def check_fields(obj: Any) -> None:
    """Check (and normalise: ints given for floats become floats) every field of a frozen
    dataclass instance in place."""
    for f in dataclasses.fields(obj):
        value = check_value(f.name, getattr(obj, f.name), str(f.type))
        object.__setattr__(obj, f.name, value)
