"""Episode replay for QMIX: whole episodes (chunks of continuing traffic), padded to a
fixed length, with ``filled`` (step exists) and ``terminated`` (team end, no bootstrap)."""

from __future__ import annotations

from typing import Any

import numpy as np


class EpisodeBuffer:
    """Ring buffer of episodes; step arrays have ``max_len`` rows, step-indexed inputs
    (observations, states, masks, occupancy) ``max_len + 1`` (the state after the last step)."""

    def __init__(self, capacity: int, max_len: int, n_agents: int, obs_dim: int,
                 state_dim: int, n_actions: int) -> None:
        self.capacity, self.max_len = capacity, max_len
        t1 = max_len + 1
        self.data: dict[str, np.ndarray] = {
            "obs": np.zeros((capacity, t1, n_agents, obs_dim), np.float32),
            "state": np.zeros((capacity, t1, state_dim), np.float32),
            "avail": np.zeros((capacity, t1, n_agents, n_actions), bool),
            "active": np.zeros((capacity, t1, n_agents), bool),
            "actions": np.zeros((capacity, max_len, n_agents), np.int64),
            "reward": np.zeros((capacity, max_len), np.float32),
            "terminated": np.zeros((capacity, max_len), np.float32),
            "filled": np.zeros((capacity, max_len), np.float32),
        }
        self.pos, self.size = 0, 0

    def add(self, episode: dict[str, np.ndarray]) -> None:
        """Store one episode: arrays of its own length T (T + 1 for step-indexed inputs)."""
        i = self.pos
        for key, arr in self.data.items():
            arr[i] = 0
            if key == "filled":
                arr[i, : len(episode["reward"])] = 1.0
            else:
                arr[i, : len(episode[key])] = episode[key]
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.choice(self.size, size=batch_size, replace=self.size < batch_size)
        longest = int(self.data["filled"][idx].sum(axis=1).max())  # trim the common padding
        out = {}
        for key, arr in self.data.items():
            steps = longest + 1 if arr.shape[1] == self.max_len + 1 else longest
            out[key] = arr[idx, :steps]
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"pos": self.pos, "size": self.size, **{k: v[: self.size] for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size, self.pos = int(state["size"]), int(state["pos"])
        for key, arr in self.data.items():
            arr[: self.size] = state[key]
