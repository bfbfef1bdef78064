"""Fast acting behind one seam: NumPy mirrors of a policy's acting pass.

``numpy_actor(policy)`` returns the mirror of a supported policy, or None (the algorithm then
acts through torch, the same result more slowly):

- an actor-critic (MAPPO's and IPPO's ``SeatPolicy``, the central critic's split):
  :class:`NumpyActorCritic`, the masked-softmax draw (or arg-max), the values and the
  log-probabilities; built from float64 copies of the weights (``numpy_mlp.linear_view``), so
  refresh it after every update;
- a Q-network (MADQN's): :class:`NumpyQ`, greedy legal actions, on views of the weights that
  follow the optimiser.

Learning stays in torch. ``tests/test_seats.py`` and ``tests/test_madqn.py`` check each mirror
against its torch pass.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor

from .numpy_mlp import Layers, apply_linear, linear_view, numpy_layers, run_mlp

MASKED_LOGIT = -1e8  # what sb3-contrib 2.9's MaskableCategorical puts on masked actions


class NumpyActorCritic:
    """The acting pass of a MaskablePPO-style actor-critic (module docstring)."""

    def __init__(self, actor_dim: int | None, pi: Layers, vf: Layers, action_head, value_head) -> None:
        self.actor_dim, self.pi, self.vf = actor_dim, pi, vf
        self.action_head, self.value_head = action_head, value_head

    def __call__(self, obs: np.ndarray, masks: np.ndarray, uniforms: np.ndarray | None = None,
                 deterministic: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions, values (n, 1) float32, log-probabilities float32) of ``obs``'s rows.
        ``uniforms`` (one per row in [0, 1)) drive the draw; None: torch's generator draws
        them, so a seed still fixes the run."""
        x = obs.reshape(len(obs), -1)
        logits = apply_linear(run_mlp(self.pi, x[:, : self.actor_dim]), self.action_head)
        logits = np.where(masks.reshape(logits.shape), logits, MASKED_LOGIT)
        logits -= logits.max(axis=1, keepdims=True)
        cdf = np.exp(logits).cumsum(axis=1)  # masked actions add exactly 0
        log_p = logits - np.log(cdf[:, -1:])
        if deterministic:
            actions = log_p.argmax(axis=1)
        else:
            # Inverse-CDF sampling from the masked softmax (what torch.multinomial draws): the
            # first action whose cumulative weight exceeds u in [0, total).
            if uniforms is None:
                uniforms = th.rand(len(x), 1, dtype=th.float64).numpy()
            actions = (cdf <= uniforms.reshape(-1, 1) * cdf[:, -1:]).sum(axis=1)
        values = apply_linear(run_mlp(self.vf, x), self.value_head)
        return actions, values.astype(np.float32), log_p[np.arange(len(x)), actions].astype(np.float32)


class NumpyQ:
    """Greedy legal actions of an MLP Q-network (module docstring)."""

    def __init__(self, layers: Layers, n_features: int) -> None:
        self.layers, self.n_features = layers, n_features

    def greedy(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        q = run_mlp(self.layers, obs[:, : self.n_features])
        return np.where(masks, q, -np.inf).argmax(axis=1)


def numpy_actor(policy) -> NumpyActorCritic | NumpyQ | None:
    """The NumPy mirror of ``policy``'s acting pass, or None where it cannot mirror one (a GPU
    policy, a features extractor other than flatten, activations other than tanh/ReLU)."""
    if policy.device.type != "cpu":
        return None
    q_net = getattr(policy, "q_net", None)
    if q_net is not None:  # MADQN: the online network, read through views
        layers = numpy_layers(q_net.q_net)
        return None if layers is None else NumpyQ(layers, q_net.features_extractor.features_dim)
    extractors = (policy.features_extractor, policy.pi_features_extractor, policy.vf_features_extractor)
    actor_dim = getattr(policy.mlp_extractor, "actor_dim", None)  # the central critic's split
    if (not all(type(e) is FlattenExtractor for e in extractors)
            or (type(policy.mlp_extractor) is not MlpExtractor and actor_dim is None)):
        return None
    # Copies: row by row the same results however many rows a call gets (linear_view), so a
    # pipelined rollout acting group by group makes the step-by-step loop's decisions, bit for bit.
    nets = [numpy_layers(policy.mlp_extractor.policy_net, copy=True),
            numpy_layers(policy.mlp_extractor.value_net, copy=True)]
    if None in nets:
        return None
    heads = [linear_view(lin, copy=True) for lin in (policy.action_net, policy.value_net)]
    return NumpyActorCritic(actor_dim, *nets, *heads)
