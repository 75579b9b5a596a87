"""Training extensions as SB3 callbacks: step log, goal schedule, evaluation, checkpoints, stop requests.

SB3's off-policy loop calls ``on_step`` after ``env.step`` but *before* the transition reaches the replay buffer,
so stopping from ``on_step`` would lose a transition that the env has already lived through. Everything that needs
a consistent state (checkpoints, evaluations, honouring Ctrl-C) therefore happens in ``on_rollout_start``, which
off-policy algorithms reach before every env step (``train_freq`` = 1 step) and on-policy ones before every rollout.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from fibercouple.agents.evaluation import evaluate_episodes
from fibercouple.agents.policies import ModelAgent
from fibercouple.agents.progress import Reporter
from fibercouple.env.goals import GoalSchedule
from fibercouple.store.steplog import StepLog


class TrainingInterrupted(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised at a safe point after a stop was requested (Ctrl-C, SIGTERM); the trainer writes a checkpoint."""


@dataclass
class StopRequest:
    """Set from a signal handler; honoured at the next safe point.

    ``stoppers`` are called at once (the safety guards of the envs): on a real table every axis stops now rather
    than at the end of the move.
    """

    requested: bool = False
    reason: str = ""
    stoppers: list[Callable[[], None]] = field(default_factory=list)

    def request(self, reason: str) -> None:
        self.requested = True
        self.reason = reason
        for stop in self.stoppers:
            stop()


