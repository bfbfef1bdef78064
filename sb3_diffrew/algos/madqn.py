"""MADQN-like training: SB3 DQN with one Q-network shared by all slots.

Narrow changes to SB3 2.9's DQN, for multi-agent slots with action masks:
- epsilon-greedy per slot (SB3 explores the whole vector at once) over LEGAL actions, and the
  greedy action the arg-max over legal actions;
- the TD target's max runs over the next state's legal actions (stored in the buffer);
- only occupied-slot transitions enter the replay buffer (empty slots never do).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
import torch.nn.functional as F
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer

from .mappo import active_rows


class MaskedReplaySamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    next_action_masks: th.Tensor
    discounts: th.Tensor | None = None


class ActiveSlotReplayBuffer(ReplayBuffer):
    """A flat replay buffer of occupied-slot transitions with next-state action masks."""

    def __init__(self, buffer_size: int, observation_space, action_space, device="auto",
                 n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True) -> None:
        # Rows are single transitions, whatever the number of vector sub-envs.
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=1,
                         optimize_memory_usage=False,
                         handle_timeout_termination=handle_timeout_termination)
        self.next_action_masks = np.ones((self.buffer_size, 1, int(action_space.n)), dtype=bool)

    def add_rows(self, obs, next_obs, actions, rewards, dones, timeouts, next_masks) -> None:
        for i in range(len(obs)):
            p = self.pos
            self.observations[p, 0] = obs[i]
            self.next_observations[p, 0] = next_obs[i]
            self.actions[p, 0] = actions[i]
            self.rewards[p, 0] = rewards[i]
            self.dones[p, 0] = dones[i]
            self.timeouts[p, 0] = timeouts[i]
            self.next_action_masks[p, 0] = next_masks[i]
            self.pos += 1
            if self.pos == self.buffer_size:
                self.full, self.pos = True, 0

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> MaskedReplaySamples:
        env_inds = np.zeros(len(batch_inds), dtype=np.int64)
        data = (
            self.observations[batch_inds, env_inds],
            self.actions[batch_inds, env_inds],
            self.next_observations[batch_inds, env_inds],
            (self.dones[batch_inds, env_inds] * (1 - self.timeouts[batch_inds, env_inds])).reshape(-1, 1),
            self.rewards[batch_inds, env_inds].reshape(-1, 1),
        )
        tensors = tuple(map(self.to_torch, data))
        masks = th.as_tensor(self.next_action_masks[batch_inds, env_inds], device=self.device)
        return MaskedReplaySamples(*tensors, next_action_masks=masks)


class MADQN(DQN):
    """DQN with per-slot masked epsilon-greedy, masked TD targets, occupied-slot replay."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("replay_buffer_class", ActiveSlotReplayBuffer)
        super().__init__(*args, **kwargs)
        self._decision_masks: np.ndarray | None = None
        self.stored_transitions = 0

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False,
                action_masks: np.ndarray | None = None):
        obs = np.asarray(observation)
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        with th.no_grad():
            q = self.q_net(th.as_tensor(obs, device=self.device).float()).cpu().numpy()
        if action_masks is not None:
            masks = np.asarray(action_masks, dtype=bool).reshape(q.shape)
            q = np.where(masks, q, -np.inf)
        else:
            masks = np.ones_like(q, dtype=bool)
        actions = q.argmax(axis=1)
        if not deterministic:
            explore = np.random.rand(len(actions)) < self.exploration_rate
            for i in np.flatnonzero(explore):
                actions[i] = np.random.choice(np.flatnonzero(masks[i]))
        return (actions[0] if single else actions), state

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        masks = get_action_masks(self.env)
        self._decision_masks = masks
        if self.num_timesteps < learning_starts:
            action = np.array([np.random.choice(np.flatnonzero(m)) for m in masks])
        else:
            action, _ = self.predict(self._last_obs, deterministic=False, action_masks=masks)
        return action, action

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones,
                          infos: list[dict[str, Any]]) -> None:
        rows = np.flatnonzero(active_rows(self._decision_masks))
        next_obs = np.array(new_obs, copy=True)
        for i in rows:
            if dones[i] and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        next_masks = get_action_masks(self.env)[rows]
        timeouts = [infos[i].get("TimeLimit.truncated", False) for i in rows]
        replay_buffer.add_rows(self._last_obs[rows], next_obs[rows], buffer_action[rows],
                               reward[rows], dones[rows], timeouts, next_masks)
        self.stored_transitions += len(rows)
        self._last_obs = new_obs

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self.replay_buffer.size() == 0:  # no CAV decided yet (sparse traffic, 0 % CAVs)
            return
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size)
            with th.no_grad():
                next_q = self.q_net_target(data.next_observations)
                next_q = next_q.masked_fill(~data.next_action_masks, -th.inf).max(dim=1).values
                target = data.rewards + (1 - data.dones) * self.gamma * next_q.reshape(-1, 1)
            current = th.gather(self.q_net(data.observations), dim=1, index=data.actions.long())
            loss = F.smooth_l1_loss(current, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))
        self.logger.record("train/replay_size", self.replay_buffer.size())
