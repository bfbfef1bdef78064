"""MAPPO and IPPO: sb3-contrib MaskablePPO, one policy shared by all seats, the team reward.

IPPO's critic is decentralised (it sees the seat's own observation), as in MaskablePPO;
MAPPO's also reads the global state (``central_critic.py``). Samples from empty seats (one
legal action, so no policy gradient) are dropped from the update entirely: they would
otherwise dilute the advantage normalisation, the entropy bonus and the value loss by the
share of empty seats. Acting goes through the policy's NumPy mirror (``common.numpy_actor``)
and, where the VecEnv allows it, group by group (``sb3_diffrew.vec.pipelining``).
"""

from __future__ import annotations

from collections.abc import Generator
from functools import partial
from typing import Any

import numpy as np
import torch as th
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer, MaskableRolloutBufferSamples
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from ..common.masks import active_rows
from ..common.numpy_actor import MASKED_LOGIT, NumpyActorCritic, numpy_actor
from ..vec.pipelining import GroupStepper
from .registry import RMSPROP, AlgoEntry, register


class ActiveSeatRolloutBuffer(MaskableRolloutBuffer):
    """MaskableRolloutBuffer whose minibatches hold only occupied-seat samples."""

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

    _numpy_nets: NumpyActorCritic | None = None  # rollout_step's mirror (refresh_numpy_nets)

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

    def rollout_step(self, obs: np.ndarray, action_masks: np.ndarray,
                     uniforms: np.ndarray | None = None) -> tuple[np.ndarray, th.Tensor, th.Tensor]:
        """``forward`` for collecting rollouts: (actions, values, log-probabilities), through
        the NumPy mirror of the policy where there is one (``common.numpy_actor``; 63 us
        against 154 for ``forward``, step_costs.py), refreshed per rollout. ``uniforms`` (one
        per row in [0, 1)) are drawn by the caller when it acts for part of a step."""
        if self._numpy_nets is None:
            with th.no_grad():
                actions, values, log_p = self(th.as_tensor(obs), action_masks=action_masks)
            return actions.numpy(), values, log_p
        actions, values, log_p = self._numpy_nets(obs, action_masks, uniforms)
        return actions, th.from_numpy(values), th.from_numpy(log_p)

    @property
    def draws_in_numpy(self) -> bool:
        """Whether ``rollout_step`` runs in NumPy (and takes ``uniforms``)."""
        return self._numpy_nets is not None

    def refresh_numpy_nets(self) -> None:
        """A NumPy mirror of the current parameters for ``rollout_step`` (None: ``forward``)."""
        self._numpy_nets = numpy_actor(self)  # type: ignore[assignment]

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
    """MaskablePPO trained on occupied-seat samples only (see the module docstring).

    Its rollout loop is sb3-contrib 2.9's ``collect_rollouts`` with two changes of order,
    neither of which changes the buffer, the callbacks or the learning (both tested bit for
    bit):

    - a step is stored (buffer, callbacks, the time-limit bootstrap) while the env copies
      step the next one, instead of before sending them its actions;
    - pipelined (``pipeline_rollouts``, where the VecEnv can step part of its copies): the
      policy acts for one group of copies as soon as that group is back and sends it its
      actions while the other group still steps; the draws are taken for all seats at once,
      so they are the step-by-step loop's. Neither the learner nor the workers then wait
      for the slowest copy before the next decision.
    """

    policy_aliases = {**MaskablePPO.policy_aliases, "MlpPolicy": SeatPolicy}
    file_algo = "mappo"  # model files of both PPO variants (the critic's input size tells them apart)
    policy: SeatPolicy

    def __init__(self, *args, pipeline_rollouts: bool = True, ent_coef_decay_episodes: int = 0,
                 lr_decay_episodes: int = 0, episode_seat_steps: int | None = None, **kwargs) -> None:
        """``pipeline_rollouts``: act for one group of env copies while the other steps
        (``_pipelined_steps``; the same rollouts, faster) where the VecEnv allows it.
        ``ent_coef_decay_episodes``: 0 keeps ``ent_coef`` constant (SB3); N > 0 lowers it
        linearly to 0 over the first N finished episodes (of all copies: ``num_timesteps`` over
        ``episode_seat_steps``, the seat-steps of one copy's episode), so the policy the greedy
        evaluation reads is the one training sharpened (beyond the paper, which is silent).
        ``lr_decay_episodes``: the same for the learning rate (0: constant, the paper's)."""
        if (ent_coef_decay_episodes or lr_decay_episodes) and not episode_seat_steps:
            raise ValueError("ent_coef_decay_episodes and lr_decay_episodes need episode_seat_steps")
        kwargs.setdefault("rollout_buffer_class", ActiveSeatRolloutBuffer)
        self.pipeline_rollouts = pipeline_rollouts
        self.ent_coef_decay_episodes, self.episode_seat_steps = ent_coef_decay_episodes, episode_seat_steps
        self.lr_decay_episodes = lr_decay_episodes
        super().__init__(*args, **kwargs)
        self.ent_coef_start = float(self.ent_coef)

    def _left(self, decay_episodes: int) -> float:
        """The share of a linear decay over ``decay_episodes`` finished episodes still left."""
        return max(0.0, 1.0 - (self.num_timesteps // self.episode_seat_steps) / decay_episodes)  # type: ignore[operator]

    def _update_learning_rate(self, optimizers) -> None:
        if self.lr_decay_episodes:  # by episodes, not SB3's progress (which a resume rescales)
            lr = float(self.learning_rate) * self._left(self.lr_decay_episodes)  # type: ignore[arg-type]
            self.lr_schedule = lambda _progress: lr
        super()._update_learning_rate(optimizers)

    def train(self) -> None:
        if self.ent_coef_decay_episodes:
            self.ent_coef = self.ent_coef_start * self._left(self.ent_coef_decay_episodes)
            self.logger.record("train/ent_coef", self.ent_coef)
        super().train()
        self.logger.record("train/occupied_sample_share", self.rollout_buffer.active_share)

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer,
                         n_rollout_steps: int, use_masking: bool = True) -> bool:
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        self.policy.refresh_numpy_nets()
        rollout_buffer.reset()
        callback.on_rollout_start()
        stepper = GroupStepper.of(env) if self.pipeline_rollouts else None
        steps = (self._pipelined_steps(env, stepper, n_rollout_steps, use_masking) if stepper
                 else self._steps(env, n_rollout_steps, use_masking))
        for step, in_flight in steps:
            if not self._store_step(callback, rollout_buffer, *step):
                if in_flight:
                    env.step_wait()  # the step in flight is dropped, as if never taken
                return False
        with th.no_grad():  # the last observation's value; no action is taken from it
            values = self.policy.predict_values(obs_as_tensor(self._last_obs, self.device))
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=self._last_episode_starts)  # type: ignore[arg-type]
        callback.on_rollout_end()
        return True

    def _steps(self, env: VecEnv, n_steps: int, use_masking: bool):
        """The rollout's steps, each yielded (to be stored) while the next one is in flight."""
        pending = None
        for _ in range(n_steps):
            masks = get_action_masks(env) if use_masking else self._all_legal(env.num_envs)
            actions, values, log_probs = self.policy.rollout_step(self._last_obs, masks)  # type: ignore[arg-type]
            env.step_async(actions)
            if pending is not None:
                yield pending, True
            new_obs, rewards, dones, infos = env.step_wait()
            pending = (self._last_obs, self._last_episode_starts, actions, values, log_probs, masks,
                       new_obs, rewards, dones, infos)
            self._last_obs, self._last_episode_starts = new_obs, dones  # type: ignore[assignment]
        if pending is not None:
            yield pending, False

    def _pipelined_steps(self, env: VecEnv, stepper: GroupStepper, n_steps: int, use_masking: bool):
        """``_steps`` with the copies in groups (``sb3_diffrew.vec.pipelining``): the policy acts
        for a group as soon as its copies are back. The same decisions, draws and buffer as
        ``_steps`` (tested)."""
        decision = None  # the step in flight: (obs, episode_starts, actions, values, log_probs, masks)
        for t in range(n_steps):
            acted = self._act_by_group(stepper, first=t == 0, use_masking=use_masking)
            if decision is not None:  # every copy of the last step is in: through the wrappers
                new_obs, rewards, dones, infos = env.step_wait()
                yield (*decision, new_obs, rewards, dones, infos), True
                self._last_obs, self._last_episode_starts = new_obs, dones  # type: ignore[assignment]
            decision = (self._last_obs, self._last_episode_starts, *acted)
        new_obs, rewards, dones, infos = env.step_wait()
        self._last_obs, self._last_episode_starts = new_obs, dones  # type: ignore[assignment]
        yield (*decision, new_obs, rewards, dones, infos), False  # type: ignore[misc]

    def _act_by_group(self, stepper: GroupStepper, first: bool, use_masking: bool):
        """One decision for every seat, group by group. The uniforms of the draw are taken for
        all seats at once, in seat order, so they are the ones ``rollout_step`` would draw for
        the whole step."""
        n = stepper.num_envs
        uniforms = th.rand(n, 1, dtype=th.float64).numpy() if self.policy.draws_in_numpy else None
        actions, values = np.empty(n, dtype=np.int64), np.empty((n, 1), dtype=np.float32)
        log_probs = np.empty(n, dtype=np.float32)
        masks = np.empty((n, int(self.action_space.n)), dtype=np.bool_)

        def act(rows: np.ndarray, obs: np.ndarray, mask: np.ndarray) -> np.ndarray:
            if not use_masking:
                mask = self._all_legal(len(rows))
            a, v, log_p = self.policy.rollout_step(obs, mask, None if uniforms is None else uniforms[rows])
            actions[rows], values[rows], log_probs[rows], masks[rows] = a, v.numpy(), log_p.numpy(), mask
            return a

        stepper.decide(act, self._last_obs if first else None)  # type: ignore[arg-type]
        return actions, th.from_numpy(values), th.from_numpy(log_probs), masks

    def _all_legal(self, n: int) -> np.ndarray:
        return np.ones((n, int(self.action_space.n)), dtype=bool)

    def _store_step(self, callback, rollout_buffer, obs, episode_starts, actions, values, log_probs,
                    action_masks, new_obs, rewards, dones, infos) -> bool:
        """sb3-contrib's per-step bookkeeping: callbacks, the time-limit bootstrap, the buffer."""
        self.num_timesteps += len(actions)  # env.num_envs
        callback.update_locals({"infos": infos, "dones": dones, "rewards": rewards,
                                "new_obs": new_obs, "actions": actions, "values": values,
                                "log_probs": log_probs})
        if not callback.on_step():
            return False
        self._update_info_buffer(infos, dones)
        # A seat truncated by the time limit: bootstrap with its terminal observation's value
        # (SB3 issue #633), all such seats in one forward pass.
        cut = [i for i in np.flatnonzero(dones) if infos[i].get("TimeLimit.truncated", False)
               and infos[i].get("terminal_observation") is not None]
        if cut:
            terminal = np.stack([infos[i]["terminal_observation"] for i in cut])
            with th.no_grad():
                terminal_values = self.policy.predict_values(obs_as_tensor(terminal, self.device))
            rewards = rewards.copy()
            rewards[cut] += self.gamma * terminal_values.cpu().numpy().ravel()
        rollout_buffer.add(obs, actions.reshape(-1, 1), rewards, episode_starts, values, log_probs,
                           action_masks=action_masks)
        return True


