"""MADQN-like training: SB3 DQN with one Q-network shared by all seats.

The legal actions travel with the observation: :class:`MaskInObservation` appends each seat's
action mask to its observation (learner side, like the central critic's state), so SB3's own
replay buffer stores next-state masks with the next observations and SB3's own ``DQN.train``
computes the masked TD target, because the Q-network puts illegal actions at -inf
(:class:`MaskedQNetwork`; its MLP reads the observation without the mask). What stays ours:
- epsilon-greedy per seat over legal actions (SB3 explores the whole vector at once, over all
  actions): ``predict`` and the warm-up's random actions;
- only occupied-seat transitions enter the replay buffer (empty seats never do).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork

from ..common.masks import active_rows, random_legal_actions
from ..common.numpy_actor import numpy_actor
from ..vec.stack import masks_in
from .registry import RMSPROP, AlgoEntry, exploration_text, register


class ObservationPart(BaseFeaturesExtractor):
    """The observation without the action mask appended to it."""

    def __init__(self, observation_space: spaces.Box, n_features: int) -> None:
        super().__init__(observation_space, n_features)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return observations[:, : self.features_dim]


class MaskedQNetwork(QNetwork):
    """SB3's Q-network on the observation part, with illegal actions at -inf."""

    def forward(self, obs: th.Tensor) -> th.Tensor:
        q = super().forward(obs)
        return q.masked_fill(obs[:, -q.shape[1]:] < 0.5, -th.inf)


class MaskedDQNPolicy(DQNPolicy):
    """DQNPolicy whose online and target networks are :class:`MaskedQNetwork`; its greedy
    actions for acting come from a NumPy pass of the online network (``common.numpy_actor``)."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Discrete, *args,
                 **kwargs) -> None:
        kwargs["features_extractor_class"] = ObservationPart
        kwargs["features_extractor_kwargs"] = {
            "n_features": observation_space.shape[0] - int(action_space.n)}
        super().__init__(observation_space, action_space, *args, **kwargs)

    def greedy_actions(self, observation: np.ndarray) -> np.ndarray:
        """The legal action of highest Q of each row (the same as ``predict(obs, True)``),
        through the network's NumPy mirror where there is one (``common.numpy_actor``)."""
        mirror = numpy_actor(self)
        if mirror is None:
            return np.asarray(self.predict(observation, deterministic=True)[0])
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, self.observation_space.shape[0])  # type: ignore[index]
        return mirror.greedy(obs, masks_in(obs, int(self.action_space.n)))

    def make_q_net(self) -> MaskedQNetwork:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return MaskedQNetwork(**net_args).to(self.device)


class ActiveSeatReplayBuffer(ReplayBuffer):
    """A flat replay buffer (one row per transition, whatever the number of seats) that keeps
    only the transitions of seats that held a vehicle (more than one legal action)."""

    def __init__(self, buffer_size: int, observation_space, action_space, device="auto",
                 n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True) -> None:
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=1,
                         optimize_memory_usage=False,
                         handle_timeout_termination=handle_timeout_termination)
        self.n_actions = int(action_space.n)

    def add(self, obs, next_obs, action, reward, done, infos: list[dict[str, Any]]) -> None:
        """SB3's ``add`` of each occupied seat's transition, in seat order, in one write."""
        rows = np.flatnonzero(active_rows(masks_in(obs, self.n_actions)))
        if len(rows) > self.buffer_size:  # more seats than the buffer holds: the last ones
            rows = rows[-self.buffer_size:]
        at = (self.pos + np.arange(len(rows))) % self.buffer_size
        self.observations[at, 0] = obs[rows]
        self.next_observations[at, 0] = next_obs[rows]
        self.actions[at, 0] = np.asarray(action).reshape(len(obs), self.action_dim)[rows]
        self.rewards[at, 0] = np.asarray(reward)[rows]
        self.dones[at, 0] = np.asarray(done)[rows]
        if self.handle_timeout_termination:
            self.timeouts[at, 0] = [infos[i].get("TimeLimit.truncated", False) for i in rows]
        self.full = self.full or self.pos + len(rows) >= self.buffer_size
        self.pos = (self.pos + len(rows)) % self.buffer_size

    ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"pos": np.array(self.pos), "full": np.array(self.full),
                **{name: getattr(self, name) for name in self.ARRAYS}}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for name in self.ARRAYS:
            if state[name].shape != getattr(self, name).shape:
                raise ValueError(f"{name} has shape {state[name].shape}, the buffer "
                                 f"{getattr(self, name).shape}")
        for name in self.ARRAYS:
            setattr(self, name, np.array(state[name]))
        self.pos, self.full = int(state["pos"]), bool(state["full"])


