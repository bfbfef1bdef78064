"""QMIX networks: the shared recurrent agent, the monotonic hypernetwork mixer, and the
policy that holds both with their target copies and the optimiser (SB3's ``BasePolicy``)."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from ...common.numpy_actor import numpy_actor

# (GRU memory (copies * seats, hidden): NumPy on the CPU, a tensor elsewhere; last action
# (copies, seats); last occupied (copies, seats))
QMIXState = tuple[np.ndarray | th.Tensor, np.ndarray, np.ndarray]


class RNNAgent(nn.Module):
    """Per-seat Q-network shared by all seats: MLP -> GRUCell(hidden) -> Q over actions."""

    def __init__(self, input_dim: int, n_actions: int, hidden_dim: int = 64,
                 local_head: bool = False) -> None:
        super().__init__()
        self.hidden_dim = hidden_dim
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn = nn.GRUCell(hidden_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, n_actions)
        # The authors' agent adds a second linear "local Q" head to the Q-values, pulled
        # towards zero by an L1 term in the loss (QMIX ``local_q_l1``).
        self.local = nn.Linear(hidden_dim, n_actions) if local_head else None

    def forward(self, inputs: th.Tensor, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        h = self.rnn(F.relu(self.fc1(inputs)), hidden)
        return self.q_values(h), h

    def q_values(self, h: th.Tensor) -> th.Tensor:
        """Q over actions from GRU states (any leading shape)."""
        q = self.fc2(h)
        return q if self.local is None else q + self.local(h)


def _gru_runs(cell: nn.GRUCell, x: th.Tensor, computed: th.Tensor, last_active: th.Tensor) -> th.Tensor:
    """GRU states (B, T, K, H) of ``cell`` over inputs x (B, T, K, H_in), step by step per
    seat, where ``computed`` (B, T, K); zero elsewhere. The memory starts from zero at a
    seat's first computed step and wherever ``last_active`` is False (the decision before
    held no vehicle). The runs of computed steps between two such starts are laid out as a
    packed sequence, longest first, so the loop over time is two ops a step instead of ~8
    for indexing every seat's rows (benchmarks/qmix_speed.py)."""
    b, t1, k, _ = x.shape
    by_seat = computed.transpose(1, 2).reshape(b * k, t1)  # seat-major, time-minor
    seat, time = by_seat.nonzero(as_tuple=True)
    fresh = ~last_active.transpose(1, 2).reshape(b * k, t1)[seat, time]
    prev_seat = th.cat([seat.new_full((1,), -1), seat[:-1]])
    prev_time = th.cat([time.new_full((1,), -2), time[:-1]])
    starts = fresh | (seat != prev_seat) | (time != prev_time + 1)  # a run begins
    run = th.cumsum(starts.long(), 0) - 1
    first = th.nonzero(starts).squeeze(-1)
    position = th.arange(len(run), device=x.device) - first[run]
    hidden = x.new_zeros(b * k, t1, cell.hidden_size)
    if len(first):
        # The packed layout without padding: step p holds the runs longer than p, longest
        # first, so a run's row at step p is (rows of steps < p) + its rank by length.
        lengths = th.bincount(run)
        rank = th.empty_like(lengths)
        rank[th.argsort(lengths, descending=True, stable=True)] = th.arange(len(lengths), device=x.device)
        steps = th.arange(int(lengths.max()), device=x.device)
        batch_sizes = (lengths.unsqueeze(0) > steps.unsqueeze(1)).sum(1)
        row = (th.cumsum(batch_sizes, 0) - batch_sizes)[position] + rank[run]
        x_seat = x.transpose(1, 2).reshape(b * k, t1, -1)
        data = x.new_zeros(len(run), x.shape[-1]).index_put((row,), x_seat[seat, time])
        # Step p's rows are the first batch_sizes[p] of step p-1's: two ops a step. split()
        # (not slicing) keeps the backward one concatenation instead of a zero-filled
        # gradient of the whole input per step.
        states, h = [], data.new_zeros(int(batch_sizes[0]), cell.hidden_size)
        for x_p, n in zip(data.split(batch_sizes.tolist()), batch_sizes.tolist()):
            h = cell(x_p, h[:n])
            states.append(h)
        hidden = hidden.index_put((seat, time), th.cat(states)[row])
    return hidden.view(b, k, t1, -1).transpose(1, 2)


