"""Training, top to bottom: open the run, build the envs and the model, the callbacks, learn, handle a failure.

A run lives in one folder (:mod:`fibercouple.store.run_dir`). It writes a checkpoint every
``train.checkpoint_every_steps`` steps and when it stops; ``resume=True`` continues from the latest checkpoint with
the same step count, replay buffer, env and reset state, goal schedule and random states, so a run interrupted by
Ctrl-C (or killed) goes on as if nothing had happened, losing at most the steps since the last checkpoint.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import HParam, configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from fibercouple.agents.callbacks import (
    CheckpointCallback,
    EpisodeLogCallback,
    EvaluationCallback,
    GoalScheduleCallback,
    LearnerStatsCallback,
    ProgressCallback,
    StopRequest,
    StopRequestCallback,
    TrainingInterrupted,
)
from fibercouple.agents.checkpoint import (
    CheckpointInfo,
    clean_incomplete,
    env_state,
    find_checkpoint,
    list_checkpoints,
    load_replay_buffers,
    read_checkpoint,
    set_env_state,
    set_random_states,
    write_checkpoint,
)
from fibercouple.agents.demonstrations import (
    Demonstrations,
    RecordedDemonstrations,
    collect_demonstrations,
    load_recorded_demonstrations,
)
from fibercouple.agents.evaluation import IN_TRAINING_EVAL_SEED_OFFSET
from fibercouple.agents.learner import LearnWhileMoving, learner_kwargs
from fibercouple.agents.prior import fill_prior, parse_prior, prior_buffer_kwargs
from fibercouple.agents.progress import Reporter
from fibercouple.agents.registry import (
    AlgorithmSpec,
    build_kwargs,
    get_algorithm,
    policy_for,
    resolved_hyperparameters,
)
from fibercouple.agents.transfer import check_init_source, initialise_from, load_algorithm
from fibercouple.config import Config
from fibercouple.env.fiber_env import FiberCouplingEnv, fiber_env, make_env
from fibercouple.env.goals import make_goal_schedule
from fibercouple.errors import BenchError, ConfigError, EmergencyStopError, RunAbortedError, RunDirError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog

EnvStates = tuple[dict[str, Any], dict[str, Any] | None]


@dataclass(frozen=True)
class TrainResult:
    """How a call of :func:`train` ended."""

    run_dir: Path
    steps: int
    interrupted: bool
    checkpoint: CheckpointInfo | None


def train(
    cfg: Config,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    init_from: str | None = None,
    init_replay: bool = False,
    reporter: Reporter | None = None,
    stop: StopRequest | None = None,
    demos: Demonstrations | RecordedDemonstrations | None = None,
    aligners: Callable[[str], Any] | None = None,
) -> TrainResult:
    """Train ``cfg.agent.algo`` for ``cfg.train.total_steps`` steps (in total, over all resumes).

    :param run_dir: the run folder (default: ``runs/<algo>-<time>``); with ``resume``, the run to continue.
    :param init_from: ``RUN`` or ``RUN:STEP``: start from that checkpoint's learned state (``init_replay``: and
        its replay buffer).
    :param reporter: the progress display (default: a bar on a terminal, lines otherwise).
    :param stop: a stop request shared with the caller (the signal handlers set it).
    :param demos: episodes of an aligner (table steps), or another run's transitions, put into the replay buffer
        first (a new run only).
    :param aligners: builds an aligner from its name, for the ``NAME:EPISODES`` entries of ``train.prior``.
    """
    stop = stop if stop is not None else StopRequest()
    spec = get_algorithm(cfg.agent.algo)
    # Refuses bad hyperparameters before anything moves; the learner sets the model's own updates per step.
    model_kwargs = learner_kwargs(cfg, build_kwargs(cfg.agent, cfg.n_axes))
    if cfg.train.prior:
        for text in cfg.train.prior:
            parse_prior(text)  # a bad source is refused before anything moves
        model_kwargs.update(prior_buffer_kwargs(cfg.train.prior_fraction, cfg.train.prior_size))
    if init_from is not None and not resume:
        check_init_source(cfg, init_from)  # before a run folder exists
    if demos is not None and not spec.off_policy:
        raise ConfigError(f"--demos needs an off-policy algorithm with a replay buffer; {cfg.agent.algo} has none")
    run, checkpoint, notes = _open_run(cfg, run_dir, resume, model_kwargs)
    try:
        return _train_in(
            run, checkpoint, notes, cfg, spec, model_kwargs, init_from, init_replay, reporter, stop, demos, aligners
        )
    finally:
        run.release()


def _train_in(
    run: RunDir,
    checkpoint: CheckpointInfo | None,
    notes: list[str],
    cfg: Config,
    spec: AlgorithmSpec,
    model_kwargs: dict[str, Any],
    init_from: str | None,
    init_replay: bool,
    reporter: Reporter | None,
    stop: StopRequest,
    demos: Demonstrations | RecordedDemonstrations | None,
    aligners: Callable[[str], Any] | None = None,
) -> TrainResult:
    steplog = StepLog(run.steplog_path)
    reporter = reporter or Reporter(
        cfg.train.total_steps, checkpoint.step if checkpoint else 0, cfg.train.progress_interval_s
    )
    for note in notes:
        reporter.line(note)
        steplog.log_event(checkpoint.step if checkpoint else 0, "note", note)
    events = _BenchEvents(steplog, reporter)
    try:
        envs = _TrainingEnvs.build(cfg, events.record)
    except BaseException:
        steplog.close()
        reporter.close()
        raise
    stop.stoppers.extend(envs.guard_stops())
    try:
        model, state = _build_model(cfg, spec, envs, model_kwargs, checkpoint, steplog)
        if isinstance(envs.train, LearnWhileMoving):
            envs.train.attach(model)  # type: ignore[arg-type]  # async needs an off-policy model (config check)
        if init_from is not None and checkpoint is None:
            initialise_from(model, cfg, init_from, init_replay, steplog)
        events.model = model
        model.set_logger(configure(str(run.tensorboard_dir), ["tensorboard"] if cfg.train.tensorboard else []))
        demonstrated = None
        if isinstance(demos, RecordedDemonstrations) and checkpoint is None:
            demonstrated = load_recorded_demonstrations(model, envs.train_single, cfg, demos, steplog, reporter.line)
        elif isinstance(demos, Demonstrations) and checkpoint is None:
            peak = cfg.train.normalization_peak_power
            demonstrated = collect_demonstrations(
                model,
                envs.train_single,
                demos,
                steplog,
                lambda goal: envs.unwrapped.max_return(goal=goal, peak_power=peak),
                reporter.line,
                seed=cfg.seed,
            )
        prior_episodes = 0
        if cfg.train.prior and checkpoint is None:
            peak = cfg.train.normalization_peak_power
            prior_episodes = fill_prior(
                model,
                envs.train_single,
                cfg.train.prior,
                steplog,
                lambda goal: envs.unwrapped.max_return(goal=goal, peak_power=peak),
                reporter.line,
                aligners,
                cfg.seed if demonstrated is None else None,
            )
        callbacks = _Callbacks.build(cfg, spec, model, envs, run, steplog, reporter, stop)
        demo_episodes = demonstrated.episodes if isinstance(demos, Demonstrations) and demonstrated else 0
        if demo_episodes + prior_episodes:
            callbacks.episodes.episode = demo_episodes + prior_episodes  # the agent's episodes are numbered after them
        if demonstrated is not None:
            callbacks.goals.keep_first = int(model.replay_buffer.pos)  # type: ignore[attr-defined]
        if state is not None:
            callbacks.load_state_dict(state["callbacks"])
            set_random_states(model, state["random"])  # after load(), which reseeds everything
        elif cfg.train.tensorboard:
            _record_hyperparameters(model, run)
        return _learn(cfg, model, envs, callbacks, run, reporter, stop, checkpoint)
    finally:
        envs.close()  # first: closing the table may still report (a stop that failed) to the log
        steplog.close()
        reporter.close()


# -- 1. the run folder --------------------------------------------------------------------------------------------
def default_run_dir(cfg: Config, root: Path = Path("runs")) -> Path:
    """``runs/<algo>-<date>-<time>``."""
    return root / f"{cfg.agent.algo}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


def _open_run(
    cfg: Config, run_dir: str | Path | None, resume: bool, model_kwargs: dict[str, Any]
) -> tuple[RunDir, CheckpointInfo | None, list[str]]:
    """A new run folder, or the interrupted one and its newest intact checkpoint; locked for this process.

    A run that never wrote a checkpoint starts again from step 0, with its saved configuration on ``resume``. The
    list holds sentences for the user about what was found (a reused folder, a damaged checkpoint skipped).
    """
    hyperparameters = resolved_hyperparameters(cfg.agent, cfg.n_axes, model_kwargs)
    if not resume:
        run = RunDir.create(run_dir or default_run_dir(cfg), cfg, hyperparameters)
        return run, None, [run.note] if run.note else []
    if run_dir is None:
        raise RunDirError("resume needs the run folder")
    run = RunDir.open(run_dir)
    run.acquire()
    try:
        if not run.has_checkpoint():
            run.clear_history()
            run.write(cfg, hyperparameters)
            return (
                run,
                None,
                [
                    f"{run.path} has no checkpoint yet (its start failed or it was stopped before its first one): "
                    "starting it from step 0 with its saved configuration"
                ],
            )
        notes: list[str] = []
        checkpoint = find_checkpoint(run.checkpoints_dir, on_damaged=notes.append)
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
    return run, checkpoint, notes


# -- 2. the envs --------------------------------------------------------------------------------------------------
def make_train_env(cfg: Config, on_event: Callable[[str, str], None] | None = None) -> VecEnv:
    """The training env: bench → guard → env → TimeLimit → Monitor, in a one-env DummyVecEnv."""
    return DummyVecEnv([lambda: Monitor(make_env(cfg, on_event=on_event))])


def make_eval_env(cfg: Config, on_event: Callable[[str, str], None] | None = None) -> gym.Env:
    """A separate env for the evaluations during training, seeded apart from the training env, at the final goal."""
    env = make_env(cfg, on_event=on_event)
    env.reset(seed=cfg.seed + IN_TRAINING_EVAL_SEED_OFFSET)
    fiber_env(env).set_goal(cfg.env.p_goal)
    return env


@dataclass
class _TrainingEnvs:
    """The training env and, on the virtual testbed, the evaluation env."""

    train: VecEnv
    eval: gym.Env | None

    @classmethod
    def build(cls, cfg: Config, on_event: Callable[[str, str], None]) -> _TrainingEnvs:
        # On a real table an evaluation env would drive the same mirrors as the training env and break its
        # episodes: there, checkpoints are evaluated afterwards with `fibercouple evaluate`.
        evaluate = cfg.train.eval_every_steps > 0 and cfg.bench.kind == "virtual"
        train_env = make_train_env(cfg, on_event)
        if cfg.train.learner == "async":
            train_env = LearnWhileMoving(train_env, cfg.train.min_updates_per_step, cfg.train.max_updates_per_step)
        try:
            return cls(train_env, make_eval_env(cfg, on_event) if evaluate else None)
        except BaseException:
            train_env.close()
            raise

    @property
    def train_single(self) -> gym.Env:
        env: gym.Env = self.train.envs[0]  # type: ignore[attr-defined]
        return env

    @property
    def unwrapped(self) -> FiberCouplingEnv:
        return fiber_env(self.train_single)

    def guard_stops(self) -> list[Callable[[], None]]:
        envs = [self.unwrapped] + ([] if self.eval is None else [fiber_env(self.eval)])
        return [env.guard.stop for env in envs]

    def states(self) -> EnvStates:
        return env_state(self.train_single), None if self.eval is None else env_state(self.eval)

    def load_states(self, state: dict[str, Any]) -> None:
        set_env_state(self.train_single, state["train_env"])
        if self.eval is not None and state["eval_env"] is not None:
            set_env_state(self.eval, state["eval_env"])

    def close(self) -> None:
        self.train.close()
        if self.eval is not None:
            self.eval.close()


class _BenchEvents:
    """Where the benches report pauses, retries and stops: the progress display and the step log."""

    def __init__(self, steplog: StepLog, reporter: Reporter) -> None:
        self.steplog, self.reporter = steplog, reporter
        self.model: BaseAlgorithm | None = None

    def record(self, kind: str, message: str) -> None:
        self.reporter.line(message)
        self.steplog.log_event(0 if self.model is None else int(self.model.num_timesteps), kind, message)


# -- 3. the model -------------------------------------------------------------------------------------------------
def _build_model(
    cfg: Config,
    spec: AlgorithmSpec,
    envs: _TrainingEnvs,
    model_kwargs: dict[str, Any],
    checkpoint: CheckpointInfo | None,
    steplog: StepLog,
) -> tuple[BaseAlgorithm, dict[str, Any] | None]:
    """A fresh model, or the checkpoint's with its buffer and env states (then also the checkpoint's state)."""
    if checkpoint is None:
        policy = policy_for(cfg.agent)
        model = spec.cls(policy, envs.train, seed=cfg.seed, device=cfg.agent.device, verbose=0, **model_kwargs)
        envs.unwrapped.set_goal(make_goal_schedule(cfg).goal_at(0))  # before learn() resets for the first episode
        return model, None
    model = load_algorithm(cfg, checkpoint.path / "model.zip", envs.train)
    meta, state = read_checkpoint(checkpoint)
    if isinstance(getattr(model, "replay_buffer", None), ReplayBuffer) and meta.get("replay_buffer"):
        load_replay_buffers(model.replay_buffer, checkpoint.path)  # type: ignore[attr-defined]
    envs.load_states(state)
    steplog.truncate_after(checkpoint.step)
    steplog.log_event(checkpoint.step, "resume", f"resumed from {checkpoint.path.name}")
    return model, state


def load_model(
    run: RunDir, step: int | None = None, env: VecEnv | None = None, on_damaged: Callable[[str], None] | None = None
) -> tuple[BaseAlgorithm, int]:
    """The model of ``run`` at checkpoint ``step`` (the newest intact one if None), for evaluation or fine-tuning.

    :param on_damaged: receives a sentence for each damaged checkpoint that was skipped.
    """
    info = find_checkpoint(run.checkpoints_dir, step, on_damaged)
    return load_algorithm(run.config(), info.path / "model.zip", env), info.step


def _record_hyperparameters(model: BaseAlgorithm, run: RunDir) -> None:
    values = run.hyperparameters()
    scalars = {k: v for k, v in values.items() if isinstance(v, int | float | str | bool)}
    model.logger.record("hparams", HParam(scalars, {"fibercouple/normalized_return": 0.0}))


# -- 4. checkpoints and callbacks ---------------------------------------------------------------------------------
class RunCheckpointer:
    """Writes the run's checkpoints: the model, its buffer, the env states and the callbacks' states.

    Before each env step of an off-policy algorithm it keeps a snapshot of the env states, so that a step that
    fails half way (a device error) is saved as if it never happened.
    """

    def __init__(
        self,
        run: RunDir,
        model: BaseAlgorithm,
        envs: _TrainingEnvs,
        steplog: StepLog,
        keep: int,
        callbacks_state: Callable[[], dict[str, Any]],
    ) -> None:
        """See the class docstring; ``callbacks_state`` returns the callbacks' states at the time of a save."""
        self.run, self.model, self.envs, self.steplog, self.keep = run, model, envs, steplog, keep
        self.callbacks_state = callbacks_state
        self.last_step: int | None = None
        self._snapshot: EnvStates | None = None

    def save(self, env_states: EnvStates | None = None) -> CheckpointInfo:
        """Write a checkpoint of the current state (with ``env_states`` taken earlier, if given)."""
        info = write_checkpoint(
            self.run.checkpoints_dir,
            self.model,
            self.envs.train,
            self.envs.eval,
            self.callbacks_state(),
            self.keep,
            env_states,
        )
        self.steplog.log_event(info.step, "checkpoint", info.path.name)
        self.last_step = info.step
        return info

    def save_if_new(self, step: int) -> None:
        """Write a checkpoint unless one was written at ``step``."""
        if step != self.last_step:
            self.save()

    def snapshot(self) -> None:
        """Remember the env states of this safe point."""
        self._snapshot = self.envs.states()

    def save_last_safe_point(self) -> CheckpointInfo | None:
        """After a step failed half way: a checkpoint of the last safe point, or the latest one written."""
        if self._snapshot is not None:
            return self.save(self._snapshot)
        checkpoints = list_checkpoints(self.run.checkpoints_dir)
        return checkpoints[-1] if checkpoints else None


