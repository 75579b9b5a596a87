"""Critics that stay stable at high update-to-data ratios: dropout and layer normalisation (DroQ).

Plain SAC at 8–20 gradient updates per env step overfits its critic early and degrades (PEERS.md). DroQ (Hiraoka
et al., ICLR 2022) puts dropout and layer normalisation after every hidden layer of the Q-networks
(Linear → Dropout → LayerNorm → activation), which keeps the Q-estimates from running away at a ratio of 20; RLPD
uses the layer normalisation alone. Stable-Baselines3's critics take neither, so these policies are SB3's own
(``SACPolicy``, sb3-contrib's ``TQCPolicy``) with their Q-networks rebuilt after construction, before the optimiser
sees them: nothing of the algorithms changes, and a saved model loads with the same class. CrossQ, the third way
(batch renormalisation, no target network), is sb3-contrib's ``crossq``.

REDQ (Chen et al., ICLR 2021) keeps an ensemble of N critics (SAC's ``n_critics``), takes the minimum over a random
subset of M of them for the target, and gives the actor the ensemble mean. SAC's own update takes the minimum over
whatever its target critic returns, and over what its critic returns for the actor: so the target critic here
returns a fresh random subset of M heads at every call, and the critic returns the ensemble mean when it is called
with the actor's actions (those that carry the actor's gradient) — all heads otherwise, for the critic loss.
"""

from __future__ import annotations

from typing import Any

import torch
from sb3_contrib.tqc.policies import TQCPolicy
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.sac.policies import SACPolicy
from torch import nn


def regularised_mlp(net: nn.Sequential, layer_norm: bool, dropout: float) -> nn.Sequential:
    """``net`` (an SB3 MLP) with Dropout and LayerNorm after each hidden Linear, before its activation."""
    modules: list[nn.Module] = []
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for module in net:
        modules.append(module)
        if isinstance(module, nn.Linear) and module is not linears[-1]:
            if dropout > 0:
                modules.append(nn.Dropout(p=dropout))
            if layer_norm:
                modules.append(nn.LayerNorm(module.out_features))
    return nn.Sequential(*modules)


def _regularise(critic: Any, layer_norm: bool, dropout: float) -> Any:
    networks: list[nn.Module] = critic.q_networks  # SB3's ContinuousCritic and sb3-contrib's TQC Critic keep it
    for i, net in enumerate(networks):
        assert isinstance(net, nn.Sequential)
        rebuilt = regularised_mlp(net, layer_norm, dropout)
        critic.add_module(f"qf{i}", rebuilt)  # replaces the registered module of the same name
        networks[i] = rebuilt
    return critic


class _EnsembleCritic(ContinuousCritic):
    """REDQ's online critic: every head for the critic loss, their mean for the actor's."""

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """All heads, or their mean (one head) when ``actions`` carry a gradient (the actor's loss)."""
        values = super().forward(obs, actions)
        if actions.requires_grad:
            return (torch.stack(values).mean(dim=0),)
        return values


class _SubsetTargetCritic(ContinuousCritic):
    """REDQ's target critic: a random subset of ``subset`` heads at every call (SAC takes their minimum)."""

    subset: int

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``subset`` heads drawn without replacement (from torch's seeded generator)."""
        values = super().forward(obs, actions)
        chosen = torch.randperm(len(values))[: self.subset].tolist()
        return tuple(values[i] for i in chosen)


class _Regularised:
    """The settings of a regularised critic; set before the policy builds its networks."""

    critic_layer_norm: bool
    critic_dropout: float


class RegularisedSACPolicy(SACPolicy, _Regularised):
    """SB3's SAC policy with DroQ-style critics.

    :param critic_layer_norm: LayerNorm after each hidden layer of every Q-network.
    :param critic_dropout: dropout probability after each hidden layer (DroQ: 0.01).
    """

    def __init__(
        self,
        *args: Any,
        critic_layer_norm: bool = True,
        critic_dropout: float = 0.0,
        critic_target_subset: int | None = None,
        **kwargs: Any,
    ) -> None:
        # Read by _build(), which the parent's constructor calls.
        self.critic_layer_norm, self.critic_dropout = critic_layer_norm, critic_dropout
        self.critic_target_subset = critic_target_subset
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        if self.critic_target_subset is not None:  # REDQ: same networks and weights, other forward passes
            self.critic.__class__ = _EnsembleCritic
            self.critic_target.__class__ = _SubsetTargetCritic
            setattr(self.critic_target, "subset", self.critic_target_subset)  # noqa: B010 - the swapped class declares it

    def make_critic(self, features_extractor: Any = None) -> Any:
        """SB3's critic, its Q-networks regularised."""
        return _regularise(super().make_critic(features_extractor), self.critic_layer_norm, self.critic_dropout)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            critic_layer_norm=self.critic_layer_norm,
            critic_dropout=self.critic_dropout,
            critic_target_subset=self.critic_target_subset,
        )
        return data


class RegularisedTQCPolicy(TQCPolicy, _Regularised):
    """sb3-contrib's TQC policy with DroQ-style quantile critics (see :class:`RegularisedSACPolicy`)."""

    def __init__(self, *args: Any, critic_layer_norm: bool = True, critic_dropout: float = 0.0, **kwargs: Any) -> None:
        self.critic_layer_norm, self.critic_dropout = critic_layer_norm, critic_dropout
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: Any = None) -> Any:
        """sb3-contrib's quantile critic, its networks regularised."""
        return _regularise(super().make_critic(features_extractor), self.critic_layer_norm, self.critic_dropout)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(critic_layer_norm=self.critic_layer_norm, critic_dropout=self.critic_dropout)
        return data
