"""Agents that act in a fiber-coupling env: trained models and scripted policies (baselines, test oracles)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.bench.virtual import VirtualBench
from fibercouple.env.fiber_env import FiberCouplingEnv


@runtime_checkable
class Agent(Protocol):
    """Anything that chooses an action from an observation: a trained model or a scripted policy."""

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The action for observation ``obs`` in ``env``."""
        ...


class ModelAgent:
    """A trained SB3 model; deterministic by default (the paper's test used stochastic actions: SPEC §2.6)."""

    def __init__(self, model: BaseAlgorithm, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The model's action (deterministic unless asked otherwise)."""
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(action, dtype=np.float32)


class HoldAgent:
    """Never moves."""

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """Zeros: no axis moves."""
        return np.zeros(env.action_space.shape or (), dtype=np.float32)


class RandomAgent:
    """Uniform random actions from the env's (seeded) action space."""

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """A sample of the env's action space."""
        return np.asarray(env.action_space.sample(), dtype=np.float32)


class OracleAgent:
    """Moves straight towards the true optimum of a virtual testbed, as far as a_max allows.

    It reads the simulation's hidden state, so it exists for tests and as an upper bound, not as a method.
    """

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The straight step towards the optimum, clipped to ±1 (a_max)."""
        inner = env.unwrapped
        if not isinstance(inner, FiberCouplingEnv) or not isinstance(inner.bench, VirtualBench):
            raise TypeError("the oracle needs a FiberCouplingEnv on a virtual testbed")
        distance = inner.bench.optimum_steps() - inner.bench.true_positions_steps()
        return np.clip(distance / inner.a_max, -1.0, 1.0).astype(np.float32)
