"""Training on one screen: open the run's log, build the envs and the model, start it, the callbacks, learn.

A run lives in one folder (:mod:`fibercouple.store.run_dir`). It writes a checkpoint every
``train.checkpoint_every_steps`` steps and when it stops; ``resume=True`` continues from the latest checkpoint with
the same step count, replay buffer, env and reset state, goal schedule and random states, so a run interrupted by
Ctrl-C (or killed) goes on as if nothing had happened, losing at most the steps since the last checkpoint.
"""

from __future__ import annotations

import errno
import signal
import sqlite3
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import HParam, configure

from fibercouple.agents.callbacks import (
    StopRequest,
    TrainingInterrupted,
)
from fibercouple.agents.checkpoint import (
    CheckpointInfo,
    RunCheckpointer,
    clean_incomplete,
    find_checkpoint,
    list_checkpoints,
    load_replay_buffers,
    read_checkpoint,
    set_random_states,
)
from fibercouple.agents.kind import agent_kind
from fibercouple.agents.learner import LearnWhileMoving, learner_kwargs
from fibercouple.agents.model_loading import load_algorithm
from fibercouple.agents.progress import Reporter
from fibercouple.agents.registry import (
    AlgorithmSpec,
    check_settings,
    get_algorithm,
    model_kwargs,
    policy_for,
    resolved_hyperparameters,
)
from fibercouple.agents.run_callbacks import RunCallbacks
from fibercouple.agents.runlog import RunLog
from fibercouple.agents.sources import RunRef
from fibercouple.agents.start import BufferMarks, StartFrom, start_model
from fibercouple.agents.training_envs import TrainingEnvs
from fibercouple.config import Config
from fibercouple.env.fiber_env import FiberCouplingEnv
from fibercouple.env.goals import make_goal_schedule
from fibercouple.errors import BenchError, ConfigError, EmergencyStopError, RunAbortedError, RunDirError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import DamagedLogError, StepLog


@dataclass(frozen=True)
class TrainResult:
    """How a call of :func:`train` ended."""

    run_dir: Path
    steps: int
    interrupted: bool
    checkpoint: CheckpointInfo | None
    #: what stopped an interrupted run: the signal's name (``SIGINT``, ``SIGTERM``) or a stop request's reason.
    stopped_by: str = ""


def train(
    cfg: Config,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    init_from: str | RunRef | None = None,
    init_replay: bool = False,
    reporter: Reporter | None = None,
    stop: StopRequest | None = None,
    on_event: Callable[[str, str], None] | None = None,
) -> TrainResult:
    """Train ``cfg.agent.algo`` for ``cfg.train.total_steps`` steps (in total, over all resumes).

    What a new run starts from besides ``init_from`` is in the configuration (``train.demos``, ``train.prior``),
    so a resumed run and a study's runs see it too.

    :param run_dir: the run folder (default: ``runs/<algo>-<time>``); with ``resume``, the run to continue.
    :param init_from: ``RUN`` or ``RUN:STEP``: start from that checkpoint's learned state (``init_replay``: and
        its replay buffer).
    :param reporter: the progress display (default: a bar on a terminal, lines otherwise).
    :param stop: a stop request shared with the caller (the signal handlers set it).
    :param on_event: also told every event of the benches (laser pauses, retries, stops): an alerter's.
    """
    # Everything that can be refused is refused here, before a run folder exists or anything moves.
    recipe = _ModelRecipe.of(cfg)
    total, rounded = on_policy_total_steps(cfg)
    if rounded is not None:
        cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"total_steps": total})})
    start = StartFrom() if resume else StartFrom.of(cfg, init_from, init_replay)
    opened = _open_run(cfg, run_dir, resume, recipe.kwargs)
    if rounded is not None:
        opened.notes.append(rounded)
    try:
        reporter = reporter or Reporter(cfg.train.total_steps, opened.start_step, cfg.train.progress_interval_s)
        log = RunLog(StepLog(opened.run.steplog_path), reporter, relay=on_event)
        return _train_in(opened, cfg, recipe, start, log, stop or StopRequest())
    finally:
        opened.run.release()