@dataclass
class _Callbacks:
    """The callbacks of a run, by job; :attr:`all` is what ``learn`` gets."""

    episodes: EpisodeLogCallback
    goals: GoalScheduleCallback
    evaluation: EvaluationCallback | None
    checkpointer: RunCheckpointer
    all: CallbackList

    @classmethod
    def build(
        cls,
        cfg: Config,
        spec: AlgorithmSpec,
        model: BaseAlgorithm,
        envs: _TrainingEnvs,
        run: RunDir,
        steplog: StepLog,
        reporter: Reporter,
        stop: StopRequest,
    ) -> _Callbacks:
        peak = cfg.train.normalization_peak_power
        episodes = EpisodeLogCallback(
            steplog,
            lambda goal: envs.unwrapped.max_return(goal=goal, peak_power=peak),
            tuple(envs.unwrapped.guard.axis_names),
            cfg.train.log_steps,
        )
        goals = GoalScheduleCallback(
            make_goal_schedule(cfg), steplog, cfg.train.replay_on_goal_change == "clear", reporter.line
        )
        evaluation = (
            None
            if envs.eval is None
            else EvaluationCallback(
                envs.eval,
                goals,
                steplog,
                reporter.line,
                cfg.train.eval_every_steps,
                cfg.train.eval_episodes,
                cfg.train.eval_goal,
            )
        )
        callbacks = cls(episodes, goals, evaluation, None, None)  # type: ignore[arg-type]
        callbacks.checkpointer = RunCheckpointer(
            run, model, envs, steplog, cfg.train.keep_checkpoints, callbacks.state_dict
        )
        jobs = [
            episodes,
            goals,
            LearnerStatsCallback(reporter),
            ProgressCallback(reporter, episodes, goals),
            CheckpointCallback(callbacks.checkpointer, cfg.train.checkpoint_every_steps, snapshot=spec.off_policy),
            StopRequestCallback(stop, callbacks.checkpointer, spec.off_policy),
        ]
        callbacks.all = CallbackList(jobs + ([] if evaluation is None else [evaluation]))
        return callbacks

    def state_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes.state_dict(),
            "goals": self.goals.state_dict(),
            "evaluation": None if self.evaluation is None else self.evaluation.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "control" in state:  # checkpoints of version 0.1.0 kept the goal and evaluation state together
            state = {"episodes": state["episodes"], "goals": state["control"], "evaluation": state["control"]}
        self.episodes.load_state_dict(state["episodes"])
        self.goals.load_state_dict(state["goals"])
        if self.evaluation is not None and state["evaluation"] is not None:
            self.evaluation.load_state_dict(state["evaluation"])


