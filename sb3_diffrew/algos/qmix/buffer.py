"""Episode replay for QMIX: whole episodes (chunks of continuing traffic), padded to a
fixed length, with ``filled`` (step exists) and ``terminated`` (team end, no bootstrap)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...common.layout import SeatLayout
from ...common.masks import active_rows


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

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """``batch_size`` episodes (numpy's global generator, seeded by SB3's ``set_random_seed``)."""
        idx = np.random.choice(self.size, size=batch_size, replace=self.size < batch_size)
        longest = int(self.data["filled"][idx].sum(axis=1).max())  # trim the common padding
        out = {}
        for key, arr in self.data.items():
            steps = longest + 1 if arr.shape[1] == self.max_len + 1 else longest
            out[key] = arr[idx, :steps]
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"pos": self.pos, "size": self.size, **{k: v[: self.size] for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        for key, arr in self.data.items():
            if state[key].shape != (size, *arr.shape[1:]):
                raise ValueError(f"{key} has shape {state[key].shape}, the buffer "
                                 f"{(size, *arr.shape[1:])}")
        self.size, self.pos = size, int(state["pos"])
        for key, arr in self.data.items():
            arr[: self.size] = state[key]


class EpisodeRecorder:
    """Each env copy's running episode, step by step, in the arrays ``EpisodeBuffer.add`` takes.

    The team reward of a step is the first occupied seat's (every seat gets the team's under
    parameter sharing); the episode ends where the VecEnv's ``episode_ends()`` says so and
    bootstraps unless every seat truly terminated."""

    KEYS = ("obs", "state", "avail", "active", "actions", "reward")

    def __init__(self, n_copies: int, n_seats: int) -> None:
        self.layout = SeatLayout(n_copies, n_seats)
        self.episodes: list[dict[str, list]] = []

    def start_all(self, obs: np.ndarray, states: np.ndarray, masks: np.ndarray) -> None:
        self.episodes = [self._start(obs, states, masks, c) for c in range(self.layout.n_copies)]

    def _start(self, obs, states, masks, c: int) -> dict[str, list]:
        episode: dict[str, list] = {key: [] for key in self.KEYS}
        self._append_inputs(episode, obs, states, masks, c)
        return episode

    def _append_inputs(self, episode, obs, states, masks, c: int) -> None:
        rows = self.layout.rows(c)
        avail = np.asarray(masks[rows], bool)
        episode["obs"].append(np.asarray(obs[rows], np.float32))
        episode["state"].append(states[c])
        episode["avail"].append(avail)
        episode["active"].append(active_rows(avail))

    def record(self, actions, rewards, new_obs, new_states, new_masks, infos,
               episode_ends: np.ndarray) -> list[tuple[int, dict[str, np.ndarray]]]:
        """Add one vector step; returns (copy, episode arrays) for each copy whose episode ended
        (``episode_ends``: per copy, from the VecEnv)."""
        ended = []
        for c, episode in enumerate(self.episodes):
            rows = self.layout.rows(c)
            active = episode["active"][-1]  # the seats that held a vehicle at this decision
            episode["actions"].append(actions[rows])
            episode["reward"].append(float(rewards[rows][active][0]) if active.any() else 0.0)
            self._append_inputs(episode, new_obs, new_states, new_masks, c)
            if not episode_ends[c]:
                continue
            truncated = any(info.get("TimeLimit.truncated", False) for info in infos[rows])
            steps = len(episode["reward"])
            episode["terminated"] = [0.0] * (steps - 1) + [0.0 if truncated else 1.0]
            ended.append((c, {key: np.asarray(v) for key, v in episode.items()}))
            self.episodes[c] = self._start(new_obs, new_states, new_masks, c)
        return ended
