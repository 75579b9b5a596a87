"""One grammar for what a run starts from, and for the policy a command runs.

* A **run reference** is ``RUN`` or ``RUN:STEP``: a run folder, and a checkpoint step (the newest intact one when no
  step is given). ``--init-from``, ``evaluate``, ``compare``, ``hold`` and the run entries below take it.
* A **source** is ``NAME:EPISODES`` (that many episodes of the aligner ``NAME`` on the training bench: table steps)
  or a run reference (data another run recorded: not new table steps). ``train.demos`` and ``train.prior`` take it.
* A **policy** is a run reference (its trained agent, acting deterministically) or an aligner's name:
  :func:`load_policy`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fibercouple.agents.checkpoint import PREFIX
from fibercouple.agents.conditions import agent_test_conditions
from fibercouple.agents.kind import agent_kind
from fibercouple.agents.model_loading import load_model
from fibercouple.agents.policies import ModelPolicy
from fibercouple.agents.residual import (
    ResidualPolicy,
)
from fibercouple.agents.shipped import shipped_agent
from fibercouple.aligners import ALIGNERS, Aligner, make_aligner
from fibercouple.config import Config
from fibercouple.episodes import Policy
from fibercouple.errors import CheckpointError, ConfigError, RunDirError
from fibercouple.store import layout
from fibercouple.store.run_dir import RunDir


@dataclass(frozen=True)
class RunRef:
    """``RUN`` or ``RUN:STEP``: a run folder and, if given, the step of one of its checkpoints."""

    path: Path
    step: int | None = None

    @classmethod
    def parse(cls, text: str | Path) -> RunRef:
        """``RUN:STEP`` when the part after the last colon is a number, else ``RUN``.

        A name of a shipped agent (:mod:`fibercouple.agents.shipped`, e.g. ``pretrained``) is its folder in the
        package, unless a folder of that name exists here.
        """
        head, sep, tail = str(text).rpartition(":")
        path, step = (Path(head), int(tail)) if sep and tail.isdigit() else (Path(text), None)
        shipped = None if path.exists() else shipped_agent(str(path))
        return cls(shipped if shipped is not None else path, step)

    def open(self) -> RunDir:
        """The run folder (refused with a sentence if it is not one)."""
        return RunDir.open(self.path)

    def __str__(self) -> str:
        return str(self.path) if self.step is None else f"{self.path}:{self.step}"


@dataclass(frozen=True)
class Source:
    """One entry of ``train.demos`` or ``train.prior``: aligner episodes, or a run's recorded data."""

    text: str
    aligner: str | None = None
    episodes: int = 0
    run: RunRef | None = None

    @property
    def name(self) -> str:
        """The aligner's name, or the run folder's."""
        return self.aligner if self.aligner is not None else str(self.run)


def parse_source(text: str, setting: str) -> Source:
    """``NAME:EPISODES`` (an aligner) or ``RUN`` / ``RUN:STEP`` (a run folder holding ``config.toml``).

    :param setting: the setting or option the text came from, for the error message.
    """
    head, sep, tail = text.rpartition(":")
    if sep and tail.isdigit() and Path(head).name == head and not Path(head).is_dir():
        if head not in ALIGNERS:
            raise ConfigError(f"{setting} {text!r}: {head!r} is not an aligner; expected one of {', '.join(ALIGNERS)}")
        if int(tail) < 1:
            raise ConfigError(f"{setting} {text!r}: expected at least one episode")
        return Source(text, aligner=head, episodes=int(tail))
    ref = RunRef.parse(text)
    if not (ref.path / layout.CONFIG).is_file():
        raise ConfigError(
            f"{setting} {text!r}: expected NAME:EPISODES (an aligner, e.g. quadratic:20) or a run folder "
            "(RUN or RUN:STEP) holding config.toml"
        )
    return Source(text, run=ref)