# --- registry entries: mappo (central critic) and ippo (decentralised), one class ---

PPO_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,   # Table 2 (RMSprop)
    "gamma": 0.98,           # Table 2
    # episodes (of all copies together) per update: the rollout is this many episodes'
    # env steps whatever the number of copies (Table 2's "batch size 32 (episodic)" is
    # QMIX's; for PPO, 4 episodes per update measured best: docs/profiles.md)
    "episodes_per_update": 4,
    "batch_size": 256,       # occupied-seat samples per minibatch
    "n_epochs": 5,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.01,
    "ent_coef_decay_episodes": 0,  # 0: constant; N: linearly to 0 over N episodes (beyond the paper)
    "lr_decay_episodes": 0,        # the same for the learning rate (beyond the paper)
    "vf_coef": 0.5,
    "max_grad_norm": 10.0,
    "net_arch": [64, 64],
    # rewards / running std of the return (paper silent; PPO takes off with it within
    # its budget, not without: docs/learning.md); False gives the raw rewards
    "normalize_reward": True,
}
PPO_RANGES = {
    "gae_lambda": (0.0, 1.0, True), "clip_range": (0.0, 10.0, False), "ent_coef": (0.0, 10.0, True),
    "vf_coef": (0.0, 10.0, True), "episodes_per_update": (1, 1000, True), "n_epochs": (1, 1e6, True),
    "ent_coef_decay_episodes": (0, 1e9, True), "lr_decay_episodes": (0, 1e9, True),
}
PPO_RETIRED = {"central_critic": "central_critic is chosen by the algorithm's name: --algo mappo "
                              "(centralised critic) or --algo ippo (decentralised)"}
