"""A centralised critic for MAPPO: the actor sees its own observation, the critic that
observation and the global state (Yu et al.'s MAPPO; the default MAPPO here is decentralised).

The vector layer appends each env copy's global state to every seat's observation
(``sb3_diffrew.vec.stack.StateAugmentedVecEnv``); the policy
splits the input again: the actor reads the first ``actor_dim`` values, the critic all.
"""

from __future__ import annotations

import torch as th
from torch import nn

from .mappo import SeatPolicy


def _mlp(in_dim: int, arch: list[int], activation: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in arch:
        layers += [nn.Linear(in_dim, width), activation()]
        in_dim = width
    return nn.Sequential(*layers)


class SplitMlpExtractor(nn.Module):
    """Actor MLP on the first ``actor_dim`` features, critic MLP on all of them."""

    def __init__(self, actor_dim: int, critic_dim: int, net_arch, activation_fn, device) -> None:
        super().__init__()
        pi_arch = net_arch.get("pi", []) if isinstance(net_arch, dict) else list(net_arch)
        vf_arch = net_arch.get("vf", []) if isinstance(net_arch, dict) else list(net_arch)
        self.actor_dim = actor_dim
        self.policy_net = _mlp(actor_dim, pi_arch, activation_fn).to(device)
        self.value_net = _mlp(critic_dim, vf_arch, activation_fn).to(device)
        self.latent_dim_pi = pi_arch[-1] if pi_arch else actor_dim
        self.latent_dim_vf = vf_arch[-1] if vf_arch else critic_dim

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.policy_net(features[..., : self.actor_dim])

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features)


class CentralCriticPolicy(SeatPolicy):
    """MaskablePPO's policy with the actor/critic input split of :class:`SplitMlpExtractor`."""

    def __init__(self, *args, actor_dim: int, **kwargs) -> None:
        self.actor_dim = actor_dim
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitMlpExtractor(self.actor_dim, self.features_dim, self.net_arch,  # type: ignore[assignment]
                                               self.activation_fn, self.device)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data["actor_dim"] = self.actor_dim
        return data
