"""A QMIX agent exported by ``python -m sb3_diffrew.export RUN --format qmix-agent``, acting
with NumPy and safetensors alone (no torch, no SB3, no sb3-diffrew): copy this file.

    agent = QmixAgent("agent.safetensors")
    agent.reset(copies=1)
    actions = agent.act(obs, masks)              # obs (copies * seats, obs_dim), masks (.., 9)

What QMIX's agent network is (EPyMARL's RNN agent, shared by every seat): input = the seat's
observation, the one-hot of its last action (zero after a decision the seat held no vehicle)
and, if ``seat_id``, a one-hot seat id; ``relu(fc1)`` -> ``GRUCell`` (memory zeroed where the
seat held no vehicle at the last decision) -> ``fc2`` (+ the ``local`` head, if present) ->
Q over 9 actions; the greedy legal action is the agent's decision. Seats are the VecEnv's:
``seats`` rows per env copy, a seat with one legal action is empty. The mixer, which only
learning needs, is not exported. The file's metadata holds the sizes.
"""

from __future__ import annotations

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


class QmixAgent:
    def __init__(self, path: str) -> None:
        self.w = load_file(path)
        with safe_open(path, "numpy") as f:
            meta = f.metadata()
        self.obs_dim, self.n_actions = int(meta["obs_dim"]), int(meta["n_actions"])
        self.seats, self.hidden_dim = int(meta["seats"]), int(meta["hidden_dim"])
        self.seat_id = meta["seat_id"] == "true"
        self.reset()

    def reset(self, copies: int = 1) -> None:
        """Forget the memory: a new simulation (the env's traffic is continuous otherwise)."""
        n = copies * self.seats
        self.hidden = np.zeros((n, self.hidden_dim), np.float32)
        self.last_action = np.full((copies, self.seats), -1)
        self.last_active = np.zeros((copies, self.seats), bool)

    def _linear(self, name: str, x: np.ndarray) -> np.ndarray:
        return x @ self.w[f"{name}.weight"].T + self.w[f"{name}.bias"]

    def act(self, obs: np.ndarray, masks: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """Greedy legal actions of every seat; ``episode_start``: seats whose episode began."""
        k, a = self.seats, self.n_actions
        obs = np.asarray(obs, np.float32).reshape(-1, k, self.obs_dim)
        c, n = obs.shape[0], obs.shape[0] * k
        masks = np.asarray(masks, bool).reshape(c, k, a)
        active = masks.sum(-1) > 1  # an empty seat has one legal action
        last_active = self.last_active
        if episode_start is not None:
            last_active = last_active & ~np.asarray(episode_start, bool).reshape(c, k)
        onehot = np.eye(a, dtype=np.float32)[np.maximum(self.last_action, 0)]
        parts = [obs, onehot * last_active[..., None]]
        if self.seat_id:
            parts.append(np.broadcast_to(np.eye(k, dtype=np.float32), (c, k, k)))
        x = np.maximum(self._linear("fc1", np.concatenate(parts, axis=-1).reshape(n, -1)), 0)
        h = self.hidden * last_active.reshape(n, 1)
        gx = x @ self.w["rnn.weight_ih"].T + self.w["rnn.bias_ih"]
        gh = h @ self.w["rnn.weight_hh"].T + self.w["rnn.bias_hh"]
        d = self.hidden_dim  # torch's GRUCell: gates r, z, n; n = tanh(x_n + r * (W_hn h + b_hn))
        r = 1.0 / (1.0 + np.exp(-(gx[:, :d] + gh[:, :d])))
        z = 1.0 / (1.0 + np.exp(-(gx[:, d:2 * d] + gh[:, d:2 * d])))
        cand = np.tanh(gx[:, 2 * d:] + r * gh[:, 2 * d:])
        self.hidden = ((1.0 - z) * cand + z * h).astype(np.float32)
        q = self._linear("fc2", self.hidden)
        if "local.weight" in self.w:
            q = q + self._linear("local", self.hidden)
        q = q.reshape(c, k, a)
        q[~masks] = -np.inf
        actions = q.argmax(-1)
        self.last_action, self.last_active = np.where(active, actions, -1), active
        return actions.reshape(-1)