class EpisodeLogCallback(BaseCallback):
    """Writes every step and episode to the run's SQLite log and TensorBoard, and tracks recent outcomes.

    :param steplog: the run's log (or None to keep only the statistics).
    :param max_return: the normalising return for a goal (``FiberCouplingEnv.max_return``).
    :param log_steps: also write one row per step.
    :param on_goal_change: called when an episode starts with a different goal than the previous one.
    """

    def __init__(
        self,
        steplog: StepLog | None,
        max_return: Callable[[float], float],
        axis_names: tuple[str, ...],
        log_steps: bool = True,
        on_goal_change: Callable[[float, float], None] | None = None,
    ) -> None:
        super().__init__()
        self.steplog = steplog
        self.max_return = max_return
        self.axis_names = axis_names
        self.log_steps = log_steps
        self.on_goal_change = on_goal_change
        self.episode = 0
        self.episode_start_step = 0
        self.episode_start: dict[str, Any] = {}
        self.episode_return = 0.0
        self.episode_t = 0
        self.recent_outcomes: deque[str] = deque(maxlen=100)
        self.recent_normalized: deque[float] = deque(maxlen=100)

    # -- state ---------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "episode": self.episode,
            "episode_start_step": self.episode_start_step,
            "episode_start": self.episode_start,
            "episode_return": self.episode_return,
            "episode_t": self.episode_t,
            "recent_outcomes": list(self.recent_outcomes),
            "recent_normalized": list(self.recent_normalized),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episode = state["episode"]
        self.episode_start_step = state["episode_start_step"]
        self.episode_start = state["episode_start"]
        self.episode_return = state["episode_return"]
        self.episode_t = state["episode_t"]
        self.recent_outcomes.extend(state["recent_outcomes"])
        self.recent_normalized.extend(state["recent_normalized"])

    @property
    def success_rate(self) -> float | None:
        n = len(self.recent_outcomes)
        return self.recent_outcomes.count("goal") / n if n else None

    @property
    def fail_rate(self) -> float | None:
        n = len(self.recent_outcomes)
        return self.recent_outcomes.count("fail") / n if n else None

    # -- hooks ---------------------------------------------------------------------------------------------------
    def _on_training_start(self) -> None:
        if not self.episode_start:  # a fresh run: the first episode's reset happened in _setup_learn
            self._start_episode(self.training_env.reset_infos[0])

    def _start_episode(self, reset_info: dict[str, Any]) -> None:
        reset = reset_info.get("reset", {})
        previous_goal = self.episode_start.get("goal")
        self.episode_start = {
            "power": float(reset_info.get("power", float("nan"))),
            "goal": float(reset_info.get("goal", float("nan"))),
            "reset_moves": int(reset.get("moves", 0)),
            "reset_s": float(reset.get("duration_s", 0.0)),
            "reset_phases": tuple(reset.get("phases", ())),
            "time_s": float(reset_info.get("time_s", 0.0)),
        }
        self.episode_start_step = self.num_timesteps
        self.episode_return = 0.0
        self.episode_t = 0
        if previous_goal is not None and self.on_goal_change and self.episode_start["goal"] != previous_goal:
            self.on_goal_change(previous_goal, self.episode_start["goal"])

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        reward = float(self.locals["rewards"][0])
        done = bool(self.locals["dones"][0])
        self.episode_t += 1
        self.episode_return += reward
        samples = np.asarray(info["in_motion_power"])
        peak = int(samples.argmax())
        if self.steplog is not None and self.log_steps:
            self.steplog.log_step(
                step=self.num_timesteps,
                episode=self.episode,
                t=self.episode_t,
                goal=info["goal"],
                power=info["power"],
                reward=reward,
                p_ave=float(samples.mean()),
                p_max=float(samples[peak]),
                x_max=peak / max(1, samples.size - 1),
                action_steps=info["sent_steps"],
                positions_steps=info["positions_steps"],
                clipped_axes=info["clipped_axes"],
                time_s=info["time_s"],
                outcome=info["outcome"],
            )
        self.logger.record("fibercouple/power", info["power"])
        self.logger.record("fibercouple/goal", info["goal"])
        for name, position in zip(self.axis_names, info["positions_steps"], strict=True):
            self.logger.record(f"fibercouple/position_{name}", int(position))
        if done:
            self._end_episode(info)
            self._start_episode(self.training_env.reset_infos[0])
        return True

    def _end_episode(self, info: dict[str, Any]) -> None:
        outcome = info["outcome"] or "truncated"
        goal = self.episode_start["goal"]
        normalized = self.episode_return / self.max_return(goal)
        self.recent_outcomes.append(outcome)
        self.recent_normalized.append(normalized)
        if self.steplog is not None:
            self.steplog.log_episode(
                episode=self.episode,
                start_step=self.episode_start_step + 1,
                end_step=self.num_timesteps,
                steps=self.episode_t,
                start_power=self.episode_start["power"],
                end_power=float(info["power"]),
                outcome=outcome,
                goal=goal,
                **{"return": self.episode_return},
                normalized_return=normalized,
                reset_moves=self.episode_start["reset_moves"],
                reset_s=self.episode_start["reset_s"],
                reset_phases=self.episode_start["reset_phases"],
                time_s=float(info["time_s"]) - self.episode_start["time_s"],
            )
        self.logger.record("fibercouple/normalized_return", float(np.mean(self.recent_normalized)))
        self.logger.record("fibercouple/success_rate", self.success_rate)
        self.logger.record("fibercouple/fail_rate", self.fail_rate)
        self.episode += 1