def _train_in(
    opened: _OpenedRun, cfg: Config, recipe: _ModelRecipe, start: StartFrom, log: RunLog, stop: StopRequest
) -> TrainResult:
    try:
        for note in opened.notes:
            log.event("note", note, opened.start_step)
        envs = TrainingEnvs.build(cfg, log)
        try:
            stop.stoppers.extend(envs.guard_stops())
            model, state = _build_model(cfg, recipe, envs, opened, log)
            callbacks = RunCallbacks(cfg, recipe.spec, model, envs, opened.run, log, stop)
            if state is not None:
                callbacks.load_state_dict(state["callbacks"])
                set_random_states(model, state["random"])  # after load(), which reseeds everything
                if not callbacks.start.complete:  # stopped during its demonstrations: they go on
                    start = StartFrom.of(cfg)
            elif cfg.train.tensorboard:
                _record_hyperparameters(model, opened.run)
            return _learn(cfg, model, envs, callbacks, log, stop, start)
        finally:
            envs.close()  # first: closing the table may still report (a stop that failed) to the log
    finally:
        log.close()


def _check_device(device: str) -> None:
    # A device that is not there would make SB3 fall back to the CPU without a word.
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"agent.device={device!r}: torch finds no CUDA device on this machine; use 'auto' or 'cpu'")
    if device == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("agent.device='mps': this machine has no Apple GPU (MPS); use 'auto' or 'cpu'")


