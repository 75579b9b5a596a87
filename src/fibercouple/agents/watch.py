"""A residual agent that watches itself while it learns on the table: never worse than its aligner, with confidence.

Of every ``train.watch_every_episodes`` training episodes, one is a test of the agent (its deterministic policy,
with the deferring rule of :func:`~fibercouple.agents.residual.defers`) and one a test of the aligner alone (no
correction); the others explore. Every move of every episode is a transition of the table, so the tests are learnt
from as well. Over the last ``train.watch_window`` tests of each, when the agent reaches the goal less often than
the aligner with confidence (a one-sided two-proportion test at :data:`WORSE_Z`), the exploring episodes make the
aligner's moves, until the agent reaches the goal at least as often as the aligner again. The step log's events
and the progress line say when, and the progress line shows both tests' figures: the agent's own, not the
exploring policy's.

The moves are replaced where Stable-Baselines3 chooses them (``_sample_action``), so that the replay buffer holds
the move that was made.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from fibercouple.agents.residual import defers

#: One-sided z of "the agent reaches the goal less often than the aligner" (90 % confidence).
WORSE_Z = 1.2816
#: Tests of each before the comparison is made.
MIN_TESTS = 5


def worse_with_confidence(agent: list[bool], aligner: list[bool], z: float = WORSE_Z) -> bool:
    """Whether the agent's success rate is below the aligner's at one-sided confidence ``z`` (pooled z-test)."""
    na, nb = len(agent), len(aligner)
    if na < MIN_TESTS or nb < MIN_TESTS:
        return False
    pa, pb = sum(agent) / na, sum(aligner) / nb
    pooled = (sum(agent) + sum(aligner)) / (na + nb)
    spread = math.sqrt(pooled * (1 - pooled) * (1 / na + 1 / nb))
    if spread == 0:
        return pa < pb
    return (pb - pa) / spread > z


class WatchCallback(BaseCallback):
    """See the module docstring.

    :param every_episodes: a block of episodes holding one test of each (at least 3: one explores).
    :param window: the tests of each the comparison is made over.
    :param defer: the deferring rule of the agent's tests, and its margin.
    :param event: logs an event (kind, message) in the run's log and shows it.
    :param show: takes the tests' figures for the progress line (:meth:`status`) after each test.
    """

    def __init__(
        self,
        model: OffPolicyAlgorithm,
        every_episodes: int,
        window: int,
        defer: tuple[str, float],
        event: Callable[[str, str], None],
        show: Callable[[str], None] = lambda status: None,
    ) -> None:
        """See the class docstring."""
        super().__init__()
        if every_episodes < 3:
            raise ValueError(f"train.watch_every_episodes={every_episodes}: expected 3 or more (or 0: off)")
        self.every_episodes, self.window, self.defer, self.event, self.show = every_episodes, window, defer, event, show
        self.episode = 0
        self.agent_tests: deque[tuple[bool, int]] = deque(maxlen=window)  # (reached, moves)
        self.aligner_tests: deque[tuple[bool, int]] = deque(maxlen=window)
        self.fallen_back = False
        self._moves = 0
        self._install(model)

    # -- what each episode is ------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """This episode's: ``agent`` (a test), ``aligner`` (a test) or ``explore`` (``aligner`` when fallen back)."""
        place = self.episode % self.every_episodes
        if place == 1:
            return "agent"
        if place == self.every_episodes - 1:
            return "aligner"
        return "aligner" if self.fallen_back else "explore"

    def _install(self, model: OffPolicyAlgorithm) -> None:
        chosen = model._sample_action  # the one place an off-policy learner picks its move

        def sample(learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
            action, buffer_action = chosen(learning_starts, action_noise, n_envs)
            mode = self.mode
            if mode == "aligner":
                return np.zeros_like(action), np.zeros_like(buffer_action)
            if mode == "agent":
                obs = np.asarray(model._last_obs, np.float32)  # the observations the moves are for
                test, _ = model.predict(obs, deterministic=True)
                test = np.asarray(test, np.float32)
                for k in range(len(test)):
                    if defers(model, obs[k], test[k], *self.defer):
                        test[k] = 0.0
                return test, model.policy.scale_action(test)
            return action, buffer_action

        model._sample_action = sample  # type: ignore[method-assign]
        excluded = model._excluded_save_params

        def not_saved() -> list[str]:  # the hook lives with the run, never in its model.zip
            return [*excluded(), "_sample_action", "_excluded_save_params"]

        model._excluded_save_params = not_saved  # type: ignore[method-assign]

    # -- state ---------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The tests so far and whether the agent is fallen back, for a checkpoint."""
        return {
            "episode": self.episode,
            "agent_tests": [list(t) for t in self.agent_tests],
            "aligner_tests": [list(t) for t in self.aligner_tests],
            "fallen_back": self.fallen_back,
            "moves": self._moves,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's :meth:`state_dict`."""
        self.episode = int(state["episode"])
        self.agent_tests.extend((bool(r), int(m)) for r, m in state["agent_tests"])
        self.aligner_tests.extend((bool(r), int(m)) for r, m in state["aligner_tests"])
        self.fallen_back = bool(state["fallen_back"])
        self._moves = int(state.get("moves", 0))

    # -- figures -------------------------------------------------------------------------------------------------
    def status(self) -> str:
        """The tests' figures for the progress line ('' before the first test of each)."""
        if not self.agent_tests or not self.aligner_tests:
            return ""
        text = f"tests: agent {_rate(self.agent_tests)}, aligner {_rate(self.aligner_tests)}"
        return text + (" — acting as the aligner" if self.fallen_back else "")

    # -- hooks ---------------------------------------------------------------------------------------------------
    def _on_step(self) -> bool:
        self._moves += 1
        if not bool(self.locals["dones"][0]):
            return True
        reached = self.locals["infos"][0].get("outcome") == "goal"
        place = self.episode % self.every_episodes
        if place == 1:
            self.agent_tests.append((reached, self._moves))
        elif place == self.every_episodes - 1:
            self.aligner_tests.append((reached, self._moves))
        self.episode += 1
        self._moves = 0
        self._judge()
        self.show(self.status())
        return True

    def _judge(self) -> None:
        agent = [r for r, _ in self.agent_tests]
        aligner = [r for r, _ in self.aligner_tests]
        if not self.fallen_back and worse_with_confidence(agent, aligner):
            self.fallen_back = True
            self.event(
                "watch",
                f"the agent is below its aligner on this table ({self.status()}): its exploring episodes make the "
                "aligner's moves until its tests are as good again",
            )
        elif self.fallen_back and agent and aligner and np.mean(agent) >= np.mean(aligner):
            self.fallen_back = False
            self.event("watch", f"the agent is as good as its aligner again ({self.status()}): it explores again")


def _rate(tests: deque[tuple[bool, int]]) -> str:
    reached = [m for r, m in tests if r]
    moves = f", median {np.median(reached):.0f} moves" if reached else ""
    return f"{len(reached)}/{len(tests)}{moves}"
