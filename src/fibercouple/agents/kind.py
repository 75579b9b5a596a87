"""What kind of agent a configuration trains: a plain one, or a residual one over an aligner (``agent.residual``).

Everything that differs between the two is asked of the kind, so that training, checkpoints, the start of a run and
the loading of an agent never test ``agent.residual`` themselves: its observation space, the env it learns on, how
its model starts, whether its actor learns carefully, which demonstrations it can take, and the policy it acts as.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.agents.policies import ModelPolicy
from fibercouple.agents.residual import (
    ALIGNER_STATE_FILE,
    ResidualEnv,
    ResidualMove,
    ResidualPolicy,
    aligner_state_carries,
    make_residual_aligner,
    residual_observation_space,
    start_as_the_aligner,
    told_the_table,
)
from fibercouple.aligners.align import load_state
from fibercouple.config import Config


class PlainAgent:
    """An agent whose action is the move (the paper's)."""

    #: the actor starts from SB3's own updates (a fine-tune aside).
    careful = False

    def __init__(self, cfg: Config) -> None:
        """See the class docstring."""
        self.cfg = cfg

    def observation_space(self, base: gym.spaces.Box) -> gym.spaces.Box:
        """The space the model observes, from the env's."""
        return base

    def wrap(self, env: gym.Env) -> gym.Env:
        """The env the model learns on."""
        return env

    def start(self, model: BaseAlgorithm) -> None:
        """A new model, before its first step."""

    def demonstrations_refused(self, source: str) -> str | None:
        """Why another run's step log cannot be its demonstrations (None: it can)."""
        return None

    def policy(
        self, model: BaseAlgorithm, checkpoint: Path, table: Config | None, *, deterministic: bool, name: str, step: int
    ) -> ModelPolicy | ResidualPolicy:
        """The trained model as a policy, its checkpoint's folder ``checkpoint``, tested under ``table``."""
        return ModelPolicy(model, deterministic=deterministic, name=name, step=step)


class ResidualAgent(PlainAgent):
    """An agent whose action corrects its aligner's proposal (:mod:`fibercouple.agents.residual`)."""

    careful = True  # critics first, the actor at a tenth of their rate: it starts as the aligner and should stay near

    def observation_space(self, base: gym.spaces.Box) -> gym.spaces.Box:
        """The env's observation followed by the proposal."""
        return residual_observation_space(base, self.cfg.n_axes)

    def wrap(self, env: gym.Env) -> gym.Env:
        """The env with the aligner's proposal in the observation and the action a correction to it."""
        return ResidualEnv(env, ResidualMove(make_residual_aligner(self.cfg), self.cfg.agent.residual_scale))

    def start(self, model: BaseAlgorithm) -> None:
        """Its actor's move zero: at step 0 it is the aligner."""
        start_as_the_aligner(model, self.cfg.agent.residual_noise)

    def demonstrations_refused(self, source: str) -> str | None:
        """Another run's step log holds no proposals, which it observes."""
        return (
            f"train.demos {source!r}: a residual agent (agent.residual={self.cfg.agent.residual!r}) observes its "
            "aligner's proposals, which a step log does not hold; give aligner episodes (e.g. quadratic:10) or that "
            "run as train.prior if it was trained with the same residual"
        )

    def policy(
        self, model: BaseAlgorithm, checkpoint: Path, table: Config | None, *, deterministic: bool, name: str, step: int
    ) -> ModelPolicy | ResidualPolicy:
        """The agent and its aligner, as the checkpoint left it (new on a table, after a family of tables).

        The deferring rule is the test's: ``table``'s (the command's config), else the run's.
        """
        cfg = self.cfg
        aligner = make_residual_aligner(cfg if table is None else told_the_table(cfg, table))
        if aligner_state_carries(cfg):
            load_state(aligner, checkpoint / ALIGNER_STATE_FILE, f"{name}:")
        test = (table or cfg).agent
        return ResidualPolicy(
            model,
            ResidualMove(aligner, cfg.agent.residual_scale),
            deterministic=deterministic,
            name=name,
            step=step,
            defer=test.residual_defer,
            defer_margin=test.residual_defer_margin,
        )


def agent_kind(cfg: Config) -> PlainAgent:
    """The kind of agent ``cfg`` trains."""
    return PlainAgent(cfg) if cfg.agent.residual is None else ResidualAgent(cfg)


def is_residual(cfg: Config) -> bool:
    """Whether ``cfg`` trains a residual agent."""
    return isinstance(agent_kind(cfg), ResidualAgent)