def on_policy_total_steps(cfg: Config) -> tuple[int, str | None]:
    """The steps an algorithm really trains, and a sentence when that is more than ``train.total_steps``.

    An on-policy algorithm ends ``learn`` only after a whole rollout of ``n_steps`` steps.
    """
    spec = get_algorithm(cfg.agent.algo)
    if spec.off_policy:
        return cfg.train.total_steps, None
    n_steps = int(cfg.agent.hyperparameters.get("n_steps", spec.n_steps or 1))
    total = -(-cfg.train.total_steps // n_steps) * n_steps
    if total == cfg.train.total_steps:
        return total, None
    return total, (
        f"train.total_steps={cfg.train.total_steps} becomes {total}: {cfg.agent.algo} collects n_steps = {n_steps} "
        "steps per update and stops only after a whole rollout"
    )


# -- 1. the model's recipe and the run folder ---------------------------------------------------------------------
@dataclass(frozen=True)
class _ModelRecipe:
    """The algorithm and the keyword arguments its model is built with (hyperparameters, learner, prior buffer)."""

    spec: AlgorithmSpec
    kwargs: dict[str, Any]

    @classmethod
    def of(cls, cfg: Config) -> _ModelRecipe:
        """Refuse what the algorithm cannot do (the registry's rules), then the model's keyword arguments."""
        check_settings(cfg)
        _check_device(cfg.agent.device)
        # The learner sets the model's own updates per step (train.prior, the replay buffer's class: model_kwargs).
        return cls(get_algorithm(cfg.agent.algo), learner_kwargs(cfg, model_kwargs(cfg)))


@dataclass(frozen=True)
class _OpenedRun:
    """A run folder locked for this process, the checkpoint to continue from, and sentences about what was found."""

    run: RunDir
    checkpoint: CheckpointInfo | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def start_step(self) -> int:
        return self.checkpoint.step if self.checkpoint else 0


def default_run_dir(cfg: Config, root: Path = Path("runs")) -> Path:
    """``runs/<algo>-<date>-<time>``."""
    return root / f"{cfg.agent.algo}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


def _open_run(cfg: Config, run_dir: str | Path | None, resume: bool, model_kwargs: dict[str, Any]) -> _OpenedRun:
    """A new run folder, or the interrupted one and its newest intact checkpoint; locked for this process.

    A run that never wrote a checkpoint starts again from step 0, with its saved configuration on ``resume``. The
    list holds sentences for the user about what was found (a reused folder, a damaged checkpoint skipped).
    """
    hyperparameters = resolved_hyperparameters(cfg.agent, cfg.n_axes, model_kwargs)
    if not resume:
        run = RunDir.create(run_dir or default_run_dir(cfg), cfg, hyperparameters)
        return _OpenedRun(run, None, [run.note] if run.note else [])
    if run_dir is None:
        raise RunDirError("resume needs the run folder")
    run = RunDir.open(run_dir)
    run.acquire()
    try:
        notes: list[str] = []
        logged = _logged_steps(run, notes)
        if not run.has_checkpoint() and logged:
            raise RunDirError(
                f"{run.path} has {logged} logged steps but no checkpoint to continue from (its checkpoints/ folder "
                "is empty or gone): resuming would overwrite that history. Start a new run (--out NEW); this "
                "folder stays as it is"
            )
        if not run.has_checkpoint():
            run.clear_history()
            run.write(cfg, hyperparameters)
            return _OpenedRun(
                run,
                None,
                [
                    f"{run.path} has no checkpoint yet (its start failed or it was stopped before its first one): "
                    "starting it from step 0 with its saved configuration"
                ],
            )
        checkpoint = find_checkpoint(
            run.checkpoints_dir, on_damaged=lambda sentence: notes.append(f"warning: {sentence}")
        )
        if logged == 0 and checkpoint.step > 0:  # (None: a damaged log, set aside and said so)
            notes.append(
                f"warning: the step log {run.steplog_path} holds no steps though the checkpoint is at step "
                f"{checkpoint.step} (the file was emptied or replaced): its history is lost; it goes on from there"
            )
        if checkpoint.step >= cfg.train.total_steps:
            more = "" if checkpoint.step > cfg.train.total_steps else " already"
            raise RunDirError(
                f"nothing to do: {run.path} has{more} trained {checkpoint.step} steps and train.total_steps is "
                f"{cfg.train.total_steps}; give --steps above {checkpoint.step} to train it further"
            )
        clean_incomplete(run.checkpoints_dir)
    except BaseException:
        run.release()
        raise
    return _OpenedRun(run, checkpoint, notes)


def _logged_steps(run: RunDir, notes: list[str]) -> int | None:
    """The steps the run's log holds; a damaged log is set aside (kept, with a note): None."""
    try:
        return run.logged_steps()
    except DamagedLogError as err:
        aside = run.set_log_aside()
        notes.append(f"warning: {err}. It is kept as {aside}; a new log starts at the checkpoint's step")
        return None


# -- 3. the model -------------------------------------------------------------------------------------------------
def _build_model(
    cfg: Config, recipe: _ModelRecipe, envs: TrainingEnvs, opened: _OpenedRun, log: RunLog
) -> tuple[BaseAlgorithm, dict[str, Any] | None]:
    """A fresh model, or the checkpoint's with its buffer and env states (then also the checkpoint's state).

    Either way it is attached to the asynchronous learner (if any), logs to the run's TensorBoard folder, and is
    where the run's log takes its step count from.
    """
    checkpoint = opened.checkpoint
    state: dict[str, Any] | None = None
    if checkpoint is None:
        model = recipe.spec.cls(
            policy_for(cfg.agent), envs.train, seed=cfg.seed, device=cfg.agent.device, verbose=0, **recipe.kwargs
        )
        agent_kind(cfg).start(model)
        envs.unwrapped.set_goal(make_goal_schedule(cfg).goal_at(0))  # before learn() resets for the first episode
    else:
        model = load_algorithm(cfg, checkpoint.path / "model.zip", envs.train)
        meta, state = read_checkpoint(checkpoint)
        buffer = getattr(model, "replay_buffer", None)
        if isinstance(buffer, ReplayBuffer) and meta.get("replay_buffer"):
            load_replay_buffers(buffer, checkpoint.path)
        envs.load_states(state)
        assert log.steplog is not None
        moved, first, last = log.steplog.set_aside_after(
            checkpoint.step, f"the run resumed from {checkpoint.path.name}, which does not cover them"
        )
        log.event("resume", f"resumed from {checkpoint.path.name}", checkpoint.step, show=False)
        if moved:
            log.event(
                "note",
                f"note: the step log held {moved} steps after the checkpoint ({first}–{last}); they are kept in "
                f"{opened.run.steplog_path}, table set_aside_steps (with their episodes and evaluations), and the run "
                f"goes on from step {checkpoint.step}",
                checkpoint.step,
            )
    if isinstance(envs.train, LearnWhileMoving):
        envs.train.attach(model)
    log.step = lambda: int(model.num_timesteps)
    model.set_logger(configure(str(opened.run.tensorboard_dir), ["tensorboard"] if cfg.train.tensorboard else []))
    return model, state


def _record_hyperparameters(model: BaseAlgorithm, run: RunDir) -> None:
    values = run.hyperparameters()
    scalars = {k: v for k, v in values.items() if isinstance(v, int | float | str | bool)}
    model.logger.record("hparams", HParam(scalars, {"fibercouple/normalized_return": 0.0}))


# -- 5. learn, and what happens when it stops ---------------------------------------------------------------------
class _StartSafePoints:
    """The safe points of the start (:func:`~fibercouple.agents.start.start_model`): the end of each episode.

    Each is remembered (the env states, where the buffers end) and checkpointed when ``every_steps`` have passed
    since the last checkpoint (the first always: a run stopped in its first demonstration resumes too); a stop
    request ends the run there. After a failed step, :meth:`cut` takes the episode cut short out of the buffers, so
    that the checkpoint of the last safe point holds what it held then.
    """

    def __init__(
        self, model: BaseAlgorithm, checkpointer: RunCheckpointer, stop: StopRequest, every_steps: int
    ) -> None:
        """See the class docstring."""
        self.model, self.checkpointer, self.stop, self.every_steps = model, checkpointer, stop, every_steps
        self.marks = BufferMarks(model)
        self.active = True

    def __call__(self) -> None:
        step = int(self.model.num_timesteps)
        self.checkpointer.snapshot()
        self.marks.mark()
        if self.stop.requested:
            self.checkpointer.save_if_new(step)
            raise TrainingInterrupted(self.stop.reason)
        last = self.checkpointer.last_step
        if last is None or (self.every_steps > 0 and step - last >= self.every_steps):
            self.checkpointer.save()

    def cut(self) -> None:
        if self.active:
            self.marks.cut()


def _learn(
    cfg: Config,
    model: BaseAlgorithm,
    envs: TrainingEnvs,
    callbacks: RunCallbacks,
    log: RunLog,
    stop: StopRequest,
    start: StartFrom,
) -> TrainResult:
    run = callbacks.run
    if cfg.train.eval_every_steps and envs.eval is None:
        log.line(
            "no evaluation during training on the table (it would move the same mirrors); evaluate "
            f"checkpoints afterwards with: fibercouple evaluate {run.path}"
        )
    resume_hint = f"Continue with:\n  fibercouple train --resume {run.path}"
    safe_points = _StartSafePoints(model, callbacks.checkpointer, stop, cfg.train.checkpoint_every_steps)
    try:
        # The handlers are in place before the line that promises them: a signal right after it is a safe stop.
        with _stop_on_signals(stop):
            if not callbacks.start.complete:
                callbacks.fine_tune = callbacks.fine_tune or start.init_from is not None
                start_model(model, envs.train_single, cfg, start, log, callbacks.start, safe_points)
                callbacks.started()
            safe_points.active = False
            if get_algorithm(cfg.agent.algo).off_policy:
                callbacks.guide_actor(cfg, model)
            remaining = cfg.train.total_steps - model.num_timesteps
            log.line(
                f"training {cfg.agent.algo} in {run.path} from step {model.num_timesteps} to {cfg.train.total_steps} "
                f"(goal {envs.unwrapped.goal:.3f}, seed {cfg.seed}); Ctrl-C stops safely"
            )
            if remaining > 0:
                model.learn(
                    remaining, callback=callbacks.all, reset_num_timesteps=False, log_interval=callbacks.log_interval
                )
        if callbacks.evaluation is not None and callbacks.evaluation.last_step != model.num_timesteps:
            callbacks.evaluation.evaluate(int(model.num_timesteps))  # the final model is always evaluated
        return TrainResult(run.path, int(model.num_timesteps), False, callbacks.checkpointer.save())
    except TrainingInterrupted as why:
        last = find_checkpoint(run.checkpoints_dir)
        log.line(
            f"stopped ({why}) at step {last.step}; checkpoint written. {_table_state(envs.unwrapped)}{resume_hint}"
        )
        return TrainResult(run.path, int(model.num_timesteps), True, last, str(why))
    except BenchError as err:
        # A step failed half way. The model and buffer are as at the last safe point, and so is the env state
        # saved with them: the failed step never happened, as far as the run is concerned.
        safe_points.cut()
        saved = callbacks.checkpointer.save_last_safe_point()
        where = f"checkpoint at step {saved.step}" if saved else "no checkpoint yet"
        if isinstance(err, EmergencyStopError) and stop.requested:
            log.line(
                f"stopped ({stop.reason}): every axis was stopped; {where}. {_table_state(envs.unwrapped)}{resume_hint}"
            )
            return TrainResult(run.path, int(model.num_timesteps), True, saved, stop.reason)
        log.event("error", str(err), int(model.num_timesteps), show=False)
        raise RunAbortedError(
            f"{err}\n{where}. {_table_state(envs.unwrapped)}After fixing the cause, continue with: "
            f"fibercouple train --resume {run.path}"
        ) from err
    except (OSError, sqlite3.OperationalError) as err:
        if not _is_disk_failure(err, run.path):
            raise
        complete = list_checkpoints(run.checkpoints_dir)
        kept = f"its last checkpoint is step {complete[-1].step}" if complete else "it has no checkpoint yet"
        raise RunAbortedError(
            f"{_disk_sentence(err)} at step {model.num_timesteps}: what was being written there was not kept, and "
            f"{run.path} holds what it held before ({kept}). {_table_state(envs.unwrapped)}Free some space, then "
            f"continue with: fibercouple train --resume {run.path}"
        ) from err
    finally:
        model.logger.close()


def _is_disk_failure(err: OSError | sqlite3.OperationalError, run: Path) -> bool:
    """A write into the run folder failed (a full disk, a quota, a file system gone read-only)."""
    if isinstance(err, sqlite3.OperationalError):
        return "disk" in str(err)  # "database or disk is full", "disk I/O error"
    if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
        return True
    return err.filename is not None and Path(err.filename).resolve().is_relative_to(run.resolve())


def _disk_sentence(err: OSError | sqlite3.OperationalError) -> str:
    if isinstance(err, sqlite3.OperationalError):
        return f"the step log could not be written ({err})"
    where = f" ({err.filename})" if err.filename else ""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk is full{where}"
    return f"the run folder could not be written{where}: {err.strerror or err}"


@contextmanager
def _stop_on_signals(stop: StopRequest) -> Iterator[None]:
    """Ctrl-C and SIGTERM request a stop: the guards stop every axis at once, the run checkpoints and exits."""

    def handler(signum: int, frame: FrameType | None) -> None:
        if stop.requested:  # a second Ctrl-C: the user insists
            raise KeyboardInterrupt
        stop.request(signal.Signals(signum).name)

    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not in the main thread: signals stay with the caller
        previous = {}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _table_state(env: FiberCouplingEnv) -> str:
    """One sentence on where the axes were left (for the real table; the virtual one needs no such care)."""
    if env.config.bench.kind == "virtual":
        return ""
    try:
        positions = env.guard.positions_steps().tolist()
    except Exception:  # the controller that failed may not answer this either; the error above says why
        return "The axis positions could not be read back. "
    return f"The axes stand at {dict(zip(env.guard.axis_names, positions, strict=True))} (steps). "
