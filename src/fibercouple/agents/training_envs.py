"""The envs of a training run: the one the model learns on, on its own and wrapped for SB3, and the evaluation env."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from fibercouple.agents.checkpoint import (
    set_env_state,
)
from fibercouple.agents.kind import agent_kind
from fibercouple.agents.learner import LearnWhileMoving
from fibercouple.agents.runlog import RunLog
from fibercouple.config import Config
from fibercouple.env.fiber_env import FiberCouplingEnv, fiber_env, make_env
from fibercouple.episodes.evaluation import IN_TRAINING_EVAL_SEED_OFFSET


def make_train_env(cfg: Config, on_event: Callable[[str, str], None] | None = None) -> tuple[VecEnv, gym.Env]:
    """The training env: bench → guard → env → TimeLimit (→ residual) → Monitor, in a one-env DummyVecEnv.

    A residual agent (``agent.residual``) learns on :class:`~fibercouple.agents.residual.ResidualEnv`: the aligner's
    proposal in the observation, the agent's action a correction to it.
    """
    single = Monitor(agent_kind(cfg).wrap(make_env(cfg, on_event=on_event)))
    return DummyVecEnv([lambda: single]), single


def make_eval_env(cfg: Config, on_event: Callable[[str, str], None] | None = None) -> gym.Env:
    """A separate env for the evaluations during training, seeded apart from the training env, at the final goal."""
    env = make_env(cfg, on_event=on_event)
    env.reset(seed=cfg.seed + IN_TRAINING_EVAL_SEED_OFFSET)
    fiber_env(env).set_goal(cfg.env.p_goal)
    return env


@dataclass
class TrainingEnvs:
    """The training env (as the model sees it, and on its own) and, on the virtual testbed, the evaluation env."""

    train: VecEnv
    train_single: gym.Env
    eval: gym.Env | None

    @classmethod
    def build(cls, cfg: Config, log: RunLog) -> TrainingEnvs:
        """The envs of ``cfg``, their bench events to ``log``."""
        # On a real table an evaluation env would drive the same mirrors as the training env and break its
        # episodes: there, checkpoints are evaluated afterwards with `fibercouple evaluate`.
        evaluate = cfg.train.eval_every_steps > 0 and cfg.bench.kind == "virtual"
        train_env, single = make_train_env(cfg, log.bench_event)
        if cfg.train.learner == "async":
            train_env = LearnWhileMoving(train_env, cfg.train.min_updates_per_step, cfg.train.max_updates_per_step)
        try:
            return cls(train_env, single, make_eval_env(cfg, log.bench_event) if evaluate else None)
        except BaseException:
            train_env.close()
            raise

    @property
    def unwrapped(self) -> FiberCouplingEnv:
        """The training env itself, under its wrappers."""
        return fiber_env(self.train_single)

    def guard_stops(self) -> list[Callable[[], None]]:
        """What stops each env's axes at once (Ctrl-C, SIGTERM)."""
        envs = [self.unwrapped] + ([] if self.eval is None else [fiber_env(self.eval)])
        return [env.guard.stop for env in envs]

    def load_states(self, state: dict[str, Any]) -> None:
        """The envs as a checkpoint left them."""
        set_env_state(self.train_single, state["train_env"])
        if self.eval is not None and state["eval_env"] is not None:
            set_env_state(self.eval, state["eval_env"])

    def close(self) -> None:
        """Close the envs (and their benches)."""
        self.train.close()
        if self.eval is not None:
            self.eval.close()