class QMixer(nn.Module):
    """Q_tot = W2^T ELU(W1^T Q + b1) + V(s) with W = |hypernetwork(s)| (monotonic in each Q)."""

    def __init__(self, n_agents: int, state_dim: int, embed_dim: int = 32,
                 hypernet_dim: int = 64) -> None:
        super().__init__()
        self.n_agents, self.embed_dim = n_agents, embed_dim

        def hyper(out: int) -> nn.Sequential:  # two layers, as in pymarl's hypernet_layers=2
            return nn.Sequential(nn.Linear(state_dim, hypernet_dim), nn.ReLU(),
                                 nn.Linear(hypernet_dim, out))

        self.hyper_w1 = hyper(n_agents * embed_dim)
        self.hyper_w2 = hyper(embed_dim)
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_v = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(),
                                     nn.Linear(embed_dim, 1))

    def forward(self, agent_qs: th.Tensor, states: th.Tensor) -> th.Tensor:
        """agent_qs (..., n_agents), states (..., state_dim) -> Q_tot (...)."""
        lead = agent_qs.shape[:-1]
        qs = agent_qs.reshape(-1, 1, self.n_agents)
        s = states.reshape(-1, states.shape[-1])
        w1 = th.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed_dim)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed_dim)
        hidden = F.elu(th.bmm(qs, w1) + b1)
        w2 = th.abs(self.hyper_w2(s)).view(-1, self.embed_dim, 1)
        v = self.hyper_v(s).view(-1, 1, 1)
        return (th.bmm(hidden, w2) + v).view(lead)


class VDNMixer(nn.Module):
    """VDN (Sunehag et al. 2018): Q_tot = the sum of the agents' Q-values, no state, no weights;
    QMIX's additive special case (EPyMARL and BenchMARL ship both)."""

    def __init__(self, n_agents: int, *_: Any) -> None:
        super().__init__()
        self.n_agents = n_agents

    def forward(self, agent_qs: th.Tensor, states: th.Tensor) -> th.Tensor:
        return agent_qs.sum(dim=-1)


MIXERS = {"qmix": QMixer, "vdn": VDNMixer}