# -- 5. learn, and what happens when it stops ---------------------------------------------------------------------
def _learn(
    cfg: Config,
    model: BaseAlgorithm,
    envs: _TrainingEnvs,
    callbacks: _Callbacks,
    run: RunDir,
    reporter: Reporter,
    stop: StopRequest,
    checkpoint: CheckpointInfo | None,
) -> TrainResult:
    if cfg.train.eval_every_steps and envs.eval is None:
        reporter.line(
            "no evaluation during training on the table (it would move the same mirrors); evaluate "
            f"checkpoints afterwards with: fibercouple evaluate {run.path}"
        )
    reporter.line(
        f"training {cfg.agent.algo} in {run.path} from step {model.num_timesteps} to {cfg.train.total_steps} "
        f"(goal {envs.unwrapped.goal:.3f}, seed {cfg.seed}); Ctrl-C stops safely"
    )
    remaining = cfg.train.total_steps - model.num_timesteps
    resume_hint = f"Continue with:\n  fibercouple train --resume {run.path}"
    try:
        if remaining > 0:
            with _stop_on_signals(stop):
                model.learn(remaining, callback=callbacks.all, reset_num_timesteps=False, log_interval=4)
        if callbacks.evaluation is not None and callbacks.evaluation.last_step != model.num_timesteps:
            callbacks.evaluation.evaluate(int(model.num_timesteps))  # the final model is always evaluated
        return TrainResult(run.path, int(model.num_timesteps), False, callbacks.checkpointer.save())
    except TrainingInterrupted as why:
        last = find_checkpoint(run.checkpoints_dir)
        reporter.line(
            f"stopped ({why}) at step {last.step}; checkpoint written. {_table_state(envs.unwrapped)}{resume_hint}"
        )
        return TrainResult(run.path, int(model.num_timesteps), True, last)
    except BenchError as err:
        # A step failed half way. The model and buffer are as at the last safe point, and so is the env state
        # saved with them: the failed step never happened, as far as the run is concerned.
        saved = callbacks.checkpointer.save_last_safe_point()
        where = f"checkpoint at step {saved.step}" if saved else "no checkpoint yet"
        if isinstance(err, EmergencyStopError) and stop.requested:
            reporter.line(
                f"stopped ({stop.reason}): every axis was stopped; {where}. {_table_state(envs.unwrapped)}{resume_hint}"
            )
            return TrainResult(run.path, int(model.num_timesteps), True, saved)
        callbacks.checkpointer.steplog.log_event(int(model.num_timesteps), "error", str(err))
        raise RunAbortedError(
            f"{err}\n{where}; {_table_state(envs.unwrapped)}after fixing the cause, continue with: "
            f"fibercouple train --resume {run.path}"
        ) from err
    finally:
        model.logger.close()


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
