"""Fast acting behind one seam: NumPy mirrors of a policy's acting pass.

``numpy_actor(policy)`` returns the mirror of a supported policy, or None (the algorithm then
acts through torch, the same result more slowly):

- an actor-critic (MAPPO's and IPPO's ``SeatPolicy``, the central critic's split):
  :class:`NumpyActorCritic`, the masked-softmax draw (or arg-max), the values and the
  log-probabilities; built from float64 copies of the weights (``numpy_mlp.linear_view``), so
  refresh it after every update;
- a Q-network (MADQN's): :class:`NumpyQ`, greedy legal actions, on views of the weights that
  follow the optimiser;
- QMIX's recurrent agent: :class:`NumpyGRUAgent`, one decision of every seat (fc1, ReLU,
  torch's GRUCell, the Q heads), on views of the weights.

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


class NumpyGRUAgent:
    """One decision of QMIX's agent for every seat (module docstring)."""

    def __init__(self, agent, n_actions: int, n_agents: int, seat_id: bool) -> None:
        self.agent, self.n_actions, self.n_agents, self.seat_id = agent, n_actions, n_agents, seat_id

    def step(self, obs: np.ndarray, last_action: np.ndarray, last_active: np.ndarray,
             hidden) -> tuple[np.ndarray, np.ndarray]:
        """(Q (C*K, A), the GRU memory after the decision) for ``obs`` (C, K, obs_dim); the
        memory is zeroed where the seat was not active at the last decision."""
        agent, n = self.agent, obs.shape[0] * obs.shape[1]
        onehot = np.eye(self.n_actions, dtype=np.float32)[np.maximum(last_action, 0)]
        parts = [obs, onehot * last_active[..., None]]  # the agent's inputs
        if self.seat_id:
            ids = np.eye(self.n_agents, dtype=np.float32)
            parts.append(np.broadcast_to(ids, (*obs.shape[:2], self.n_agents)))
        x = run_mlp([linear_view(agent.fc1), "ReLU"], np.concatenate(parts, axis=-1).reshape(n, -1))
        h = np.asarray(hidden, dtype=np.float32) * last_active.reshape(n, 1)
        rnn = agent.rnn  # torch's GRUCell: gates [r, z, n]; n = tanh(x_n + r * (W_hn h + b_hn))
        gx = x @ rnn.weight_ih.detach().numpy().T + rnn.bias_ih.detach().numpy()
        gh = h @ rnn.weight_hh.detach().numpy().T + rnn.bias_hh.detach().numpy()
        d = rnn.hidden_size
        r = 1.0 / (1.0 + np.exp(-(gx[:, :d] + gh[:, :d])))
        z = 1.0 / (1.0 + np.exp(-(gx[:, d:2 * d] + gh[:, d:2 * d])))
        cand = np.tanh(gx[:, 2 * d:] + r * gh[:, 2 * d:])
        h = ((1.0 - z) * cand + z * h).astype(np.float32)
        q = run_mlp([linear_view(agent.fc2)], h)
        if agent.local is not None:
            q = q + run_mlp([linear_view(agent.local)], h)
        return q, h


def numpy_actor(policy) -> NumpyActorCritic | NumpyQ | NumpyGRUAgent | None:
    """The NumPy mirror of ``policy``'s acting pass, or None where it cannot mirror one (a GPU
    policy, a features extractor other than flatten, activations other than tanh/ReLU)."""
    if policy.device.type != "cpu":
        return None
    if hasattr(policy, "agent"):  # QMIX
        return NumpyGRUAgent(policy.agent, policy.n_actions, policy.n_agents, policy.seat_id)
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
    actor, critic = nets
    if actor is None or critic is None:
        return None
    heads = [linear_view(lin, copy=True) for lin in (policy.action_net, policy.value_net)]
    return NumpyActorCritic(actor_dim, actor, critic, *heads)