class MADQN(DQN):
    """DQN with per-seat masked epsilon-greedy, masked TD targets, occupied-seat replay; the
    env must be wrapped in :class:`MaskInObservation`."""

    policy_aliases = {**DQN.policy_aliases, "MlpPolicy": MaskedDQNPolicy}
    file_algo = "madqn"
    policy: MaskedDQNPolicy

    def __init__(self, *args, epsilon_schedule: str = "linear", epsilon_decay: float = 0.998,
                 episode_seat_steps: int | None = None, **kwargs) -> None:
        """``epsilon_schedule``: ``linear`` (SB3's, over ``exploration_fraction`` of the budget)
        or ``episodic``: epsilon = max(final, initial * ``epsilon_decay`` ** k) after k finished
        episodes (Table 2's "0.998, episodic"), k counted as ``num_timesteps`` over
        ``episode_seat_steps`` (seat-steps of one copy's episode), the same for any number of
        copies."""
        if epsilon_schedule not in ("linear", "episodic"):
            raise ValueError(f"epsilon_schedule={epsilon_schedule!r} is unknown: allowed are "
                             "'linear', 'episodic'")
        if epsilon_schedule == "episodic" and not episode_seat_steps:
            raise ValueError("epsilon_schedule='episodic' needs episode_seat_steps")
        self.epsilon_schedule, self.epsilon_decay = epsilon_schedule, epsilon_decay
        self.episode_seat_steps = episode_seat_steps
        kwargs.setdefault("replay_buffer_class", ActiveSeatReplayBuffer)
        super().__init__(*args, **kwargs)

    def _on_step(self) -> None:
        super()._on_step()
        if self.epsilon_schedule == "episodic":
            episodes = self.num_timesteps // self.episode_seat_steps  # type: ignore[operator]
            self.exploration_rate = max(self.exploration_final_eps,
                                        self.exploration_initial_eps * self.epsilon_decay ** episodes)
            self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False,
                action_masks: np.ndarray | None = None):
        """Greedy legal actions, or epsilon-greedy per seat; the masks are in the observation
        (``action_masks`` is accepted for a common interface and not needed)."""
        if deterministic:
            return self.policy.predict(observation, state, episode_start, deterministic=True)
        masks = masks_in(observation, int(self.action_space.n)).reshape(-1, int(self.action_space.n))
        actions = self.policy.greedy_actions(observation)
        explore = np.random.random(len(actions)) < self.exploration_rate
        actions[explore] = random_legal_actions(masks[explore])
        return actions.reshape(np.shape(observation)[:-1]), state

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        if self.num_timesteps >= learning_starts:
            action, _ = self.predict(self._last_obs, deterministic=False)
            return action, action
        action = random_legal_actions(masks_in(self._last_obs, int(self.action_space.n)))  # type: ignore[arg-type]  # warm-up
        return action, action

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self.replay_buffer.size() > 0:  # none before a CAV decided (sparse traffic, 0 % CAVs)
            super().train(gradient_steps, batch_size)
            self.logger.record("train/replay_size", self.replay_buffer.size())


# --- registry entry ---

# Table 2: "Exploration Rate Decay 0.998 (linear, episodic)", read as epsilon_k =
# max(final, initial * 0.998^k) after k finished episodes (docs/profiles.md).
EPISODIC_DECAY = 0.998

