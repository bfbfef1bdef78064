"""QMIX networks: the shared recurrent agent and the monotonic hypernetwork mixer."""

from __future__ import annotations

import torch as th
import torch.nn.functional as F
from torch import nn


class RNNAgent(nn.Module):
    """Per-slot Q-network shared by all slots: MLP -> GRUCell(hidden) -> Q over actions."""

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
        q = self.fc2(h)
        return (q if self.local is None else q + self.local(h)), h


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