def load_agent(
    ref: RunRef | str, deterministic: bool = True, strict: bool = False, table: Config | None = None
) -> ModelPolicy | ResidualPolicy:
    """The trained agent of a run reference: its checkpoint at the step (the newest intact one by default).

    A residual agent comes with its aligner in the state the checkpoint saved, unless the agent learned on a family
    of tables (then its aligner starts new: :func:`~fibercouple.agents.residual.aligner_state_carries`). With
    ``table`` (the test conditions) the aligner is told that table's widths and mounts' play, as an aligner there is.

    When the newest checkpoint is damaged, the newest intact one is used and the policy's ``notes`` say so, naming
    the damaged file and the step used; with ``strict`` that is refused instead.

    :raises RunDirError: the folder is not a run; :class:`CheckpointError`: it has no usable checkpoint (or, with
        ``strict``, its newest one is damaged).
    """
    ref = RunRef.parse(ref) if isinstance(ref, str) else ref
    try:
        run = ref.open()
    except RunDirError as err:
        raise RunDirError(f"{ref}: {err}") from None
    skipped: list[str] = []
    model, step = load_model(run, ref.step, on_damaged=skipped.append)
    notes = []
    if skipped:
        if strict:
            raise CheckpointError(
                f"{'; '.join(skipped)}. --strict: refused (the newest intact checkpoint of {run.path} is of step "
                f"{step})"
            )
        notes.append(f"{'; '.join(skipped)}. {run.path}: using the checkpoint of step {step}, the newest intact one")
    name = f"{run.path.name}@{step}"
    cfg = run.config()
    checkpoint = run.checkpoints_dir / f"{PREFIX}{step:09d}"
    policy = agent_kind(cfg).policy(model, checkpoint, table, deterministic=deterministic, name=name, step=step)
    policy.notes.extend(notes)
    return policy


def load_agent_under_test(
    ref: str | RunRef,
    config: str | Path | None = None,
    overrides: Iterable[str] = (),
    *,
    strict: bool = False,
    deterministic: bool = True,
) -> tuple[ModelPolicy | ResidualPolicy, Config]:
    """A run's agent and the conditions it is tested in (:func:`~fibercouple.agents.conditions.agent_test_conditions`).

    The conditions are the run's configuration, or ``config`` (a TOML file), with ``overrides`` on top; the agent is
    loaded told that table (its widths, play and deferring rule). Every command that tests or deploys an agent
    (``evaluate``, ``compare``, ``hold``, ``commission``) loads it so.
    """
    ref = RunRef.parse(ref) if isinstance(ref, str) else ref
    try:
        run = ref.open()
    except RunDirError as err:
        raise RunDirError(f"{ref}: {err}") from None
    conditions = agent_test_conditions(run.config(), config, overrides)
    return load_agent(ref, deterministic, strict=strict, table=conditions), conditions


def load_aligner(name: str, cfg: Config, seed: int | None = None) -> Aligner:
    """The aligner ``name``, built with ``cfg`` and seeded with ``seed`` (default ``cfg.seed``)."""
    return make_aligner(cfg, np.random.default_rng(cfg.seed if seed is None else seed), name)


def load_policy(text: str, cfg: Config, seed: int | None = None, deterministic: bool = True) -> Policy:
    """The policy that ``text`` names: a run reference (its agent) or an aligner's name.

    A folder of that name wins over an aligner of that name (a run called ``quadratic``).

    :param cfg: the configuration an aligner is built with (a run's agent brings its own).
    :param seed: the aligner's seed (default ``cfg.seed``).
    :raises ConfigError: ``text`` is neither; :class:`RunDirError` or :class:`CheckpointError` for a damaged run.
    """
    if RunRef.parse(text).path.is_dir():
        return load_agent(text, deterministic, table=cfg)
    if text in ALIGNERS:
        return load_aligner(text, cfg, seed)
    raise ConfigError(f"{text!r} is neither an aligner ({', '.join(ALIGNERS)}) nor a run folder (RUN or RUN:STEP)")
