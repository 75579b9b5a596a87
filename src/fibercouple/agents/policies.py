"""A trained model as a :class:`~fibercouple.episodes.Policy`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.episodes.policy import Policy


class ModelPolicy(Policy):
    """A trained SB3 model; deterministic by default (the paper's test used stochastic actions: SPEC §2.6)."""

    kind = "agent"

    def __init__(
        self, model: BaseAlgorithm, deterministic: bool = True, name: str = "agent", step: int | None = None
    ) -> None:
        self.model = model
        self.deterministic = deterministic
        self.name = name
        #: The checkpoint's training step, when it came from a run.
        self.step = step
        #: Sentences about how it was loaded (a damaged newest checkpoint skipped), for the user.
        self.notes: list[str] = []

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        """The shape of the observations the model was trained on."""
        return tuple(self.model.observation_space.shape or ())

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The model's action (deterministic unless asked otherwise)."""
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(action, dtype=np.float32)