class QMIXPolicy(BasePolicy):
    """The agent network and the mixer (learned together by one optimiser) and their targets.

    A seat's observation is its vehicle's; the agent also gets its own last action (one-hot,
    zero after an empty decision) and, with ``seat_id``, a one-hot seat id. The GRU memory of a
    seat is kept only while the same vehicle holds it without a break.

    :param observation_space: one seat's observation space
    :param action_space: one seat's (discrete) action space
    :param lr_schedule: learning-rate schedule (the optimiser starts at ``lr_schedule(1)``)
    :param n_agents: seats per team (one env copy), the mixer's inputs
    :param state_dim: length of the global state the mixer is conditioned on
    :param hidden_dim: GRU hidden size of the agent network
    :param mixer_embed_dim: mixer embedding size
    :param hypernet_dim: hypernetwork hidden size
    :param seat_id: add a one-hot seat id to the agent input
    :param local_head: build the authors' second "local Q" head
    :param mixer: ``qmix`` (the hypernetwork mixer) or ``vdn`` (the sum of the agents' Q-values)
    :param optimizer_class: optimiser of the agent and mixer parameters
    :param optimizer_kwargs: its keyword arguments besides the learning rate
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Discrete,
                 lr_schedule: Schedule, n_agents: int, state_dim: int, hidden_dim: int = 64,
                 mixer_embed_dim: int = 32, hypernet_dim: int = 64, seat_id: bool = False,
                 local_head: bool = False, optimizer_class: type[th.optim.Optimizer] = th.optim.RMSprop,
                 optimizer_kwargs: dict[str, Any] | None = None, mixer: str = "qmix") -> None:
        super().__init__(observation_space, action_space, optimizer_class=optimizer_class,
                         optimizer_kwargs=optimizer_kwargs)
        self.n_agents, self.n_actions = n_agents, int(action_space.n)
        self.obs_dim, self.hidden_dim, self.seat_id = int(observation_space.shape[0]), hidden_dim, seat_id
        input_dim = self.obs_dim + self.n_actions + (n_agents if seat_id else 0)
        self.agent = RNNAgent(input_dim, self.n_actions, hidden_dim, local_head=local_head)
        self.mixer = MIXERS[mixer](n_agents, state_dim, mixer_embed_dim, hypernet_dim)
        self.target_agent = copy.deepcopy(self.agent)
        self.target_mixer = copy.deepcopy(self.mixer)
        self.optimizer = optimizer_class(self.learned_parameters(), lr=lr_schedule(1),  # type: ignore[call-arg]
                                         **self.optimizer_kwargs)

    def learned_parameters(self) -> list[nn.Parameter]:
        return [*self.agent.parameters(), *self.mixer.parameters()]

    def update_target(self) -> None:
        self.target_agent.load_state_dict(self.agent.state_dict())
        self.target_mixer.load_state_dict(self.mixer.state_dict())

    def agent_inputs(self, obs: th.Tensor, last_action: th.Tensor, last_active: th.Tensor) -> th.Tensor:
        """obs (..., K, D), last_action (..., K) ints, last_active (..., K) bools."""
        onehot = F.one_hot(last_action.clamp(min=0), self.n_actions).float() * last_active.unsqueeze(-1)
        parts = [obs, onehot]
        if self.seat_id:
            parts.append(th.eye(self.n_agents, device=obs.device).expand(*obs.shape[:-1], self.n_agents))
        return th.cat(parts, dim=-1)

    def q_sequences(self, agent: RNNAgent, batch: dict[str, th.Tensor],
                    hiddens: list | None = None, occupied_only: bool = False) -> th.Tensor:
        """Per-seat Q over a batch of episodes: (B, T+1, K, A); the GRU states into
        ``hiddens`` if given. ``occupied_only``: run the GRU on the seats that hold a vehicle
        only (empty seats get Q = 0 and a zero memory): the same loss wherever empty seats are
        kept out of the mixer, since an empty seat's memory is reset before its next vehicle,
        at ~45 % of the cost at the default density (measured).

        The same values as ``agent(x_t, h)`` step by step, in far fewer ops: the layers before
        and after the GRU run once over the batch, and the GRU once over each seat's runs of
        decisions (``_gru_runs``)."""
        obs, active, actions = batch["obs"], batch["active"], batch["actions"]
        b, t1, k, _ = obs.shape
        last_action = th.cat([th.full_like(actions[:, :1], -1), actions], dim=1)[:, :t1]
        last_active = th.cat([th.zeros_like(active[:, :1]), active[:, :-1]], dim=1)
        x = F.relu(agent.fc1(self.agent_inputs(obs, last_action, last_active)))  # (B, T+1, K, H)
        computed = active.bool() if occupied_only else th.ones_like(active, dtype=th.bool)
        h_all = _gru_runs(agent.rnn, x, computed, last_active.bool())
        if hiddens is not None:
            hiddens.extend(h_all.unbind(1))
        q = agent.q_values(h_all)
        return q * active.unsqueeze(-1) if occupied_only else q

    def q_step(self, observation: np.ndarray, state: QMIXState | None,
               episode_start: np.ndarray | None, action_masks: np.ndarray | None):
        """One decision of every seat: (Q with illegal actions at -inf (C, K, A), the GRU
        memory after it, the masks (C, K, A), which seats hold a vehicle (C, K))."""
        k, n_act = self.n_agents, self.n_actions
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, k, self.obs_dim)
        c = len(obs)
        masks = (np.ones((c, k, n_act), bool) if action_masks is None
                 else np.asarray(action_masks, bool).reshape(c, k, n_act))
        active = masks.sum(-1) > 1  # an empty seat has one legal action
        if state is None:
            state = (np.zeros((c * k, self.hidden_dim), np.float32) if self.device.type == "cpu"
                     else th.zeros(c * k, self.hidden_dim, device=self.device),
                     np.full((c, k), -1), np.zeros((c, k), bool))
        hidden, last_action, last_active = state
        if episode_start is not None:
            last_active = last_active & ~np.asarray(episode_start, bool).reshape(c, k)
        if self.device.type == "cpu":  # the agent's NumPy mirror, on views of its parameters
            q, hidden = numpy_actor(self).step(obs, last_action, last_active, hidden)
        else:
            keep = th.as_tensor(last_active.reshape(-1, 1), dtype=th.float32, device=self.device)
            with th.no_grad():
                inputs = self.agent_inputs(th.as_tensor(obs, device=self.device),
                                           th.as_tensor(last_action, device=self.device),
                                           th.as_tensor(last_active, device=self.device))
                q, hidden = self.agent(inputs.reshape(c * k, -1),
                                       th.as_tensor(hidden, device=self.device) * keep)
            q = q.cpu().numpy()
        q = q.reshape(c, k, n_act)
        q[~masks] = -np.inf
        return q, hidden, masks, active

    @staticmethod
    def next_state(actions: np.ndarray, hidden: th.Tensor, active: np.ndarray) -> QMIXState:
        return hidden, np.where(active, actions, -1), active

    def predict(self, observation: np.ndarray, state: QMIXState | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True,
                action_masks: np.ndarray | None = None) -> tuple[np.ndarray, QMIXState]:
        """Greedy legal actions for (copies * K) seats and the recurrent state after them
        (exploration is the algorithm's, as in SB3's DQN)."""
        q, hidden, _, active = self.q_step(observation, state, episode_start, action_masks)
        actions = q.argmax(-1)  # an empty seat's only legal action
        return actions.reshape(-1), self.next_state(actions, hidden, active)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        raise NotImplementedError("QMIX acts per team with memory: use predict(obs, state, ...)")
