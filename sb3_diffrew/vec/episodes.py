"""One episode's account, the same for every vector layer: the paper's metrics (``metrics``),
the team return and its components, and how many CAV-steps had a learner row.

Its :meth:`EpisodeAccount.summary` is what reaches the loggers as ``episode_metrics``.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from ..metrics import MetricsAccumulator


class EpisodeAccount:
    """Feed it every step (:meth:`add_step`); :meth:`summary` closes the episode."""

    def __init__(self, base_env, n_rows: int) -> None:
        """``base_env``: the unwrapped highway env; ``n_rows``: learner rows (seats or slots)
        per copy, the denominator of ``occupied_share``."""
        self.base, self.n_rows = base_env, n_rows
        self.new_episode()

    def new_episode(self) -> None:
        self._metrics = MetricsAccumulator(self.base.config.step_length, self.base.config.d_max)
        self._return = 0.0
        self._components: dict[str, float] = defaultdict(float)
        self._seated_steps = self._unseated_steps = self._steps = 0
        stats = self.base.stats
        self._inserted_at_start = (stats.get("cav_inserted", 0), stats.get("cav_uncontrolled", 0))

    def add_step(self, record: dict[str, Any], per_cav: list[float], components: dict, seated: int) -> None:
        """One step: its record, the acting CAVs' rewards, the reward's components, and how
        many of the acting CAVs had a learner row."""
        self._metrics.add_step(record)
        self._steps += 1
        acting = len(per_cav)
        self._seated_steps += seated
        self._unseated_steps += acting - seated
        if acting:  # the team's reward; with per-CAV credit, the mean over the CAVs
            self._return += sum(per_cav) / acting
            for name, value in components.items():
                self._components[name] += value

    def summary(self) -> dict[str, Any]:
        self._metrics.end_episode()
        cav_steps = self._seated_steps + self._unseated_steps
        return {"team_return": self._return,
                "occupied_share": self._seated_steps / max(1, self._steps * self.n_rows),
                "unseated_share": self._unseated_steps / cav_steps if cav_steps else 0.0,
                "sumo_restarts": int(self.base.stats.get("sumo_restarts", 0)),
                # CAVs that entered this episode and found no slot (SUMO drove them)
                "uncontrolled_share": self._uncontrolled_share(),
                "components": dict(self._components), "metrics": self._metrics.summary(),
                "raw_metrics": self._metrics.raw()}

    def _uncontrolled_share(self) -> float:
        inserted0, uncontrolled0 = self._inserted_at_start
        inserted = self.base.stats.get("cav_inserted", 0) - inserted0
        uncontrolled = self.base.stats.get("cav_uncontrolled", 0) - uncontrolled0
        return uncontrolled / inserted if inserted > 0 else 0.0
