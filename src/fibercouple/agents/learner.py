"""How many gradient updates an env step buys, and when they run.

On the table a step is ≈ 1.3 s of motion and a gradient update of the paper's networks ≈ 10 ms on one core: a
learner that waits for the motors is idle 99 % of the time. Two learners:

* ``sync`` — Stable-Baselines3's own loop: ``train.updates_per_step`` updates after every env step (its
  ``gradient_steps``), reproducible from the seed; the right one for the testbed, where a step costs nothing.
* ``async`` — :class:`LearnWhileMoving`: the env step (the move, on the table) runs in a worker thread while the
  caller's thread runs updates, as many as fit in the move, at least ``train.min_updates_per_step`` (the step
  waits for them) and at most ``train.max_updates_per_step``. The next action is chosen after the step returns, so
  it always comes from whole updates of the actor, never a half-written one. SB3 has no such mode (its issue
  #715); this builds it on its public split between collecting (``VecEnv.step_async`` / ``step_wait``) and
  learning (``model.train``), without changing its algorithms: the model's own ``gradient_steps`` is set to 0.

A stop (Ctrl-C, SIGTERM, the emergency stop) never waits for a batch: the signal handler stops the motors through
the guard at once, the move in the worker fails with :class:`~fibercouple.errors.EmergencyStopError`, and the
learner ends after the update in progress (≈ 10 ms).
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from fibercouple.config import Config
from fibercouple.errors import ConfigError


@dataclass
class LearnerStats:
    """What the learner did during one env step.

    :param updates: gradient updates run while the step was in flight (or waited for).
    :param learn_s: wall time spent in those updates (s).
    :param wait_s: wall time spent waiting for the bench once the updates were done (s).
    """

    updates: int = 0
    learn_s: float = 0.0
    wait_s: float = 0.0

    def as_info(self) -> dict[str, float]:
        """The figures as plain data, for ``info["learner"]`` and the step log."""
        return {"updates": self.updates, "learn_s": self.learn_s, "wait_s": self.wait_s}


def learner_kwargs(cfg: Config, model_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``model_kwargs`` with the model's own updates per step set by ``cfg.train``.

    ``updates_per_step`` becomes SB3's ``gradient_steps`` (synchronous); the asynchronous learner runs the updates
    itself, so the model's ``gradient_steps`` is 0.
    """
    kwargs = dict(model_kwargs)
    if cfg.train.learner == "async":
        kwargs["gradient_steps"] = 0
        kwargs["train_freq"] = 1
    elif cfg.train.updates_per_step is not None:
        kwargs["gradient_steps"] = cfg.train.updates_per_step
        kwargs["train_freq"] = 1
    return kwargs


class LearnWhileMoving(VecEnvWrapper):
    """A one-env VecEnv whose ``step_wait`` runs gradient updates while the step is in flight in a worker thread.

    :param venv: the training VecEnv (one env).
    :param min_updates: updates per step the step waits for (once learning has started).
    :param max_updates: updates per step at most, however long the move.
    """

    def __init__(self, venv: VecEnv, min_updates: int, max_updates: int) -> None:
        super().__init__(venv)
        if not 0 <= min_updates <= max_updates or max_updates < 1:
            raise ValueError(f"updates per step: expected 0 ≤ min ({min_updates}) ≤ max ({max_updates}), max ≥ 1")
        self.min_updates = min_updates
        self.max_updates = max_updates
        self.model: OffPolicyAlgorithm | None = None
        self.last = LearnerStats()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bench-step")
        self._in_flight: Future[VecEnvStepReturn] | None = None

    @property
    def reset_infos(self) -> list[dict[str, Any]]:
        """The wrapped env's: what its last resets reported (the episode log and the goal schedule read them)."""
        return self.venv.reset_infos

    @reset_infos.setter
    def reset_infos(self, value: list[dict[str, Any]]) -> None:
        # VecEnv.__init__ gives every wrapper a list of its own, which no reset would ever fill: keep the env's.
        pass

    def attach(self, model: BaseAlgorithm) -> None:
        """Learn for ``model`` (its replay buffer, its networks) from the next step on."""
        if not isinstance(model, OffPolicyAlgorithm):  # check_settings refuses async for the others
            raise ConfigError(f"train.learner='async' needs an off-policy algorithm; {type(model).__name__} is not")
        self.model = model

    def reset(self) -> Any:
        """Reset the env (in this thread: no update runs during a reset)."""
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        """Start the step in the worker thread and return at once."""
        self._in_flight = self._worker.submit(self.venv.step, actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Run updates until the step is done (within the bounds), then return its result with ``info["learner"]``."""
        future = self._in_flight
        if future is None:
            raise RuntimeError("step_wait() without step_async()")
        self._in_flight = None
        stats = LearnerStats()
        if self._ready_to_learn():
            assert self.model is not None
            while stats.updates < self.max_updates:
                if future.done() and (stats.updates >= self.min_updates or future.exception() is not None):
                    break
                start = time.perf_counter()
                self.model.train(gradient_steps=1, batch_size=self.model.batch_size)
                stats.learn_s += time.perf_counter() - start
                stats.updates += 1
            # Collecting runs the policy in evaluation mode (batch norm, dropout); train() left it in training mode.
            self.model.policy.set_training_mode(False)
        start = time.perf_counter()
        obs, rewards, dones, infos = future.result()  # the step's own error (a stop, a device fault) is raised here
        stats.wait_s = time.perf_counter() - start
        self.last = stats
        for info in infos:
            info["learner"] = stats.as_info()
        return obs, rewards, dones, infos

    def _ready_to_learn(self) -> bool:
        # As SB3 decides before its own updates: past learning_starts, and a batch's worth of transitions stored.
        model = self.model
        if model is None or model.replay_buffer is None:
            return False
        return model.num_timesteps > 0 and model.num_timesteps > model.learning_starts

    def close(self) -> None:
        """Close the env and the worker thread."""
        self._worker.shutdown(wait=True)
        self.venv.close()
