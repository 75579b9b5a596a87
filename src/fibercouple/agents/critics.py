"""Critics that stay stable at high update-to-data ratios: dropout and layer normalisation (DroQ).

Plain SAC at 8–20 gradient updates per env step overfits its critic early and degrades (PEERS.md). DroQ (Hiraoka
et al., ICLR 2022) puts dropout and layer normalisation after every hidden layer of the Q-networks
(Linear → Dropout → LayerNorm → activation), which keeps the Q-estimates from running away at a ratio of 20; RLPD
uses the layer normalisation alone. Stable-Baselines3's critics take neither, so these policies are SB3's own
(``SACPolicy``, sb3-contrib's ``TQCPolicy``) with their Q-networks rebuilt after construction, before the optimiser
sees them: nothing of the algorithms changes, and a saved model loads with the same class. CrossQ, the third way
(batch renormalisation, no target network), is sb3-contrib's ``crossq``.
"""

from __future__ import annotations

from typing import Any

from sb3_contrib.tqc.policies import TQCPolicy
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


class _Regularised:
    """The settings of a regularised critic; set before the policy builds its networks."""

    critic_layer_norm: bool
    critic_dropout: float


class RegularisedSACPolicy(SACPolicy, _Regularised):
    """SB3's SAC policy with DroQ-style critics.

    :param critic_layer_norm: LayerNorm after each hidden layer of every Q-network.
    :param critic_dropout: dropout probability after each hidden layer (DroQ: 0.01).
    """

    def __init__(self, *args: Any, critic_layer_norm: bool = True, critic_dropout: float = 0.0, **kwargs: Any) -> None:
        self.critic_layer_norm, self.critic_dropout = critic_layer_norm, critic_dropout  # read by _build()
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: Any = None) -> Any:
        """SB3's critic, its Q-networks regularised."""
        return _regularise(super().make_critic(features_extractor), self.critic_layer_norm, self.critic_dropout)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(critic_layer_norm=self.critic_layer_norm, critic_dropout=self.critic_dropout)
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


#: The regularised policy of each algorithm that has one.
REGULARISED_POLICIES: dict[str, type] = {"sac": RegularisedSACPolicy, "tqc": RegularisedTQCPolicy}
