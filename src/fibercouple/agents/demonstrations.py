"""Demonstrations: episodes of an aligner on the training bench, put into the replay buffer before the agent learns.

They are table steps like any other: they move the mirrors, they count towards ``train.total_steps``, and each is
logged in the step log with its source (``demo:<aligner>``). Every transition goes into the replay buffer with the
env's own observation and reward, ahead of the agent's, so the first ``n`` entries of the buffer are the
demonstrations; the trainer keeps them when a goal change clears the buffer, and they are saved with every
checkpoint like the rest of the buffer.

The policy is any object with the episode hooks of :func:`fibercouple.agents.evaluation.run_episode`
(``begin_episode``, ``act``, ``observe``): an aligner of :mod:`fibercouple.aligners`, which this layer does not import.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer

from fibercouple.errors import ConfigError
from fibercouple.store.steplog import StepLog


@dataclass(frozen=True)
class Demonstrations:
    """What to demonstrate: ``episodes`` episodes of ``policy``, named ``name`` in the step log."""

    policy: Any
    episodes: int
    name: str


@dataclass(frozen=True)
class DemonstrationResult:
    """What the demonstrations put into the buffer."""

    transitions: int
    episodes: int
    reached: int


def collect_demonstrations(
    model: BaseAlgorithm,
    env: gym.Env,
    demos: Demonstrations,
    steplog: StepLog | None,
    max_return: Callable[[float], float],
    report: Callable[[str], None] = lambda line: None,
    seed: int | None = None,
) -> DemonstrationResult:
    """Run ``demos`` on ``env`` (the training env), filling ``model``'s replay buffer and counting the steps.

    :param seed: the first reset's seed (the run's), so that a run with demonstrations is reproducible.
    """
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, ReplayBuffer):
        raise ConfigError(
            f"--demos needs an off-policy algorithm with a replay buffer; {type(model).__name__} has none"
        )
    if demos.episodes < 1:
        raise ConfigError(f"--demos {demos.name}:{demos.episodes}: expected at least one episode")
    source = f"demo:{demos.name}"
    step = int(model.num_timesteps)
    reached = 0
    for episode in range(demos.episodes):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        demos.policy.begin_episode(info)
        start_power, start_step, start_time = float(info["power"]), step + 1, float(info["time_s"])
        reset = info.get("reset", {})
        done, t, episode_return, outcome = False, 0, 0.0, None
        while not done:
            action = np.asarray(demos.policy.act(obs, env), dtype=np.float32)
            next_obs, reward, terminated, truncated, info = env.step(action)
            demos.policy.observe(info)
            done = bool(terminated or truncated)
            buffer.add(
                obs[None],
                next_obs[None],
                action[None],
                np.array([float(reward)]),
                np.array([done]),
                [{"TimeLimit.truncated": bool(truncated and not terminated)}],
            )
            step, t = step + 1, t + 1
            episode_return += float(reward)
            outcome = info["outcome"]
            if steplog is not None:
                steplog.log_env_step(step, episode, t, float(reward), info, source)
            obs = next_obs
        reached += outcome == "goal"
        if steplog is not None:
            steplog.log_episode(
                episode=episode,
                start_step=start_step,
                end_step=step,
                steps=t,
                start_power=start_power,
                end_power=float(info["power"]),
                outcome=outcome or "truncated",
                goal=float(info["goal"]),
                episode_return=episode_return,
                normalized_return=episode_return / max_return(float(info["goal"])),
                reset_moves=int(reset.get("moves", 0)),
                reset_s=float(reset.get("duration_s", 0.0)),
                reset_phases=tuple(reset.get("phases", ())),
                time_s=float(info["time_s"]) - start_time,
                source=source,
            )
        report(
            f"demonstration {episode + 1}/{demos.episodes} by {demos.name}: {outcome or 'truncated'} after {t} steps "
            f"(P {info['power']:.3f}); {step} table steps so far"
        )
    transitions = step - int(model.num_timesteps)
    model.num_timesteps = step
    if steplog is not None:
        steplog.log_event(
            step, "demonstrations", f"{transitions} transitions of {demos.episodes} episodes by {demos.name}"
        )
    return DemonstrationResult(transitions, demos.episodes, reached)
