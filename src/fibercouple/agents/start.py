"""What a new run starts from, parsed and checked once before anything moves, then done once before it learns.

In this order, each optional:

1. ``--init-from RUN[:STEP]``: another run's learned state (weights, target networks, optimisers, entropy
   coefficient), with ``--init-replay`` its replay buffer too (:mod:`fibercouple.agents.transfer`);
2. ``train.demos``: demonstrations at the head of the replay buffer — ``NAME:EPISODES`` of an aligner on the training
   bench (table steps), or ``RUN[:STEP]``, another run's logged transitions up to that step (not new table steps)
   (:mod:`fibercouple.agents.demonstrations`);
3. ``train.prior``: prior data in a buffer of its own, mixed into every batch (:mod:`fibercouple.agents.prior`).

All three take the grammar of :mod:`fibercouple.agents.sources`. A resumed run has done all of this already: its
checkpoint holds the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer

from fibercouple.agents.checkpoint import CheckpointInfo
from fibercouple.agents.demonstrations import (
    Demonstrations,
    RecordedDemonstrations,
    collect_demonstrations,
    load_recorded_demonstrations,
)
from fibercouple.agents.prior import fill_prior
from fibercouple.agents.runlog import RunLog
from fibercouple.agents.sources import RunRef, Source, load_aligner, parse_source
from fibercouple.agents.transfer import check_init_source, initialise_from
from fibercouple.config import Config
from fibercouple.env.fiber_env import layout_difference
from fibercouple.errors import ConfigError


@dataclass(frozen=True)
class StartFrom:
    """What a new run starts from (see the module docstring); :meth:`of` parses and checks it."""

    init_from: RunRef | None = None
    init_replay: bool = False
    demos: Source | None = None
    #: ``init_from``'s configuration and checkpoint, found (and verified) once, and what was said on the way.
    init_source: tuple[Config, CheckpointInfo] | None = None
    init_warnings: tuple[str, ...] = ()

    @classmethod
    def of(cls, cfg: Config, init_from: str | RunRef | None = None, init_replay: bool = False) -> StartFrom:
        """Parse ``init_from`` and ``cfg.train.demos`` / ``prior``; refuse what cannot serve ``cfg``, naming it."""
        if init_replay and init_from is None:
            raise ConfigError("--init-replay takes the replay buffer of --init-from's run: give --init-from RUN too")
        ref = RunRef.parse(init_from) if isinstance(init_from, str) else init_from
        warnings: list[str] = []
        source = None if ref is None else check_init_source(cfg, ref, warnings.append)
        for text in cfg.train.prior:
            _check_run_source(
                cfg, parse_source(text, "train.prior"), "train.prior", "its transitions mean other observations"
            )
        demos = None if cfg.train.demos is None else parse_source(cfg.train.demos, "train.demos")
        if demos is not None:
            _check_run_source(cfg, demos, "train.demos", "its observations cannot be rebuilt for this run")
        return cls(ref, init_replay, demos, source, tuple(warnings))


def _check_run_source(cfg: Config, source: Source, setting: str, what: str) -> None:
    # The same shape may mean other numbers: another run's data is compared by the settings of its observations.
    if source.run is None:
        return
    differs = layout_difference(cfg, source.run.open().config())
    if differs is not None:
        raise ConfigError(f"{setting} {source.text!r}: that run had {differs}; {what}")


@dataclass(frozen=True)
class Started:
    """What :func:`start_model` did that the training loop must know.

    :param episodes: the demonstration and prior episodes run on the bench (the agent's are numbered after them).
    :param keep_first: the entries at the head of the replay buffer that a cleared buffer keeps (demonstrations).
    """

    episodes: int = 0
    keep_first: int = 0


def start_model(model: BaseAlgorithm, env: gym.Env, cfg: Config, start: StartFrom, log: RunLog) -> Started:
    """Do what ``start`` says to the new ``model`` on the training ``env`` (unwrapped of its vector env)."""
    if start.init_from is not None and start.init_source is not None:
        for message in start.init_warnings:
            log.event("warning", f"--init-from: {message}")
        initialise_from(model, cfg, start.init_from, start.init_source, start.init_replay, log)
    demo_episodes, keep_first = 0, 0
    if start.demos is not None:
        if start.demos.aligner is not None:
            aligner = load_aligner(start.demos.aligner, cfg, cfg.seed)
            demos = Demonstrations(aligner, start.demos.episodes, start.demos.aligner)
            demo_episodes = collect_demonstrations(model, env, demos, log, seed=cfg.seed).episodes
        else:
            assert start.demos.run is not None
            recorded = RecordedDemonstrations(start.demos.run.path, start.demos.run.step)
            load_recorded_demonstrations(model, env, cfg, recorded, log)
        buffer = getattr(model, "replay_buffer", None)
        keep_first = int(buffer.pos) if isinstance(buffer, ReplayBuffer) else 0
    prior_episodes = 0
    if cfg.train.prior:
        prior_episodes = fill_prior(model, env, cfg, log, seed=cfg.seed if start.demos is None else None)
    return Started(demo_episodes + prior_episodes, keep_first)
