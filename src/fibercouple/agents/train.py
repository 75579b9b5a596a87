"""Training, top to bottom: config, bench, guard, env, model, callbacks, learn — with checkpoints and resume.

A run lives in one folder (:mod:`fibercouple.store.run_dir`). It writes a checkpoint every
``train.checkpoint_every_steps`` steps and when it stops; ``resume=True`` continues from the latest checkpoint with
the same step count, replay buffer, env and reset state, goal schedule and random states, so a run interrupted by
Ctrl-C (or killed) goes on as if nothing had happened, losing at most the steps since the last checkpoint.
"""

from __future__ import annotations

import json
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

from fibercouple.agents.callbacks import EpisodeLogCallback, RunControlCallback, StopRequest, TrainingInterrupted
from fibercouple.agents.checkpoint import (
    CheckpointError,
    CheckpointInfo,
    clean_incomplete,
    env_state,
    find_checkpoint,
    list_checkpoints,
    load_replay_buffer,
    read_checkpoint,
    set_env_state,
    set_random_states,
    write_checkpoint,
)
from fibercouple.agents.progress import Reporter
from fibercouple.agents.registry import build_kwargs, get_algorithm, resolved_hyperparameters
from fibercouple.bench.devices.errors import DeviceError
from fibercouple.bench.laser import LaserTimeoutError
from fibercouple.bench.safety import EmergencyStopError, SafetyLimitError
from fibercouple.config import Config
from fibercouple.env.fiber_env import FiberCouplingEnv, make_env
from fibercouple.env.goals import make_goal_schedule
from fibercouple.env.resets import ResetError
from fibercouple.store.run_dir import RunDir, RunDirError
from fibercouple.store.steplog import StepLog

#: The evaluation env's seed is derived from the run seed, but differs from the training env's.
EVAL_SEED_OFFSET = 1_000_003


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    steps: int
    interrupted: bool
    checkpoint: CheckpointInfo | None


def default_run_dir(cfg: Config, root: Path = Path("runs")) -> Path:
    return root / f"{cfg.agent.algo}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


def make_train_env(cfg: Config) -> VecEnv:
    return DummyVecEnv([lambda: Monitor(make_env(cfg))])


def make_eval_env(cfg: Config) -> gym.Env:
    env = make_env(cfg)
    env.reset(seed=cfg.seed + EVAL_SEED_OFFSET)
    env.unwrapped.set_goal(cfg.env.p_goal)
    return env


def parse_init_from(text: str) -> tuple[Path, int | None]:
    """``RUN`` or ``RUN:STEP``."""
    path, sep, step = text.rpartition(":")
    if sep and step.isdigit():
        return Path(path), int(step)
    return Path(text), None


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


def _load_model(cfg: Config, path: Path, env: VecEnv | None) -> BaseAlgorithm:
    spec = get_algorithm(cfg.agent.algo)
    try:
        # force_reset=False: continue from the saved last observation instead of resetting the env.
        return spec.cls.load(path, env=env, device=cfg.agent.device, force_reset=False)
    except ValueError as err:  # SB3 checks the spaces
        raise CheckpointError(f"the checkpoint {path} does not fit this configuration: {err}") from None


def load_model(run: RunDir, step: int | None = None, env: VecEnv | None = None) -> tuple[BaseAlgorithm, int]:
    """The model of ``run`` at checkpoint ``step`` (latest if None), for evaluation or fine-tuning."""
    info = find_checkpoint(run.checkpoints_dir, step)
    return _load_model(run.config(), info.path / "model.zip", env), info.step


