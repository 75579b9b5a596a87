"""What a new run starts from, parsed and checked once before anything moves, then done once before it learns.

In this order, each optional:

1. ``--init-from RUN[:STEP]``: another run's learned state (weights, target networks, optimisers, entropy
   coefficient), with ``--init-replay`` its replay buffer too (:mod:`fibercouple.agents.transfer`);
2. ``train.demos``: demonstrations at the head of the replay buffer — ``NAME:EPISODES`` of an aligner on the training
   bench (table steps), or ``RUN[:STEP]``, another run's logged transitions up to that step (not new table steps)
   (:mod:`fibercouple.agents.demonstrations`);
3. ``train.prior``: prior data in a buffer of its own, mixed into every batch (:mod:`fibercouple.agents.prior`).

All three take the grammar of :mod:`fibercouple.agents.sources`. The end of every demonstration or prior episode is a
safe point (:class:`StartProgress`): a start stopped or failed half way is resumed where it stopped. A resumed run
whose start was complete has done all of this already: its checkpoint holds the result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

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
from fibercouple.agents.kind import agent_kind
from fibercouple.agents.prior import add_prior_run, prior_buffer_of
from fibercouple.agents.residual import residual_difference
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
            refused = None if demos.run is None else agent_kind(cfg).demonstrations_refused(demos.text)
            if refused is not None:
                raise ConfigError(refused)
            _check_run_source(cfg, demos, "train.demos", "its observations cannot be rebuilt for this run")
        return cls(ref, init_replay, demos, source, tuple(warnings))


def _check_run_source(cfg: Config, source: Source, setting: str, what: str) -> None:
    # The same shape may mean other numbers: another run's data is compared by the settings of its observations.
    if source.run is None:
        return
    theirs = source.run.open().config()
    differs = layout_difference(cfg, theirs) or residual_difference(cfg, theirs)
    if differs is not None:
        raise ConfigError(f"{setting} {source.text!r}: that run had {differs}; {what}")


@dataclass
class StartProgress:
    """How far the start of a run got; it is saved with every checkpoint taken during the start.

    The start's safe points are the end of each demonstration or prior episode (and the moment before the first):
    a Ctrl-C, a SIGTERM or a device fault during the start leaves a checkpoint of the last one, and ``--resume``
    goes on from there with the episodes that are left.

    :param stages: per stage (``init``, ``demos``, ``prior[i]``): the episodes done (1 for one that moves nothing).
    :param episodes: the episodes run on the bench so far (the agent's are numbered after them).
    :param keep_first: the entries at the head of the replay buffer that a cleared buffer keeps (demonstrations).
    :param complete: everything is done: the agent learns.
    """

    stages: dict[str, int] = field(default_factory=dict)
    episodes: int = 0
    keep_first: int = 0
    complete: bool = False

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint saves."""
        return {
            "stages": dict(self.stages),
            "episodes": self.episodes,
            "keep_first": self.keep_first,
            "complete": self.complete,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any] | None) -> StartProgress:
        """The progress a checkpoint saved (None: one written after the start, by a version that did not say)."""
        if state is None:
            return cls(complete=True)
        return cls(dict(state["stages"]), int(state["episodes"]), int(state["keep_first"]), bool(state["complete"]))

    def done(self, stage: str) -> int:
        """The episodes of ``stage`` done so far."""
        return self.stages.get(stage, 0)

    def count(self, stage: str, bench_episode: bool = True) -> None:
        """One more episode (or the whole of a stage that moves nothing) of ``stage`` is done."""
        self.stages[stage] = self.done(stage) + 1
        self.episodes += bench_episode


class BufferMarks:
    """Where the replay buffers (online and prior) of a model end at a safe point, to cut what came after."""

    def __init__(self, model: BaseAlgorithm) -> None:
        """See the class docstring."""
        buffer = getattr(model, "replay_buffer", None)
        prior = getattr(buffer, "prior", None)
        self._buffers = [b for b in (buffer, prior) if isinstance(b, ReplayBuffer)]
        self._marks = [(0, False)] * len(self._buffers)

    def mark(self) -> None:
        """Remember where each buffer ends now."""
        self._marks = [(int(b.pos), bool(b.full)) for b in self._buffers]

    def cut(self) -> None:
        """Forget every transition added since :meth:`mark` (an episode cut short by a stop or a fault)."""
        for buffer, (pos, full) in zip(self._buffers, self._marks, strict=True):
            buffer.pos, buffer.full = pos, full


def start_model(
    model: BaseAlgorithm,
    env: gym.Env,
    cfg: Config,
    start: StartFrom,
    log: RunLog,
    progress: StartProgress,
    safe_point: Callable[[], None] = lambda: None,
) -> None:
    """Do what ``start`` says to ``model`` on the training ``env`` (unwrapped of its vector env), from ``progress``.

    :param progress: what is done already (a fresh one for a new run), brought up to date as the stages end.
    :param safe_point: called before the bench episodes and after each (the trainer checkpoints, or stops, there).
    """
    if not progress.done("init"):
        if start.init_from is not None and start.init_source is not None:
            for message in start.init_warnings:
                log.event("warning", f"--init-from: {message}")
            initialise_from(model, cfg, start.init_from, start.init_source, start.init_replay, log, env)
        progress.count("init", bench_episode=False)
    demos = start.demos
    if demos is not None and progress.done("demos") < (demos.episodes if demos.aligner is not None else 1):
        if demos.aligner is not None:
            _run_episodes(model, env, cfg, demos, "demos", progress, log, safe_point)
        else:
            assert demos.run is not None
            recorded = RecordedDemonstrations(demos.run.path, demos.run.step)
            load_recorded_demonstrations(model, env, cfg, recorded, log)
            progress.count("demos", bench_episode=False)
        buffer = getattr(model, "replay_buffer", None)
        progress.keep_first = int(buffer.pos) if isinstance(buffer, ReplayBuffer) else 0
    for index, text in enumerate(cfg.train.prior):
        stage, source = f"prior[{index}]", parse_source(text, "train.prior")
        if source.aligner is not None:
            if progress.done(stage) < source.episodes:
                _run_episodes(model, env, cfg, source, stage, progress, log, safe_point)
        elif not progress.done(stage):
            assert source.run is not None
            add_prior_run(prior_buffer_of(model), source.run, text, log)
            progress.count(stage, bench_episode=False)
    progress.complete = True


def _run_episodes(
    model: BaseAlgorithm,
    env: gym.Env,
    cfg: Config,
    source: Source,
    stage: str,
    progress: StartProgress,
    log: RunLog,
    safe_point: Callable[[], None],
) -> None:
    """The episodes of an aligner that ``stage`` has left, each followed by a safe point."""
    assert source.aligner is not None
    prior = stage != "demos"

    def episode_done() -> None:
        progress.count(stage)
        safe_point()

    safe_point()  # before the first of them moves anything
    collect_demonstrations(
        model,
        env,
        Demonstrations(load_aligner(source.aligner, cfg, cfg.seed), source.episodes, source.aligner),
        log,
        seed=cfg.seed if progress.episodes == 0 else None,  # the run's first reset; a resume restores the env
        buffer=prior_buffer_of(model).prior if prior else None,
        label="prior" if prior else "demo",
        already=progress.done(stage),
        first_episode=progress.episodes,
        on_episode=episode_done,
    )
