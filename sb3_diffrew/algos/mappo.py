"""MAPPO-like training: sb3-contrib MaskablePPO, one policy shared by all slots, team reward.

The default critic is decentralised (it sees the slot's own observation), as in MaskablePPO.
Samples from empty slots (one legal action, so no policy gradient) are dropped from the
update entirely: they would otherwise dilute the advantage normalisation, the entropy bonus
and the value loss by the share of empty slots (80-90 % at the paper's densities).
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer, MaskableRolloutBufferSamples


def active_rows(action_masks: np.ndarray) -> np.ndarray:
    """A slot is occupied at decision time iff more than one action was legal."""
    return action_masks.reshape(len(action_masks), -1).sum(axis=1) > 1


class ActiveSlotRolloutBuffer(MaskableRolloutBuffer):
    """MaskableRolloutBuffer whose minibatches hold only occupied-slot samples."""

    active_share: float = float("nan")

    def get(self, batch_size: int | None = None) -> Generator[MaskableRolloutBufferSamples, None, None]:
        assert self.full, ""
        if not self.generator_ready:
            for tensor in ("observations", "actions", "values", "log_probs", "advantages",
                           "returns", "action_masks"):
                self.__dict__[tensor] = self.swap_and_flatten(self.__dict__[tensor])
            self.generator_ready = True
        active = np.flatnonzero(active_rows(self.action_masks))
        self.active_share = len(active) / len(self.action_masks)
        if len(active) == 0:  # nothing occupied in this rollout: one harmless batch
            active = np.arange(min(len(self.action_masks), 2))
        indices = np.random.permutation(active)
        batch_size = batch_size or len(indices)
        starts = list(range(0, len(indices), batch_size))
        # sb3-contrib 2.9's MaskablePPO normalises advantages without SB3's len > 1 guard: a
        # one-sample minibatch gives std = NaN and NaN weights, so a lone remainder joins the
        # previous minibatch.
        if len(starts) > 1 and len(indices) - starts[-1] < 2:
            starts.pop()
        bounds = [*starts[1:], len(indices)]
        for start, end in zip(starts, bounds):
            yield self._get_samples(indices[start:end])


class MAPPO(MaskablePPO):
    """MaskablePPO trained on occupied-slot samples only (see the module docstring)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("rollout_buffer_class", ActiveSlotRolloutBuffer)
        super().__init__(*args, **kwargs)

    def train(self) -> None:
        super().train()
        self.logger.record("train/occupied_sample_share", self.rollout_buffer.active_share)