MADQN_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,        # Table 2 (RMSprop)
    "gamma": 0.98,                # Table 2
    "buffer_size": 100_000,       # Table 2
    "batch_size": 32,             # Table 2
    "target_update_episodes": 10.0,  # Table 2
    "learning_starts_episodes": 2.0,
    "train_freq_env_steps": 8,    # env steps (of all copies together) per update
    "gradient_steps": 1,
    "epsilon_schedule": "episodic",  # or "linear" over exploration_fraction of the budget
    "epsilon_decay": EPISODIC_DECAY,  # per finished episode (episodic)
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.05,
    "exploration_fraction": 0.5,  # linear: decay over this share of the budget
    "max_grad_norm": 10.0,
    "net_arch": [64, 64],
    # rewards / running std of the return, as PPO's (beyond the paper; False: the raw rewards)
    "normalize_reward": False,
}
MADQN_SOURCES = {
    "learning_rate": "paper", "gamma": "paper", "buffer_size": "paper", "batch_size": "paper",
    "target_update_episodes": "paper", "learning_starts_episodes": "ours", "train_freq_env_steps": "ours",
    "gradient_steps": "library", "epsilon_schedule": "paper", "epsilon_decay": "paper",
    "exploration_initial_eps": "library", "exploration_final_eps": "library",
    "exploration_fraction": "beyond", "max_grad_norm": "library", "net_arch": "library",
    "normalize_reward": "beyond",
}


def madqn_schedule(hp: dict[str, Any], episode_steps: int, n_envs: int) -> dict[str, Any]:
    every = int(hp["train_freq_env_steps"])
    if every % n_envs:
        raise ValueError(f"train_freq_env_steps={every} cannot be split over {n_envs} env copies: "
                         f"pick --n-envs dividing {every}, or another train_freq_env_steps")
    return {"env_steps_per_update": every, "gradient_steps_per_update": int(hp["gradient_steps"]),
            "batch_transitions": int(hp["batch_size"]),
            "target_update_episodes": float(hp["target_update_episodes"]),
            "learning_starts_episodes": float(hp["learning_starts_episodes"]),
            "exploration": exploration_text(hp["epsilon_schedule"], hp["exploration_initial_eps"],
                                            hp["exploration_final_eps"], hp["epsilon_decay"],
                                            f"{hp['exploration_fraction']} of the budget"),
            "train_freq_vector_steps": every // n_envs}


def build_madqn(venv, hp: dict[str, Any], schedule: dict[str, Any], episode_steps: int, n_seats: int,
                seed: int, device: str) -> MADQN:
    steps_per_episode = episode_steps * n_seats  # seat-steps of one copy's episode
    return MADQN(
        "MlpPolicy", venv, learning_rate=hp["learning_rate"], gamma=hp["gamma"],
        buffer_size=hp["buffer_size"], batch_size=hp["batch_size"],
        # SB3 divides target_update_interval by n_envs (K x copies): this is per episode.
        target_update_interval=int(hp["target_update_episodes"] * steps_per_episode),
        learning_starts=int(hp["learning_starts_episodes"] * steps_per_episode),
        train_freq=schedule["train_freq_vector_steps"], gradient_steps=hp["gradient_steps"],
        exploration_initial_eps=hp["exploration_initial_eps"],
        exploration_final_eps=hp["exploration_final_eps"],
        exploration_fraction=hp["exploration_fraction"],
        epsilon_schedule=hp["epsilon_schedule"], epsilon_decay=hp["epsilon_decay"],
        episode_seat_steps=steps_per_episode, max_grad_norm=hp["max_grad_norm"],
        policy_kwargs={"net_arch": list(hp["net_arch"]), **RMSPROP},
        seed=seed, device=device, verbose=0)


def madqn_replay_bytes(hp: dict[str, Any], obs_dim: int, state_dim: int, n_seats: int, decisions: int,
                       n_act: int = 9) -> int:
    """SB3's buffer of transitions: observation with its mask, next one, action, reward, done,
    timeout."""
    return int(hp["buffer_size"]) * (2 * 4 * (obs_dim + n_act) + 8 + 3 * 4)


register(AlgoEntry(
    name="madqn", family="madqn", model_class=lambda: MADQN, defaults=lambda: dict(MADQN_DEFAULTS),
    schedule=madqn_schedule, build=build_madqn, reads_state=False, observation_extra="mask",
    ranges={"train_freq_env_steps": (1, 1e9, True), "gradient_steps": (1, 1e9, True),
            "exploration_initial_eps": (0.0, 1.0, True), "exploration_final_eps": (0.0, 1.0, True),
            "exploration_fraction": (0.0, 1.0, False)},
    choices={"epsilon_schedule": ("episodic", "linear")}, sources=MADQN_SOURCES,
    replay_in_checkpoints=True, replay_bytes=madqn_replay_bytes, stock_export="dqn", paper_table=4,
    doc="MADQN: DQN with one Q-network shared by all seats"))