class RunControlCallback(BaseCallback):
    """Goal schedule, evaluation, checkpoints and stop requests, at safe points (see the module docstring).

    :param schedule: the goal schedule; the goal of step s applies from the next episode on.
    :param checkpoint: writes a checkpoint of the current state (the trainer's function).
    :param eval_env: a separate env for evaluation (None: no evaluation).
    """

    def __init__(
        self,
        schedule: GoalSchedule,
        checkpoint: Callable[[], Any],
        checkpoint_every_steps: int,
        stop: StopRequest,
        reporter: Reporter,
        episodes: EpisodeLogCallback,
        steplog: StepLog | None,
        eval_env: gym.Env | None = None,
        eval_every_steps: int = 0,
        eval_episodes: int = 100,
        eval_goal: str = "final",
        off_policy: bool = True,
        snapshot: Callable[[], None] | None = None,
    ) -> None:
        super().__init__()
        self.snapshot = snapshot
        self.schedule = schedule
        self.checkpoint = checkpoint
        self.checkpoint_every_steps = checkpoint_every_steps
        self.stop = stop
        self.reporter = reporter
        self.episodes = episodes
        self.steplog = steplog
        self.eval_env = eval_env
        self.eval_every_steps = eval_every_steps
        self.eval_episodes = eval_episodes
        self.eval_goal = eval_goal
        self.off_policy = off_policy
        self.goal_requested: float | None = None
        self.last_checkpoint_step = -1
        self.last_eval_step = 0

    def state_dict(self) -> dict[str, Any]:
        return {"goal_requested": self.goal_requested, "last_eval_step": self.last_eval_step}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.goal_requested = state["goal_requested"]
        self.last_eval_step = state["last_eval_step"]

    def _on_training_start(self) -> None:
        self.last_checkpoint_step = self.num_timesteps  # nothing new to save before the first step

    def _on_rollout_start(self) -> None:
        step = self.num_timesteps
        if self.snapshot is not None:
            self.snapshot()  # the state to save if the next env step fails half way
        if self.stop.requested:
            self._save(step)
            raise TrainingInterrupted(self.stop.reason)
        if step - self.last_checkpoint_step >= self.checkpoint_every_steps:
            self._save(step)
        if self.eval_env is not None and self.eval_every_steps and step - self.last_eval_step >= self.eval_every_steps:
            self.evaluate(step)

    def _on_step(self) -> bool:
        goal = self.schedule.goal_at(self.num_timesteps)
        if goal != self.goal_requested:
            self.training_env.env_method("set_goal", goal, at_next_reset=True)
            if self.goal_requested is not None and self.steplog is not None:
                self.steplog.log_event(self.num_timesteps, "goal", f"goal {self.goal_requested:.4f} → {goal:.4f}")
            self.goal_requested = goal
        self.reporter.update(self.num_timesteps, self.episodes.success_rate, self.episodes.fail_rate, goal)
        if self.stop.requested and not self.off_policy:
            # On-policy: the partial rollout is dropped, but the model must continue from the env's real state.
            self.model._last_obs = self.locals["new_obs"]
            self.model._last_episode_starts = self.locals["dones"]
            self._save(self.num_timesteps)
            raise TrainingInterrupted(self.stop.reason)
        return True

    def _save(self, step: int) -> None:
        if step != self.last_checkpoint_step:
            self.checkpoint()
            self.last_checkpoint_step = step

    def evaluate(self, step: int) -> None:
        assert self.eval_env is not None
        inner = self.eval_env.unwrapped
        if self.eval_goal == "current" and self.goal_requested is not None:
            inner.set_goal(self.goal_requested)
        t0 = time.monotonic()
        result = evaluate_episodes(self.eval_env, ModelAgent(self.model, deterministic=True), self.eval_episodes)
        wall = time.monotonic() - t0
        self.last_eval_step = step
        goal = inner.goal
        self.logger.record("eval/p_goal", result.p_goal)
        self.logger.record("eval/p_fail", result.p_fail)
        self.logger.record("eval/mean_final_power", result.mean_final_power)
        self.logger.record("eval/normalized_return", result.mean_return / inner.max_return(goal))
        self.logger.dump(step)
        if self.steplog is not None:
            self.steplog.log_evaluation(
                step=step,
                goal=goal,
                episodes=result.episodes,
                p_goal=result.p_goal,
                p_fail=result.p_fail,
                mean_final_power=result.mean_final_power,
                mean_return=result.mean_return,
                median_steps_to_goal=result.steps_to_goal["median"],
                wall_s=wall,
            )
        self.reporter.line(
            f"evaluation at step {step}: goal {goal:.3f}, p_goal {result.p_goal:.2f}, p_fail {result.p_fail:.2f}, "
            f"mean final power {result.mean_final_power:.3f} ({result.episodes} episodes, {wall:.0f} s)"
        )
