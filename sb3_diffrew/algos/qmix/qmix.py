"""QMIX (Rashid et al. 2018) as an SB3 algorithm over the seat VecEnv.

On SB3's ``BaseAlgorithm``: SB3's logger, seeding, device, callbacks and progress bar. Unlike
the authors' implementation, seats are stable (a seat keeps its vehicle), empty seats are
masked out of the mixer in both the chosen-action and the target paths, and the mixer sees the
real global state (with seat occupancy); their choices are options (``zero_state``,
``mix_empty_seats``, ``local_q_l1``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from ...common.masks import random_legal_actions
from ...common.threads import torch_threads
from ..registry import AlgoEntry, exploration_text, register
from .buffer import EpisodeBuffer, EpisodeRecorder
from .policies import QMIXPolicy, QMIXState


class QMIX(BaseAlgorithm):
    """Value decomposition with a monotonic mixer.

    :param policy: ``"QMIXPolicy"`` or the policy class
    :param env: the seat VecEnv (``sb3_diffrew.vec.vec_env.make_vec_env(..., with_state=True)``);
        it has ``n_seats``, ``state_dim``, ``episode_steps``, ``global_states()`` and
        ``action_masks()``, and ``episode_ends()`` (which copies' episodes ended with the last step)
    :param learning_rate: optimiser step size (Table 2: 3e-4)
    :param gamma: discount factor (Table 2: 0.98)
    :param batch_size: episodes per update (Table 2: 32)
    :param buffer_size: episodes kept in the replay buffer (~1e5 steps, Table 2)
    :param learning_starts_episodes: episodes collected before the first update
    :param target_update_episodes: episodes between hard target updates (Table 2: 10)
    :param epsilon_start: initial exploration rate
    :param epsilon_finish: final exploration rate
    :param epsilon_schedule: ``episodic`` (Table 2's "0.998, episodic": epsilon =
        max(epsilon_finish, epsilon_start * epsilon_decay ** episodes)) or ``linear`` (over
        ``epsilon_anneal_episodes``, the authors' code)
    :param epsilon_decay: the episodic schedule's factor per finished episode (Table 2: 0.998)
    :param epsilon_anneal_episodes: episodes of the linear epsilon schedule
    :param hidden_dim: GRU hidden size of the agent network (64)
    :param mixer_embed_dim: mixer embedding size (32)
    :param hypernet_dim: hypernetwork hidden size (64)
    :param grad_clip: gradient norm clip (10)
    :param optimizer: ``rmsprop`` (paper) or ``adam`` (pymarl2's finding)
    :param rmsprop_alpha: RMSprop smoothing (0.99)
    :param rmsprop_eps: RMSprop epsilon (1e-5)
    :param td_lambda: 0 for one-step targets (paper), e.g. 0.6 for TD(lambda) (pymarl2)
    :param double_q: arg-max over available actions with the live network
    :param seat_id: add a one-hot seat id to the agent input
    :param updates_per_episode: learner updates per finished episode
    :param local_q_l1: weight of the authors' L1 term on a second "local Q" head added to the
        agent's Q-values (their code: 0.1); 0 builds no such head
    :param mixer: ``qmix`` (the paper's: a monotonic hypernetwork mixer conditioned on the
        global state) or ``vdn`` (beyond the paper: Q_tot is the sum of the agents' Q-values)
    :param zero_state: feed the mixer an all-zero state, as the authors' code did (looks like
        a bug: the mixer then ignores the state); off in every profile
    :param mix_empty_seats: let empty seats' Q-values into the mixer, as the authors' code
        did (looks like a bug); off in every profile
    :param normalize_reward: rewards over the running std of the discounted return, as PPO's
        (beyond the paper; off by default): applied by the vector layer (``vec.stack``), below
        the team reward this algorithm records
    :param update_threads: torch intra-op threads during an update, set back after it (the
        env copies wait out QMIX's updates, so a second core is free: 2 threads make updates
        faster on 2 cores, benchmarks/qmix_speed.py); None: the process's setting. A
        resource, not a hyperparameter: ``train.py --update-threads`` sets it per command
    :param dims: the env's sizes (``n_seats``, ``obs_dim``, ``n_actions``, ``state_dim``,
        ``episode_steps``) to build the model without an env, e.g. to test the loss
    :param policy_kwargs: further keyword arguments of the policy
    :param tensorboard_log: SB3's TensorBoard folder when no logger is set
    :param verbose: SB3's verbosity
    :param seed: seed of torch, numpy, random and the env
    :param device: ``cpu``, ``cuda`` or ``auto``
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"QMIXPolicy": QMIXPolicy}
    file_algo: ClassVar[str] = "qmix"
    policy: QMIXPolicy

    def __init__(self, policy: str | type[QMIXPolicy], env, learning_rate: float = 3e-4,
                 gamma: float = 0.98, batch_size: int = 32, buffer_size: int = 550,
                 learning_starts_episodes: int = 32, target_update_episodes: int = 10,
                 epsilon_start: float = 1.0, epsilon_finish: float = 0.05,
                 epsilon_schedule: str = "episodic", epsilon_decay: float = 0.998,
                 epsilon_anneal_episodes: int = 500, hidden_dim: int = 64,
                 mixer_embed_dim: int = 32, hypernet_dim: int = 64, grad_clip: float = 10.0,
                 optimizer: str = "rmsprop", rmsprop_alpha: float = 0.99, rmsprop_eps: float = 1e-5,
                 td_lambda: float = 0.0, double_q: bool = True, seat_id: bool = False,
                 updates_per_episode: int = 1, local_q_l1: float = 0.0, mixer: str = "qmix",
                 zero_state: bool = False,
                 mix_empty_seats: bool = False, normalize_reward: bool = False,
                 update_threads: int | None = None,
                 dims: dict[str, int] | None = None,
                 policy_kwargs: dict[str, Any] | None = None, tensorboard_log: str | None = None,
                 verbose: int = 0, seed: int | None = None, device: th.device | str = "auto",
                 _init_setup_model: bool = True) -> None:
        if mixer not in ("qmix", "vdn"):
            raise ValueError(f"mixer={mixer!r} is unknown: allowed are 'qmix', 'vdn'")
        if optimizer not in ("rmsprop", "adam"):
            raise ValueError(f"optimizer={optimizer!r} is unknown: allowed are 'rmsprop', 'adam'")
        if epsilon_schedule not in ("episodic", "linear"):
            raise ValueError(f"epsilon_schedule={epsilon_schedule!r} is unknown: allowed are "
                             "'episodic', 'linear'")
        if not 0.0 <= td_lambda <= 1.0:
            raise ValueError(f"td_lambda={td_lambda!r} is out of range: allowed is [0, 1]")
        super().__init__(policy, env, learning_rate, policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, device=device,
                         support_multi_env=True, seed=seed, supported_action_spaces=(spaces.Discrete,))
        self.gamma, self.batch_size, self.buffer_size = gamma, batch_size, buffer_size
        self.learning_starts_episodes = learning_starts_episodes
        self.target_update_episodes = target_update_episodes
        self.epsilon_start, self.epsilon_finish = epsilon_start, epsilon_finish
        self.epsilon_anneal_episodes = epsilon_anneal_episodes
        self.epsilon_schedule, self.epsilon_decay = epsilon_schedule, epsilon_decay
        self.hidden_dim, self.mixer_embed_dim, self.hypernet_dim = hidden_dim, mixer_embed_dim, hypernet_dim
        self.grad_clip, self.optimizer = grad_clip, optimizer
        self.rmsprop_alpha, self.rmsprop_eps = rmsprop_alpha, rmsprop_eps
        self.td_lambda, self.double_q, self.seat_id = td_lambda, double_q, seat_id
        self.updates_per_episode, self.local_q_l1 = updates_per_episode, local_q_l1
        self.zero_state, self.mix_empty_seats, self.mixer_kind = zero_state, mix_empty_seats, mixer
        self.normalize_reward = normalize_reward
        if update_threads is not None and (isinstance(update_threads, bool)
                                           or not isinstance(update_threads, int) or update_threads < 1):
            raise ValueError(f"update_threads={update_threads!r} must be an integer >= 1 or None")
        self.update_threads = update_threads
        self.dims = dict(dims) if dims is not None else self._dims_of(env)
        if env is None:
            self.observation_space = spaces.Box(-np.inf, np.inf, (self.dims["obs_dim"],), np.float32)
            self.action_space = spaces.Discrete(self.dims["n_actions"])
        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _dims_of(env) -> dict[str, int]:
        if env is None:
            raise ValueError("QMIX needs an env (or dims) to size its networks")
        return {"n_seats": int(env.n_seats), "obs_dim": int(env.observation_space.shape[0]),
                "n_actions": int(env.action_space.n), "state_dim": int(env.state_dim),
                "episode_steps": int(env.episode_steps)}

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        d = self.dims
        if self.optimizer == "adam":
            optim: dict[str, Any] = {"optimizer_class": th.optim.Adam,
                                     "optimizer_kwargs": {"foreach": True}}
        else:  # foreach: one fused update over all tensors (the same result, less overhead)
            optim = {"optimizer_class": th.optim.RMSprop,
                     "optimizer_kwargs": {"alpha": self.rmsprop_alpha, "eps": self.rmsprop_eps,
                                          "foreach": True}}
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, n_agents=d["n_seats"],
            state_dim=d["state_dim"], hidden_dim=self.hidden_dim, mixer_embed_dim=self.mixer_embed_dim,
            hypernet_dim=self.hypernet_dim, seat_id=self.seat_id, local_head=self.local_q_l1 > 0,
            mixer=self.mixer_kind, **optim, **self.policy_kwargs).to(self.device)
        self.replay_buffer = EpisodeBuffer(self.buffer_size, d["episode_steps"], d["n_seats"],
                                           d["obs_dim"], d["state_dim"], d["n_actions"])

    def set_env(self, env, force_reset: bool = True) -> None:
        dims = self._dims_of(env)
        for key in ("n_seats", "state_dim"):
            if dims[key] != self.dims[key]:
                raise ValueError(f"env has {key}={dims[key]} but the model was built for "
                                 f"{key}={self.dims[key]}")
        super().set_env(env, force_reset)

    @property
    def epsilon(self) -> float:
        if self.epsilon_schedule == "episodic":
            return max(self.epsilon_finish, self.epsilon_start * self.epsilon_decay ** self._episode_num)
        frac = min(1.0, self._episode_num / max(1, self.epsilon_anneal_episodes))
        return self.epsilon_start + frac * (self.epsilon_finish - self.epsilon_start)

    # --- acting -----------------------------------------------------------------------
    def predict(self, observation: np.ndarray, state: QMIXState | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True,
                action_masks: np.ndarray | None = None) -> tuple[np.ndarray, QMIXState]:
        """Legal actions for (copies * K) seats: greedy, or epsilon-greedy per seat."""
        q, hidden, masks, active = self.policy.q_step(observation, state, episode_start, action_masks)
        actions = q.argmax(-1)
        if not deterministic:
            explore = (np.random.random(active.shape) < self.epsilon) & active
            actions[explore] = random_legal_actions(masks[explore])
        return actions.reshape(-1), self.policy.next_state(actions, hidden, active)

    # --- learning ---------------------------------------------------------------------
    def learn(self, total_timesteps: int, callback=None, log_interval: int = 1,
              tb_log_name: str = "QMIX", reset_num_timesteps: bool = True,
              progress_bar: bool = False) -> QMIX:
        """SB3's ``learn``; ``log_interval`` is accepted for SB3's signature (QMIX logs once per
        finished episode)."""
        total_timesteps, callback = self._setup_learn(total_timesteps, callback, reset_num_timesteps,
                                                      tb_log_name, progress_bar)
        callback.on_training_start(locals(), globals())
        env, k = self.env, self.dims["n_seats"]
        recorder = EpisodeRecorder(env.num_envs // k, k)
        masks = env.action_masks()
        recorder.start_all(self._last_obs, env.global_states(), masks)  # type: ignore[arg-type]
        state = None
        while self.num_timesteps < total_timesteps:
            actions, state = self.predict(self._last_obs, state, self._last_episode_starts,  # type: ignore[arg-type]
                                          deterministic=False, action_masks=masks)
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += env.num_envs
            new_masks = env.action_masks()
            ended = recorder.record(actions, rewards, new_obs, env.global_states(), new_masks, infos,
                                    env.episode_ends())
            starts = np.zeros(env.num_envs, dtype=bool)
            for c, episode in ended:
                self._finish_episode(episode)
                starts[c * k:(c + 1) * k] = True
            self._last_obs, self._last_episode_starts, masks = new_obs, starts, new_masks  # type: ignore[assignment]
            callback.update_locals(locals())
            if not callback.on_step():
                break
        callback.on_training_end()
        return self

    def _finish_episode(self, episode: dict[str, np.ndarray]) -> None:
        self.replay_buffer.add(episode)
        self._episode_num += 1
        self.logger.record("rollout/exploration_rate", self.epsilon)
        if self.replay_buffer.size >= max(self.batch_size, self.learning_starts_episodes):
            for _ in range(self.updates_per_episode):
                self.train()
        if self._episode_num % self.target_update_episodes == 0:
            self.policy.update_target()
        self.logger.dump(self.num_timesteps)

    def loss(self, batch: dict[str, th.Tensor]) -> th.Tensor:
        """Masked TD loss of a batch of episodes (mean over filled steps)."""
        policy = self.policy
        active = batch["active"].float()
        # Options reproducing what look like bugs of the authors' code (off by default):
        # padded seats' Q-values inside the mixer, and an all-zero state.
        mixed = th.ones_like(active) if self.mix_empty_seats else active
        state = th.zeros_like(batch["state"]) if self.zero_state else batch["state"]
        hiddens: list = []
        occupied_only = not self.mix_empty_seats  # empty seats' Q-values never count
        q_live = policy.q_sequences(policy.agent, batch, hiddens if self.local_q_l1 > 0 else None,
                                    occupied_only)
        chosen = th.gather(q_live[:, :-1], 3, batch["actions"].unsqueeze(-1)).squeeze(-1)
        q_tot = policy.mixer(chosen * mixed[:, :-1], state[:, :-1])
        with th.no_grad():
            q_next = policy.q_sequences(policy.target_agent, batch, None, occupied_only)[:, 1:]
            avail = batch["avail"][:, 1:]
            if self.double_q:
                best = q_live[:, 1:].detach().masked_fill(~avail, -th.inf).argmax(-1, keepdim=True)
                next_q = th.gather(q_next, 3, best).squeeze(-1)
            else:
                next_q = q_next.masked_fill(~avail, -th.inf).max(-1).values
            next_tot = policy.target_mixer(next_q * mixed[:, 1:], state[:, 1:])
            targets = self._targets(batch["reward"], batch["terminated"], batch["filled"], next_tot)
        filled = batch["filled"]
        td = (q_tot - targets) * filled
        loss = (td**2).sum() / filled.sum().clamp(min=1.0)
        if self.local_q_l1 > 0:  # the authors' L1 pull of the local-Q head towards zero
            local = policy.agent.local(th.stack(hiddens[:-1], dim=1)).abs().mean(-1)  # type: ignore[misc]  # (B, T, K)
            weight = filled.unsqueeze(-1) * active[:, :-1]
            loss = loss + self.local_q_l1 * (local * weight).sum() / weight.sum().clamp(min=1.0)
        return loss

    def _targets(self, reward, terminated, filled, next_tot) -> th.Tensor:
        not_done = 1.0 - terminated
        if self.td_lambda == 0.0:
            return reward + self.gamma * not_done * next_tot
        lam = self.td_lambda
        out = th.zeros_like(reward)
        ret = next_tot[:, -1]
        for t in reversed(range(reward.shape[1])):
            has_next = filled[:, t + 1] if t + 1 < reward.shape[1] else th.zeros_like(filled[:, t])
            blend = (1 - lam * has_next) * next_tot[:, t] + lam * has_next * ret
            ret = reward[:, t] + self.gamma * not_done[:, t] * blend
            out[:, t] = ret
        return out

    def train(self) -> float:
        """One update on a batch of episodes from the replay buffer (on ``update_threads``
        torch threads)."""
        with torch_threads(self.update_threads):
            return self._update()

    def _update(self) -> float:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        sample = self.replay_buffer.sample(self.batch_size)
        loss = self.loss({key: th.as_tensor(v, device=self.device) for key, v in sample.items()})
        self.policy.optimizer.zero_grad()
        loss.backward()
        grad_norm = th.nn.utils.clip_grad_norm_(self.policy.learned_parameters(), self.grad_clip)
        self.policy.optimizer.step()
        self._n_updates += 1
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/grad_norm", float(grad_norm))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        return loss.item()


# --- registry entry ---

# QMIX's keywords that are not hyperparameters of a run.
NOT_HYPERPARAMS = frozenset({"self", "policy", "env", "dims", "policy_kwargs", "tensorboard_log", "verbose",
                             "seed", "device", "update_threads", "_init_setup_model"})
QMIX_RANGES = {
    "grad_clip": (0.0, 1e9, False), "epsilon_start": (0.0, 1.0, True), "epsilon_finish": (0.0, 1.0, True),
    "epsilon_anneal_episodes": (1, 1e9, True), "hidden_dim": (1, 1e6, True),
    "mixer_embed_dim": (1, 1e6, True), "hypernet_dim": (1, 1e6, True), "rmsprop_alpha": (0.0, 1.0, False),
    "rmsprop_eps": (0.0, 1.0, False), "td_lambda": (0.0, 1.0, True), "updates_per_episode": (1, 1e6, True),
    "local_q_l1": (0.0, 1e3, True),
}
QMIX_CHOICES = {"epsilon_schedule": ("episodic", "linear"), "optimizer": ("rmsprop", "adam"),
                "mixer": ("qmix", "vdn")}
QMIX_SOURCES = {
    "learning_rate": "paper", "gamma": "paper", "batch_size": "paper", "buffer_size": "paper",
    "learning_starts_episodes": "ours", "target_update_episodes": "paper", "epsilon_start": "library",
    "epsilon_finish": "library", "epsilon_schedule": "paper", "epsilon_decay": "paper",
    "epsilon_anneal_episodes": "beyond", "hidden_dim": "library", "mixer_embed_dim": "library",
    "hypernet_dim": "library", "grad_clip": "library", "optimizer": "paper", "rmsprop_alpha": "paper",
    "rmsprop_eps": "paper", "td_lambda": "library", "double_q": "library", "seat_id": "beyond",
    "updates_per_episode": "ours", "local_q_l1": "beyond", "zero_state": "beyond",
    "mix_empty_seats": "beyond", "normalize_reward": "beyond", "mixer": "paper",
}
# their released code's settings (the ``authors`` profile, docs/profiles.md)
QMIX_AUTHORS = {"learning_rate": 5e-4, "gamma": 0.99, "batch_size": 4, "buffer_size": 5000,
                "learning_starts_episodes": 4, "target_update_episodes": 200, "epsilon_schedule": "linear",
                "epsilon_anneal_episodes": 276,  # 50,000 env steps of 181
                "local_q_l1": 0.1}
# its updates, which the env copies wait out, gain from a second core (benchmarks/qmix_speed.py);
# a fixed count, not the machine's, since it changes the float rounding
UPDATE_THREADS = 2


def qmix_defaults() -> dict[str, Any]:
    """Its typed, documented keywords are the defaults."""
    import inspect

    return {name: p.default for name, p in inspect.signature(QMIX.__init__).parameters.items()
            if name not in NOT_HYPERPARAMS}


def qmix_schedule(hp: dict[str, Any], episode_steps: int, n_envs: int) -> dict[str, Any]:
    return {"updates_per_episode": int(hp["updates_per_episode"]),
            "batch_episodes": int(hp["batch_size"]),
            "target_update_episodes": int(hp["target_update_episodes"]),
            "learning_starts_episodes": int(hp["learning_starts_episodes"]),
            "exploration": exploration_text(hp["epsilon_schedule"], hp["epsilon_start"], hp["epsilon_finish"],
                                            hp["epsilon_decay"], f"{hp['epsilon_anneal_episodes']} episodes")}


def build_qmix(venv, hp: dict[str, Any], schedule: dict[str, Any], episode_steps: int, n_seats: int,
               seed: int, device: str) -> QMIX:
    return QMIX("QMIXPolicy", venv, seed=seed, device=device, **hp)


def episode_replay_bytes(hp: dict[str, Any], obs_dim: int, state_dim: int, n_seats: int, decisions: int,
                         n_act: int = 9) -> int:
    """Whole episodes of every seat (``buffer.py``)."""
    steps = decisions + 1
    per_episode = steps * (n_seats * (4 * obs_dim + n_act + 1) + 4 * state_dim) \
        + decisions * (8 * n_seats + 3 * 4)
    return int(hp["buffer_size"]) * per_episode


QMIX_ENTRY = register(AlgoEntry(
    name="qmix", family="qmix", model_class=lambda: QMIX, defaults=qmix_defaults, schedule=qmix_schedule,
    build=build_qmix, reads_state=True, ranges=QMIX_RANGES, choices=QMIX_CHOICES, sources=QMIX_SOURCES,
    profiles={"authors": QMIX_AUTHORS}, horizons=("team",), update_threads=UPDATE_THREADS,
    replay_bytes=episode_replay_bytes, agent_export=True, paper_table=3,
    not_hyperparams=NOT_HYPERPARAMS, doc="QMIX (Rashid et al.): recurrent agents and a monotonic mixer "
                                         "that reads the global state"))
