"""The replay buffer with prior data kept apart (RLPD, Ball et al., ICML 2023): a fixed share of every batch.

:class:`PriorMixReplayBuffer` is SB3's ``ReplayBuffer`` with a second buffer, ``prior``, that online data never
overwrites; :mod:`fibercouple.agents.prior` fills it. Here, below the checkpoints, so that loading a model with a
prior buffer needs nothing of how the prior is filled.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class PriorMixReplayBuffer(ReplayBuffer):
    """An online replay buffer with a separate ``prior`` buffer that supplies a fixed share of every batch.

    :param prior_size: capacity of the prior buffer (transitions).
    :param prior_fraction: the share of a batch drawn from the prior buffer while it holds any (0 ≤ f < 1).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: torch.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        prior_size: int = 100_000,
        prior_fraction: float = 0.5,
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        if not 0 <= prior_fraction < 1:
            raise ValueError(f"prior_fraction={prior_fraction!r}: expected a share in [0, 1)")
        self.prior_fraction = float(prior_fraction)
        self.prior = ReplayBuffer(
            prior_size,
            observation_space,
            action_space,
            device=device,
            n_envs=1,
            handle_timeout_termination=handle_timeout_termination,
        )

    def prior_share(self, batch_size: int) -> int:
        """How many transitions of a batch of ``batch_size`` come from the prior buffer."""
        if self.prior.size() == 0:
            return 0
        if self.size() == 0:
            return batch_size  # nothing online yet: the prior is all there is
        return round(self.prior_fraction * batch_size)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A batch with ``prior_share(batch_size)`` prior transitions first, then online ones."""
        n_prior = self.prior_share(batch_size)
        if n_prior == 0:
            return super().sample(batch_size, env)
        prior = self.prior.sample(n_prior, env)
        if n_prior == batch_size:
            return prior
        online = super().sample(batch_size - n_prior, env)
        return ReplayBufferSamples(
            *(
                None if a is None or b is None else torch.cat([a, b])
                for a, b in zip(prior, online, strict=True)  # type: ignore[arg-type]
            )
        )


def prior_buffer_kwargs(prior_fraction: float, prior_size: int) -> dict[str, Any]:
    """The ``replay_buffer_class`` and ``replay_buffer_kwargs`` of a model with a prior buffer."""
    return {
        "replay_buffer_class": PriorMixReplayBuffer,
        "replay_buffer_kwargs": {"prior_size": int(prior_size), "prior_fraction": float(prior_fraction)},
    }
