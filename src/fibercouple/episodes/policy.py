"""What picks the next move: the :class:`Policy`, and the scripted policies (baselines, test oracles).

A trained agent (:class:`fibercouple.agents.policies.ModelPolicy`), an aligner (:class:`fibercouple.aligners.Aligner`)
and the scripted policies below are all policies: the episode loop (:func:`fibercouple.episodes.run_episode`) calls
``begin_episode(info)`` after each reset, ``act(obs, env)`` for each move and ``observe(info)`` after it. Only
``act`` must be written; the hooks do nothing unless a policy learns from what the table shows.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.virtual import VirtualBench
from fibercouple.env.fiber_env import FiberCouplingEnv


class Policy(ABC):
    """Anything that chooses the next move: a trained model, an aligner or a scripted policy."""

    #: How the policy is named in tables, logs and file names.
    name: str = ""
    #: What made it: ``agent`` (a trained model), ``aligner`` or ``scripted``.
    kind: str = "scripted"

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        """The observation shape it needs (None: it takes any, as it does not read the observation)."""
        return None

    def fits(self, env: gym.Env) -> str | None:
        """Why the policy cannot act in ``env`` (its observation has another shape), or None where it can."""
        shape = self.observation_shape
        if shape is None or env.observation_space.shape == shape:
            return None
        return (
            f"{self.name or 'the agent'} observes shape {shape}, this configuration gives {env.observation_space.shape}"
        )

    def begin_episode(self, info: dict[str, Any]) -> None:  # noqa: B027 - a hook: nothing to do by default
        """A reset ended: ``info`` holds the settled power, the counters and the goal."""

    @abstractmethod
    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The action for observation ``obs`` in ``env``, in [-1, 1] per axis (units of a_max)."""

    def observe(self, info: dict[str, Any]) -> None:  # noqa: B027 - a hook: nothing to do by default
        """A move ended: ``info`` holds what the table showed."""

    def episode_figures(self) -> dict[str, Any]:
        """What the policy counts of the episode that ends (a residual agent: its moves and those it deferred)."""
        return {}


class HoldPolicy(Policy):
    """Never moves."""

    name = "hold"

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """Zeros: no axis moves."""
        return np.zeros(env.action_space.shape or (), dtype=np.float32)


class RandomPolicy(Policy):
    """Uniform random actions from the env's (seeded) action space."""

    name = "random"

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """A sample of the env's action space."""
        return np.asarray(env.action_space.sample(), dtype=np.float32)


class OraclePolicy(Policy):
    """Moves straight towards the true optimum of a virtual testbed, as far as a_max allows.

    It reads the simulation's hidden state, so it exists for tests and as an upper bound, not as a method.
    """

    name = "oracle"

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The straight step towards the optimum, clipped to ±1 (a_max)."""
        inner = env.unwrapped
        if not isinstance(inner, FiberCouplingEnv) or not isinstance(inner.bench, VirtualBench):
            raise TypeError("the oracle needs a FiberCouplingEnv on a virtual testbed")
        distance = inner.bench.optimum_steps() - inner.bench.true_positions_steps()
        return np.clip(distance / inner.a_max, -1.0, 1.0).astype(np.float32)


#: The scripted policies by the name ``fibercouple rollout --policy`` takes.
SCRIPTED: dict[str, type[Policy]] = {"random": RandomPolicy, "hold": HoldPolicy}
