"""QMIX (Rashid et al. 2018) as an SB3-style algorithm over the slot vector env.

Unlike the authors' implementation, slots are stable (a slot keeps its vehicle), empty
slots are masked out of the mixer in both the chosen-action and the target paths, and the
mixer sees the real global state (with slot occupancy).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from safetensors.torch import load_file
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import set_random_seed

from ..persistence import atomic_save_file, load_optimizer, optimizer_tensors
from .buffer import EpisodeBuffer
from .policies import QMixer, RNNAgent

FORMAT = "sb3-diffrew-qmix-v1"
KEEP_HOLD = 4


class QMIX:
    """Value decomposition with a monotonic mixer; drive it like an SB3 algorithm.

    :param env: the seat VecEnv (``sb3_diffrew.vec_env.make_vec_env(..., with_state=True)``);
        it has ``n_seats``, ``state_dim``, ``episode_steps`` and ``global_states()``
    :param learning_rate: optimiser step size (Table 2: 3e-4)
    :param gamma: discount factor (Table 2: 0.98)
    :param batch_size: episodes per update (Table 2: 32)
    :param buffer_size: episodes kept in the replay buffer (~1e5 steps, Table 2)
    :param learning_starts_episodes: episodes collected before the first update
    :param target_update_episodes: episodes between hard target updates (Table 2: 10)
    :param epsilon_start: initial exploration rate
    :param epsilon_finish: final exploration rate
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
    :param slot_id: add a one-hot slot id to the agent input
    :param updates_per_episode: learner updates per finished episode
    :param local_q_l1: weight of the authors' L1 term on a second "local Q" head added to the
        agent's Q-values (their code: 0.1); 0 builds no such head
    :param zero_state: feed the mixer an all-zero state, as the authors' code did (looks like
        a bug: the mixer then ignores the state); off in every profile
    :param mix_padded_slots: let empty slots' Q-values into the mixer, as the authors' code
        did (looks like a bug); off in every profile
    :param seed: seed of torch, numpy, random and the env
    :param device: ``cpu``, ``cuda`` or ``auto``
    """


    def __init__(self, env=None, learning_rate: float = 3e-4, gamma: float = 0.98,
                 batch_size: int = 32, buffer_size: int = 550, learning_starts_episodes: int = 32,
                 target_update_episodes: int = 10, epsilon_start: float = 1.0,
                 epsilon_finish: float = 0.05, epsilon_anneal_episodes: int = 500,
                 hidden_dim: int = 64, mixer_embed_dim: int = 32, hypernet_dim: int = 64,
                 grad_clip: float = 10.0, optimizer: str = "rmsprop", rmsprop_alpha: float = 0.99,
                 rmsprop_eps: float = 1e-5, td_lambda: float = 0.0, double_q: bool = True,
                 slot_id: bool = False, updates_per_episode: int = 1, local_q_l1: float = 0.0,
                 zero_state: bool = False, mix_padded_slots: bool = False, seed: int | None = None,
                 device: str = "cpu", dims: dict[str, int] | None = None) -> None:
        args = dict(locals())
        if optimizer not in ("rmsprop", "adam"):
            raise ValueError(f"optimizer={optimizer!r} is unknown: allowed are 'rmsprop', 'adam'")
        if not 0.0 <= td_lambda <= 1.0:
            raise ValueError(f"td_lambda={td_lambda!r} is out of range: allowed is [0, 1]")
        self.hparams = {k: v for k, v in args.items()
                        if k not in ("self", "env", "seed", "device", "dims", "__class__")}
        for key, value in self.hparams.items():
            setattr(self, key, value)
        self.seed = seed
        self.device = th.device("cuda" if device == "auto" and th.cuda.is_available()
                                else ("cpu" if device == "auto" else device))
        if seed is not None:
            set_random_seed(seed)
        self.env = env
        self.dims = dims or self._dims_of(env)
        self.n_slots = self.dims["n_slots"]
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.dims["obs_dim"],), np.float32)
        self.action_space = spaces.Discrete(self.dims["n_actions"])
        self._build()
        self.num_timesteps, self.episodes, self.n_updates = 0, 0, 0
        self._logger: Logger | None = None
        self._rng = np.random.default_rng(seed)
        if env is not None and seed is not None:
            env.seed(seed)

    @staticmethod
    def default_hyperparams() -> dict[str, Any]:
        import inspect

        sig = inspect.signature(QMIX.__init__)
        skip = {"self", "env", "seed", "device", "dims"}
        return {k: p.default for k, p in sig.parameters.items() if k not in skip}

    @staticmethod
    def _dims_of(env) -> dict[str, int]:
        if env is None:
            raise ValueError("QMIX needs an env (or saved dims) to size its networks")
        k = env.n_seats  # the agents the mixer combines: one copy's seats
        return {"n_slots": k, "n_copies": env.num_envs // k, "obs_dim": env.observation_space.shape[0],
                "n_actions": int(env.action_space.n), "state_dim": int(env.state_dim),
                "episode_limit": int(env.episode_steps)}

    def _build(self) -> None:
        d = self.dims
        self.input_dim = d["obs_dim"] + d["n_actions"] + (d["n_slots"] if self.slot_id else 0)
        self.agent = RNNAgent(self.input_dim, d["n_actions"], self.hidden_dim,
                              local_head=self.local_q_l1 > 0).to(self.device)
        self.mixer = QMixer(d["n_slots"], d["state_dim"], self.mixer_embed_dim,
                            self.hypernet_dim).to(self.device)
        self.target_agent = copy.deepcopy(self.agent)
        self.target_mixer = copy.deepcopy(self.mixer)
        self.params = [*self.agent.parameters(), *self.mixer.parameters()]
        if self.optimizer == "adam":
            self.optim = th.optim.Adam(self.params, lr=self.learning_rate)
        else:
            self.optim = th.optim.RMSprop(self.params, lr=self.learning_rate,
                                          alpha=self.rmsprop_alpha, eps=self.rmsprop_eps)
        self.buffer = EpisodeBuffer(self.buffer_size, d["episode_limit"], d["n_slots"],
                                    d["obs_dim"], d["state_dim"], d["n_actions"])

    # --- SB3-like plumbing ---------------------------------------------------------------
    @property
    def logger(self) -> Logger:
        if self._logger is None:  # silent until train.py (or the user) sets one
            self._logger = Logger(folder=None, output_formats=[])
        return self._logger

    def set_logger(self, logger: Logger) -> None:
        self._logger = logger

    def get_env(self):
        return self.env

    def set_env(self, env) -> None:
        dims = self._dims_of(env)
        for key in ("n_slots", "obs_dim", "n_actions", "state_dim"):
            if dims[key] != self.dims[key]:
                raise ValueError(f"env has {key}={dims[key]} but the model was built for "
                                 f"{key}={self.dims[key]}")
        self.env, self.dims["n_copies"] = env, dims["n_copies"]

    @property
    def epsilon(self) -> float:
        frac = min(1.0, self.episodes / max(1, self.epsilon_anneal_episodes))
        return self.epsilon_start + frac * (self.epsilon_finish - self.epsilon_start)

    # --- acting -----------------------------------------------------------------------
    def _agent_inputs(self, obs: th.Tensor, last_action: th.Tensor, last_active: th.Tensor) -> th.Tensor:
        """obs (..., K, D), last_action (..., K) ints, last_active (..., K) bools."""
        n_act = self.dims["n_actions"]
        onehot = F.one_hot(last_action.clamp(min=0), n_act).float() * last_active.unsqueeze(-1)
        parts = [obs, onehot]
        if self.slot_id:
            eye = th.eye(self.n_slots, device=obs.device).expand(*obs.shape[:-1], self.n_slots)
            parts.append(eye)
        return th.cat(parts, dim=-1)

    def predict(self, observation: np.ndarray, state: tuple | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True,
                action_masks: np.ndarray | None = None) -> tuple[np.ndarray, tuple]:
        """Actions for (copies * K) slots; ``state`` = (hidden, last action, last active)."""
        k, n_act = self.n_slots, self.dims["n_actions"]
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, k, self.dims["obs_dim"])
        c = len(obs)
        masks = (np.ones((c, k, n_act), bool) if action_masks is None
                 else np.asarray(action_masks, bool).reshape(c, k, n_act))
        active = masks.sum(-1) > 1
        if state is None:
            state = (th.zeros(c * k, self.hidden_dim, device=self.device),
                     np.full((c, k), -1), np.zeros((c, k), bool))
        hidden, last_action, last_active = state
        if episode_start is not None:
            start = np.asarray(episode_start, bool).reshape(c, k)
            last_active = last_active & ~start
        # A slot's memory is kept only while the same vehicle holds it without a break.
        keep = th.as_tensor(last_active.reshape(-1, 1), dtype=th.float32, device=self.device)
        with th.no_grad():
            inputs = self._agent_inputs(th.as_tensor(obs, device=self.device),
                                        th.as_tensor(last_action, device=self.device),
                                        th.as_tensor(last_active, device=self.device))
            q, hidden = self.agent(inputs.reshape(c * k, -1), hidden * keep)
        q = q.cpu().numpy().reshape(c, k, n_act)
        q[~masks] = -np.inf
        actions = q.argmax(-1)
        if not deterministic:
            explore = self._rng.random((c, k)) < self.epsilon
            for i, j in zip(*np.nonzero(explore & active)):
                actions[i, j] = self._rng.choice(np.flatnonzero(masks[i, j]))
        actions = np.where(active, actions, KEEP_HOLD)
        return actions.reshape(-1), (hidden, np.where(active, actions, -1), active)

    # --- learning ---------------------------------------------------------------------
    def learn(self, total_timesteps: int, callback: BaseCallback | list | None = None,
              reset_num_timesteps: bool = True, progress_bar: bool = False) -> QMIX:
        env, k = self.env, self.n_slots
        if reset_num_timesteps:
            self.num_timesteps = 0
        target = self.num_timesteps + int(total_timesteps)
        callbacks = callback if isinstance(callback, list) else [callback] if callback else []
        if progress_bar:  # SB3's bar over the time steps, as the SB3 algorithms show it
            callbacks = [*callbacks, ProgressBarCallback()]
        callback = CallbackList(callbacks)
        callback.init_callback(self)
        callback.on_training_start(locals(), globals())
        obs = env.reset()
        infos = env.reset_infos
        self._states = env.global_states()
        copies = env.num_envs // k
        episodes = [self._new_episode(obs, infos, env.action_masks(), c) for c in range(copies)]
        state = None
        while self.num_timesteps < target:
            masks = env.action_masks()
            actions, state = self.predict(obs, state, deterministic=False, action_masks=masks)
            new_obs, rewards, dones, infos = env.step(actions)
            self._states = env.global_states()
            self.num_timesteps += env.num_envs
            new_masks = env.action_masks()
            starts = np.zeros(env.num_envs, bool)
            for c in range(copies):
                ep, rows = episodes[c], slice(c * k, (c + 1) * k)
                active = masks[rows].sum(-1) > 1
                ep["actions"].append(actions[rows])
                ep["reward"].append(float(rewards[rows][active][0]) if active.any() else 0.0)
                self._append_inputs(ep, new_obs, infos, new_masks, c)
                if "episode_metrics" in infos[c * k]:
                    # The team's episode ends at the copy's time limit; it bootstraps unless
                    # every seat truly terminated.
                    truncated = any(infos[i].get("TimeLimit.truncated", False)
                                    for i in range(c * k, (c + 1) * k))
                    ep["terminated"] = [0.0] * (len(ep["reward"]) - 1) + [0.0 if truncated else 1.0]
                    self._finish_episode(ep)
                    episodes[c] = self._new_episode(new_obs, infos, new_masks, c)
                    starts[rows] = True
            if starts.any():
                state = (state[0], state[1], state[2] & ~starts.reshape(copies, k))
            callback.update_locals(locals())
            if not callback.on_step():
                break
            obs = new_obs
        callback.on_training_end()
        return self

    def _new_episode(self, obs, infos, masks, c: int) -> dict[str, list]:
        ep: dict[str, list] = {key: [] for key in ("obs", "state", "avail", "active", "actions", "reward")}
        self._append_inputs(ep, obs, infos, masks, c)
        return ep

    def _append_inputs(self, ep, obs, infos, masks, c: int) -> None:
        rows = slice(c * self.n_slots, (c + 1) * self.n_slots)
        ep["obs"].append(np.asarray(obs[rows], np.float32))
        ep["state"].append(self._states[c])
        ep["avail"].append(np.asarray(masks[rows], bool))
        ep["active"].append(np.asarray(masks[rows], bool).sum(-1) > 1)

    def _finish_episode(self, ep: dict[str, list]) -> None:
        self.buffer.add({key: np.asarray(v) for key, v in ep.items()})
        self.episodes += 1
        self.logger.record("rollout/epsilon", self.epsilon)
        if self.buffer.size >= max(self.batch_size, self.learning_starts_episodes):
            for _ in range(self.updates_per_episode):
                self.train()
        if self.episodes % self.target_update_episodes == 0:
            self.update_target()

    def update_target(self) -> None:
        self.target_agent.load_state_dict(self.agent.state_dict())
        self.target_mixer.load_state_dict(self.mixer.state_dict())

    def _q_sequences(self, agent: RNNAgent, batch: dict[str, th.Tensor],
                     hiddens: list | None = None) -> th.Tensor:
        """Per-slot Q over a batch of episodes: (B, T+1, K, A); the GRU states into
        ``hiddens`` if given."""
        obs, active, actions = batch["obs"], batch["active"], batch["actions"]
        b, t1, k, _ = obs.shape
        last_action = th.cat([th.full_like(actions[:, :1], -1), actions], dim=1)[:, :t1]
        last_active = th.cat([th.zeros_like(active[:, :1]), active[:, :-1]], dim=1)
        inputs = self._agent_inputs(obs, last_action, last_active)
        hidden = th.zeros(b * k, self.hidden_dim, device=self.device)
        out = []
        for t in range(t1):
            keep = last_active[:, t].reshape(-1, 1).float()
            q, hidden = agent(inputs[:, t].reshape(b * k, -1), hidden * keep)
            out.append(q.view(b, k, -1))
            if hiddens is not None:
                hiddens.append(hidden.view(b, k, -1))
        return th.stack(out, dim=1)

    def loss(self, batch: dict[str, th.Tensor]) -> th.Tensor:
        """Masked TD loss of a batch of episodes (mean over filled steps)."""
        active = batch["active"].float()
        # Options reproducing what look like bugs of the authors' code (off by default):
        # padded slots' Q-values inside the mixer, and an all-zero state.
        mixed = th.ones_like(active) if self.mix_padded_slots else active
        state = th.zeros_like(batch["state"]) if self.zero_state else batch["state"]
        hiddens: list = []
        q_live = self._q_sequences(self.agent, batch, hiddens if self.local_q_l1 > 0 else None)
        chosen = th.gather(q_live[:, :-1], 3, batch["actions"].unsqueeze(-1)).squeeze(-1)
        q_tot = self.mixer(chosen * mixed[:, :-1], state[:, :-1])
        with th.no_grad():
            q_next = self._q_sequences(self.target_agent, batch)[:, 1:]
            avail = batch["avail"][:, 1:]
            if self.double_q:
                best = q_live[:, 1:].detach().masked_fill(~avail, -th.inf).argmax(-1, keepdim=True)
                next_q = th.gather(q_next, 3, best).squeeze(-1)
            else:
                next_q = q_next.masked_fill(~avail, -th.inf).max(-1).values
            next_tot = self.target_mixer(next_q * mixed[:, 1:], state[:, 1:])
            targets = self._targets(batch["reward"], batch["terminated"], batch["filled"], next_tot)
        filled = batch["filled"]
        td = (q_tot - targets) * filled
        loss = (td**2).sum() / filled.sum().clamp(min=1.0)
        if self.local_q_l1 > 0:  # the authors' L1 pull of the local-Q head towards zero
            local = self.agent.local(th.stack(hiddens[:-1], dim=1)).abs().mean(-1)  # (B, T, K)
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
        sample = self.buffer.sample(self.batch_size, self._rng)
        batch = {key: th.as_tensor(v, device=self.device) for key, v in sample.items()}
        loss = self.loss(batch)
        self.optim.zero_grad()
        loss.backward()
        grad_norm = th.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optim.step()
        self.n_updates += 1
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/grad_norm", float(grad_norm))
        self.logger.record("train/n_updates", self.n_updates)
        self.logger.dump(self.num_timesteps)
        return loss.item()

    # --- persistence --------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """One safetensors file: weights, optimiser state, config and counters (no pickle)."""
        tensors = {}
        for prefix, module in (("agent", self.agent), ("mixer", self.mixer),
                               ("target_agent", self.target_agent), ("target_mixer", self.target_mixer)):
            tensors.update({f"{prefix}.{k}": v.detach().cpu().contiguous()
                            for k, v in module.state_dict().items()})
        optim, groups = optimizer_tensors(self.optim, "optim")
        tensors.update(optim)
        meta = {"format": FORMAT, "hparams": json.dumps(self.hparams), "dims": json.dumps(self.dims),
                "counters": json.dumps({"num_timesteps": self.num_timesteps, "episodes": self.episodes,
                                        "n_updates": self.n_updates}),
                "optim_groups": groups}
        atomic_save_file(tensors, Path(path), meta)

    @classmethod
    def load(cls, path: str | Path, env=None, device: str = "cpu", **_: Any) -> QMIX:
        from safetensors import safe_open

        path = Path(path)
        try:
            with safe_open(str(path), framework="pt") as fh:
                meta = fh.metadata() or {}
        except Exception as err:  # noqa: BLE001
            raise ValueError(f"{path} is not a readable QMIX checkpoint: {err}") from err
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path} is not a QMIX checkpoint (format {meta.get('format')!r})")
        hparams, dims = json.loads(meta["hparams"]), json.loads(meta["dims"])
        model = cls(None, device=device, dims=dims, **hparams)
        if env is not None:
            model.set_env(env)
        tensors = load_file(str(path), device=str(model.device))
        for prefix, module in (("agent", model.agent), ("mixer", model.mixer),
                               ("target_agent", model.target_agent), ("target_mixer", model.target_mixer)):
            own = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
            try:
                module.load_state_dict(own)
            except RuntimeError as err:
                raise ValueError(f"{path}: {prefix} weights do not fit the network: {err}") from err
        load_optimizer(model.optim, tensors, "optim", meta["optim_groups"])
        counters = json.loads(meta["counters"])
        model.num_timesteps, model.episodes = counters["num_timesteps"], counters["episodes"]
        model.n_updates = counters["n_updates"]
        return model

    def save_replay_buffer(self, path: str | Path) -> None:
        np.savez(Path(path), **self.buffer.state_dict())

    def load_replay_buffer(self, path: str | Path) -> None:
        with np.load(Path(path), allow_pickle=False) as data:
            self.buffer.load_state_dict(dict(data))
