"""PettingZoo environments of sb3-diffrew."""

from . import highway_v0, merge_v0

__all__ = ["highway_v0", "merge_v0"]