def train(
    cfg: Config,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    init_from: str | None = None,
    init_replay: bool = False,
    reporter: Reporter | None = None,
    stop: StopRequest | None = None,
) -> TrainResult:
    """Train ``cfg.agent.algo`` for ``cfg.train.total_steps`` steps (in total, over all resumes)."""
    stop = stop if stop is not None else StopRequest()
    spec = get_algorithm(cfg.agent.algo)
    n_actions = len(cfg.testbed.axis_names)

    # 1. Run folder: a new one, or the interrupted one with its saved configuration.
    if resume:
        if run_dir is None:
            raise RunDirError("resume needs the run folder")
        run = RunDir.open(run_dir)
        checkpoint: CheckpointInfo | None = find_checkpoint(run.checkpoints_dir)
        clean_incomplete(run.checkpoints_dir)
    else:
        kwargs_check = build_kwargs(cfg.agent, n_actions)  # refuse bad hyperparameters before anything moves
        del kwargs_check
        run = RunDir.create(run_dir or default_run_dir(cfg), cfg, resolved_hyperparameters(cfg.agent, n_actions))
        checkpoint = None
    steplog = StepLog(run.steplog_path)

    # 2. Envs: the training env (bench → guard → env → TimeLimit → Monitor) and a separate evaluation env.
    train_env = make_train_env(cfg)
    # On a real table an evaluation env would drive the same mirrors as the training env and break its episodes:
    # there, checkpoints are evaluated afterwards with `fibercouple evaluate`.
    evaluate_during_training = cfg.train.eval_every_steps > 0 and cfg.bench.kind == "virtual"
    eval_env = make_eval_env(cfg) if evaluate_during_training else None
    unwrapped: FiberCouplingEnv = train_env.envs[0].unwrapped  # type: ignore[attr-defined]
    schedule = make_goal_schedule(cfg)

    # 3. Model: fresh, from a checkpoint of this run, or initialised from another run.
    state: dict[str, Any] | None = None
    if checkpoint is not None:
        model = _load_model(cfg, checkpoint.path / "model.zip", train_env)
        meta, state = read_checkpoint(checkpoint)
        if isinstance(getattr(model, "replay_buffer", None), ReplayBuffer) and meta.get("replay_buffer"):
            load_replay_buffer(model.replay_buffer, checkpoint.path / "replay_buffer.npz")
        set_env_state(train_env.envs[0], state["train_env"])  # type: ignore[attr-defined]
        if eval_env is not None and state["eval_env"] is not None:
            set_env_state(eval_env, state["eval_env"])
        steplog.truncate_after(checkpoint.step)
        steplog.log_event(checkpoint.step, "resume", f"resumed from {checkpoint.path.name}")
    else:
        model = spec.cls(
            "MlpPolicy",
            train_env,
            seed=cfg.seed,
            device=cfg.agent.device,
            verbose=0,
            **build_kwargs(cfg.agent, n_actions),
        )
        if init_from is not None:
            _initialise_from(model, cfg, init_from, init_replay, steplog)
        unwrapped.set_goal(schedule.goal_at(0))  # before learn() resets the env for the first episode

    # 4. Logging and callbacks.
    formats = ["tensorboard"] if cfg.train.tensorboard else []
    model.set_logger(configure(str(run.tensorboard_dir), formats))
    reporter = reporter or Reporter(cfg.train.total_steps, model.num_timesteps, cfg.train.progress_interval_s)

    def on_goal_change(old: float, new: float) -> None:
        buffer = getattr(model, "replay_buffer", None)
        message = f"goal raised from {old:.4f} to {new:.4f}"
        if cfg.train.replay_on_goal_change == "clear" and isinstance(buffer, ReplayBuffer):
            buffer.reset()
            message += "; replay buffer cleared"
        steplog.log_event(model.num_timesteps, "goal_change", message)
        reporter.line(message)

    episodes = EpisodeLogCallback(
        steplog,
        unwrapped_max_return(cfg, unwrapped),
        tuple(cfg.testbed.axis_names),
        cfg.train.log_steps,
        on_goal_change,
    )

    def save(env_states: Any = None) -> CheckpointInfo:
        info = write_checkpoint(
            run.checkpoints_dir,
            model,
            train_env,
            eval_env,
            {"episodes": episodes.state_dict(), "control": control.state_dict()},
            cfg.train.keep_checkpoints,
            env_states,
        )
        steplog.log_event(info.step, "checkpoint", info.path.name)
        return info

    snapshot: dict[str, Any] = {}

    def take_snapshot() -> None:
        snapshot["states"] = (env_state(train_env.envs[0]), None if eval_env is None else env_state(eval_env))

    def on_bench_event(kind: str, message: str) -> None:
        reporter.line(message)
        steplog.log_event(int(model.num_timesteps), kind, message)

    for env in (unwrapped, None if eval_env is None else eval_env.unwrapped):
        if env is not None:
            stop.stoppers.append(env.guard.stop)
            if hasattr(env.bench, "on_event"):
                env.bench.on_event = on_bench_event

    control = RunControlCallback(
        schedule,
        save,
        cfg.train.checkpoint_every_steps,
        stop,
        reporter,
        episodes,
        steplog,
        eval_env,
        cfg.train.eval_every_steps,
        cfg.train.eval_episodes,
        cfg.train.eval_goal,
        off_policy=spec.off_policy,
        snapshot=take_snapshot if spec.off_policy else None,
    )
    if state is not None:
        episodes.load_state_dict(state["callbacks"]["episodes"])
        control.load_state_dict(state["callbacks"]["control"])
        set_random_states(model, state["random"])  # after load(), which reseeds everything
    elif cfg.train.tensorboard:
        hparams = {
            k: v
            for k, v in json.loads(run.hyperparameters_path.read_text()).items()
            if isinstance(v, int | float | str | bool)
        }
        model.logger.record("hparams", HParam(hparams, {"fibercouple/normalized_return": 0.0}))

    # 5. Learn.
    remaining = cfg.train.total_steps - model.num_timesteps
    interrupted = False
    last: CheckpointInfo | None = checkpoint
    if cfg.train.eval_every_steps and not evaluate_during_training:
        reporter.line(
            "no evaluation during training on the table (it would move the same mirrors); evaluate "
            f"checkpoints afterwards with: fibercouple evaluate {run.path}"
        )
    reporter.line(
        f"training {cfg.agent.algo} in {run.path} from step {model.num_timesteps} to {cfg.train.total_steps} "
        f"(goal {unwrapped.goal:.3f}, seed {cfg.seed}); Ctrl-C stops safely"
    )
    try:
        if remaining > 0:
            with _stop_on_signals(stop):
                model.learn(
                    remaining, callback=CallbackList([episodes, control]), reset_num_timesteps=False, log_interval=4
                )
        if eval_env is not None and control.last_eval_step != model.num_timesteps:
            control.evaluate(int(model.num_timesteps))  # the final model is always evaluated
        last = save()
    except TrainingInterrupted as why:
        interrupted = True
        last = find_checkpoint(run.checkpoints_dir)
        reporter.line(
            f"stopped ({why}) at step {last.step}; checkpoint written. {_table_state(unwrapped)}"
            f"Continue with:\n  fibercouple train --resume {run.path}"
        )
    except (EmergencyStopError, DeviceError, LaserTimeoutError, ResetError, SafetyLimitError) as err:
        # A step failed half way. The model and buffer are as at the last safe point, and so is the env state
        # saved with them: the failed step never happened, as far as the run is concerned.
        if "states" in snapshot:
            last = save(snapshot["states"])
        else:
            last = find_checkpoint(run.checkpoints_dir) if list_checkpoints(run.checkpoints_dir) else None
        where = f"checkpoint at step {last.step}" if last else "no checkpoint yet"
        if isinstance(err, EmergencyStopError) and stop.requested:
            interrupted = True
            reporter.line(
                f"stopped ({stop.reason}): every axis was stopped; {where}. {_table_state(unwrapped)}"
                f"Continue with:\n  fibercouple train --resume {run.path}"
            )
        else:
            steplog.log_event(int(model.num_timesteps), "error", str(err))
            raise RunAbortedError(
                f"{err}\n{where}; {_table_state(unwrapped)}after fixing the cause, continue with: "
                f"fibercouple train --resume {run.path}"
            ) from err
    finally:
        reporter.close()
        model.logger.close()
        steplog.close()
        train_env.close()
        if eval_env is not None:
            eval_env.close()
    return TrainResult(run.path, int(model.num_timesteps), interrupted, last)