PPO_SOURCES = {
    "learning_rate": "paper", "gamma": "paper", "episodes_per_update": "measured", "batch_size": "measured",
    "n_epochs": "library", "gae_lambda": "library", "clip_range": "library", "ent_coef": "library",
    "ent_coef_decay_episodes": "beyond", "lr_decay_episodes": "beyond", "vf_coef": "library",
    "max_grad_norm": "ours", "net_arch": "library", "normalize_reward": "measured",
}


def ppo_schedule(hp: dict[str, Any], episode_steps: int, n_envs: int) -> dict[str, Any]:
    env_steps = int(hp["episodes_per_update"]) * episode_steps
    if env_steps % n_envs:
        raise ValueError(f"episodes_per_update={hp['episodes_per_update']} ({env_steps} env steps) "
                         f"cannot be split over {n_envs} env copies: pick --n-envs dividing {env_steps}")
    return {"episodes_per_update": int(hp["episodes_per_update"]), "env_steps_per_update": env_steps,
            "epochs_per_update": int(hp["n_epochs"]), "minibatch_seat_samples": int(hp["batch_size"]),
            "entropy": (f"{hp['ent_coef']:g} -> 0 over {hp['ent_coef_decay_episodes']} episodes"
                        if hp["ent_coef_decay_episodes"] else f"{hp['ent_coef']:g} constant"),
            "learning_rate": (f"{hp['learning_rate']:g} -> 0 over {hp['lr_decay_episodes']} episodes"
                              if hp["lr_decay_episodes"] else f"{hp['learning_rate']:g} constant"),
            "rollout_steps_per_copy": env_steps // n_envs}


def build_ppo(venv, hp: dict[str, Any], schedule: dict[str, Any], episode_steps: int, n_seats: int,
              seed: int, device: str, central_critic: bool = False) -> MAPPO:
    policy: Any = "MlpPolicy"
    policy_kwargs = {"net_arch": list(hp["net_arch"]), **RMSPROP}
    if central_critic:
        from .central_critic import CentralCriticPolicy

        policy, policy_kwargs["actor_dim"] = CentralCriticPolicy, venv.actor_dim
    return MAPPO(
        policy, venv, learning_rate=hp["learning_rate"], gamma=hp["gamma"],
        n_steps=schedule["rollout_steps_per_copy"], batch_size=hp["batch_size"],
        n_epochs=hp["n_epochs"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_range"],
        ent_coef=hp["ent_coef"], vf_coef=hp["vf_coef"], max_grad_norm=hp["max_grad_norm"],
        ent_coef_decay_episodes=hp["ent_coef_decay_episodes"], lr_decay_episodes=hp["lr_decay_episodes"],
        episode_seat_steps=episode_steps * n_seats,
        policy_kwargs=policy_kwargs, seed=seed, device=device, verbose=0)


def _ppo_entry(name: str, central_critic: bool, **fields: Any) -> AlgoEntry:
    return AlgoEntry(
        name=name, family="mappo", model_class=lambda: MAPPO, defaults=lambda: dict(PPO_DEFAULTS),
        schedule=ppo_schedule, build=partial(build_ppo, central_critic=central_critic),
        reads_state=central_critic, observation_extra="state" if central_critic else None,
        ranges=PPO_RANGES, sources=PPO_SOURCES, retired=PPO_RETIRED, **fields)


register(_ppo_entry("mappo", True, stock_export="maskable_ppo_actor", paper_table=5,
                    doc="MAPPO (Yu et al.): a shared actor and a centralised critic that also reads "
                        "the global state"))
register(_ppo_entry("ippo", False, stock_export="maskable_ppo", beside_paper="mappo",
                    doc="IPPO: MAPPO with a decentralised critic (each seat's own observation)"))
