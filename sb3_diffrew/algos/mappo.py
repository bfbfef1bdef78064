"""MAPPO-like training: sb3-contrib MaskablePPO, one policy shared by all slots, team reward.

The default critic is decentralised (it sees the slot's own observation), as in MaskablePPO.
Samples from empty slots (one legal action, so no policy gradient) are dropped from the
update entirely: they would otherwise dilute the advantage normalisation, the entropy bonus
and the value loss by the share of empty slots (80-90 % at the paper's densities).
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
import torch as th
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer, MaskableRolloutBufferSamples
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

from .masks import active_rows

MASKED_LOGIT = -1e8  # what sb3-contrib 2.9's MaskableCategorical puts on masked actions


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
        if len(active) < 2:  # (almost) nothing occupied: one harmless batch of two rows
            active = np.unique(np.concatenate([active, np.arange(min(len(self.action_masks), 2))]))[:2]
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


class SeatPolicy(MaskableActorCriticPolicy):
    """MaskablePPO's MLP policy with a lean ``forward`` and ``evaluate_actions``.

    The same networks, masking, sampling, log-probabilities and entropy as sb3-contrib 2.9
    (``torch.multinomial`` over the masked softmax; masked entries out of the entropy), without
    building a validated ``MaskableCategorical`` at every env step and every minibatch: that
    object cost ~0.25 ms of the ~2 ms a training step took (``tests/test_seats.py`` compares
    both with sb3-contrib's on a fixed batch).
    """

    def _latents(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        return (self.mlp_extractor.forward_actor(features[0]),
                self.mlp_extractor.forward_critic(features[1]))

    def _masked_log_p(self, latent_pi: th.Tensor, action_masks) -> tuple[th.Tensor, th.Tensor | None]:
        logits = self.action_net(latent_pi)
        mask = None
        if action_masks is not None:
            mask = th.as_tensor(action_masks, dtype=th.bool, device=logits.device).reshape(logits.shape)
            logits = logits.masked_fill(~mask, MASKED_LOGIT)
        return th.log_softmax(logits, dim=-1), mask

    def forward(self, obs: th.Tensor, deterministic: bool = False,
                action_masks: np.ndarray | None = None) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        latent_pi, latent_vf = self._latents(obs)
        log_p, _ = self._masked_log_p(latent_pi, action_masks)
        if deterministic:
            actions = log_p.argmax(dim=-1)
        else:
            actions = th.multinomial(log_p.exp(), 1, True).squeeze(-1)
        return actions, self.value_net(latent_vf), log_p.gather(-1, actions.unsqueeze(-1)).squeeze(-1)

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor,
                         action_masks: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        latent_pi, latent_vf = self._latents(obs)
        log_p, mask = self._masked_log_p(latent_pi, action_masks)
        log_prob = log_p.gather(-1, actions.long().reshape(-1, 1)).squeeze(-1)
        p_log_p = log_p.exp() * log_p
        if mask is not None:
            p_log_p = p_log_p.masked_fill(~mask, 0.0)
        return self.value_net(latent_vf), log_prob, -p_log_p.sum(-1)


class MAPPO(MaskablePPO):
    """MaskablePPO trained on occupied-slot samples only (see the module docstring)."""

    policy_aliases = {**MaskablePPO.policy_aliases, "MlpPolicy": SeatPolicy}

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("rollout_buffer_class", ActiveSlotRolloutBuffer)
        super().__init__(*args, **kwargs)

    def train(self) -> None:
        super().train()
        self.logger.record("train/occupied_sample_share", self.rollout_buffer.active_share)