class RunAbortedError(RuntimeError):
    """Training stopped on an error (device, laser, reset, safety); the message says how to continue."""


def _table_state(env: FiberCouplingEnv) -> str:
    """One sentence on where the axes were left (for the real table; the virtual one needs no such care)."""
    try:
        positions = env.guard.positions_steps().tolist()
    except Exception as err:  # the controller that failed may not answer this either
        return f"The axis positions could not be read ({err}). "
    if env.config.bench.kind == "virtual":
        return ""
    return f"The axes stand at {dict(zip(env.guard.axis_names, positions, strict=True))} (steps). "


def unwrapped_max_return(cfg: Config, env: FiberCouplingEnv) -> Callable[[float], float]:
    """The normaliser of the return for a goal: the paper's maximum return at the configured peak."""
    peak = cfg.train.normalization_peak_power

    def max_return(goal: float) -> float:
        return env.max_return(goal=goal, peak_power=peak)

    return max_return


def _initialise_from(model: BaseAlgorithm, cfg: Config, init_from: str, init_replay: bool, steplog: StepLog) -> None:
    """Copy the weights (and optionally the replay buffer) of another run's checkpoint into ``model``."""
    path, step = parse_init_from(init_from)
    source = RunDir.open(path)
    source_cfg = source.config()
    if source_cfg.agent.algo != cfg.agent.algo:
        raise CheckpointError(
            f"--init-from {init_from}: that run trained {source_cfg.agent.algo}, this one {cfg.agent.algo}; "
            "the weights only fit the same algorithm"
        )
    info = find_checkpoint(source.checkpoints_dir, step)
    other = _load_model(source_cfg, info.path / "model.zip", None)
    if other.observation_space.shape != model.observation_space.shape:
        raise CheckpointError(
            f"--init-from {init_from}: its observations have shape {other.observation_space.shape}, this run's "
            f"{model.observation_space.shape} (check env.history_length and the env.obs_* flags)"
        )
    if other.action_space.shape != model.action_space.shape:
        raise CheckpointError(
            f"--init-from {init_from}: its actions have shape {other.action_space.shape}, this run's "
            f"{model.action_space.shape}"
        )
    try:
        model.set_parameters(other.get_parameters(), exact_match=True)
    except (ValueError, RuntimeError) as err:
        raise CheckpointError(f"--init-from {init_from}: the networks differ ({err}); check agent.net_arch") from None
    if init_replay:
        buffer = getattr(model, "replay_buffer", None)
        if not isinstance(buffer, ReplayBuffer):
            raise CheckpointError(f"--init-replay: {cfg.agent.algo} has no replay buffer")
        load_replay_buffer(buffer, info.path / "replay_buffer.npz")
    steplog.log_event(0, "init_from", f"weights from {info.path}" + (" with its replay buffer" if init_replay else ""))
