"""Demonstrations: episodes of an aligner on the training bench, put into the replay buffer before the agent learns.

They are table steps like any other: they move the mirrors, they count towards ``train.total_steps``, and each is
logged in the step log with its source (``demo:<aligner>``). Every transition goes into the replay buffer with the
env's own observation and reward, ahead of the agent's, so the first ``n`` entries of the buffer are the
demonstrations; the trainer keeps them when a goal change clears the buffer, and they are saved with every
checkpoint like the rest of the buffer.

``train.demos = "RUN"`` (or ``RUN:STEP``: its episodes that ended by then) takes the transitions of another run's
step log instead (a previous day's training on the same table, say): the observations are rebuilt with this env's
own encoding from the logged readings, the actions are the commands that were sent, the rewards those that were
logged. They are not new table steps: they do not count towards ``train.total_steps``.

The policy is any :class:`~fibercouple.episodes.Policy` (an aligner, usually); its hooks are called as in
:func:`fibercouple.episodes.run_episode`. For a residual agent the buffer holds the correction of the residual
aligner's proposal that comes closest to the teacher's move (:meth:`~fibercouple.agents.residual.ResidualEnv.
agent_action`), and that corrected move is the one made.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer

from fibercouple.agents.residual import residual_env_of
from fibercouple.agents.runlog import RunLog
from fibercouple.config import Config
from fibercouple.env.fiber_env import fiber_env, layout_difference
from fibercouple.episodes import Policy
from fibercouple.errors import ConfigError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog


@dataclass(frozen=True)
class Demonstrations:
    """What to demonstrate: ``episodes`` episodes of ``policy``, named ``name`` in the step log."""

    policy: Policy
    episodes: int
    name: str


@dataclass(frozen=True)
class RecordedDemonstrations:
    """The transitions of the run in ``run_dir`` (its step log), as demonstrations.

    :param up_to_step: only its episodes that ended by this step (all of them if None).
    """

    run_dir: Path
    up_to_step: int | None = None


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
    log: RunLog | None,
    seed: int | None = None,
    buffer: ReplayBuffer | None = None,
    label: str = "demo",
    already: int = 0,
    first_episode: int = 0,
    on_episode: Callable[[], None] | None = None,
) -> DemonstrationResult:
    """Run ``demos`` on ``env`` (the training env), filling ``model``'s replay buffer and counting the steps.

    ``model.num_timesteps`` counts each episode's steps when it ends, so that the end of every episode is a safe
    point: ``on_episode`` is called there (the trainer checkpoints, or stops, at it).

    :param log: the run's log (None: nothing logged or shown).
    :param seed: the first reset's seed (the run's), so that a run with demonstrations is reproducible.
    :param buffer: where the transitions go (default: the model's replay buffer; ``train.prior``: its prior buffer).
    :param label: the step log's source is ``<label>:<aligner>``.
    :param already: the episodes of ``demos`` already run (a resumed start): the rest are run.
    :param first_episode: the step log's number of the first episode run here.
    """
    buffer = buffer if buffer is not None else getattr(model, "replay_buffer", None)
    if not isinstance(buffer, ReplayBuffer):
        raise ConfigError(
            f"train.demos needs an off-policy algorithm with a replay buffer; {type(model).__name__} has none"
        )
    if demos.episodes < 1:
        raise ConfigError(f"train.demos {demos.name}:{demos.episodes}: expected at least one episode")
    source = f"{label}:{demos.name}"
    what = "demonstration" if label == "demo" else "prior episode"
    first_step = step = int(model.num_timesteps)
    steplog = None if log is None else log.steplog
    max_return = fiber_env(env).max_return
    residual = residual_env_of(env)
    reached = 0
    for index in range(already, demos.episodes):
        episode = first_episode + index - already
        obs, info = env.reset(seed=seed if index == already else None)
        demos.policy.begin_episode(info)
        start_power, start_step, start_time = float(info["power"]), step + 1, float(info["time_s"])
        reset = info.get("reset", {})
        done, t, episode_return, outcome = False, 0, 0.0, None
        while not done:
            action = np.asarray(demos.policy.act(obs, env), dtype=np.float32)
            if residual is not None:  # a residual agent learns the correction that makes the teacher's move
                action = residual.agent_action(action)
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
        model.num_timesteps = step
        if log is not None:
            log.line(
                f"{what} {index + 1}/{demos.episodes} by {demos.name}: {outcome or 'truncated'} after {t} steps "
                f"(P {info['power']:.3f}); {step} table steps so far"
            )
        if on_episode is not None:
            on_episode()
    transitions, episodes = step - first_step, demos.episodes - already
    if log is not None:
        log.event("demonstrations", f"{transitions} transitions of {episodes} episodes by {demos.name}", step, False)
    return DemonstrationResult(transitions, episodes, reached)


def load_recorded_demonstrations(
    model: BaseAlgorithm,
    env: gym.Env,
    cfg: Config,
    demos: RecordedDemonstrations,
    log: RunLog | None,
) -> DemonstrationResult:
    """Put the complete episodes of another run's step log into ``model``'s replay buffer (see the module docstring)."""
    buffer = getattr(model, "replay_buffer", None)
    if not isinstance(buffer, ReplayBuffer):
        raise ConfigError(
            f"train.demos needs an off-policy algorithm with a replay buffer; {type(model).__name__} has none"
        )
    source = RunDir.open(demos.run_dir)
    source_cfg = source.config()
    differs = layout_difference(cfg, source_cfg)
    if differs is not None:
        raise ConfigError(
            f"train.demos {str(demos.run_dir)!r}: that run had {differs}; its observations cannot be rebuilt for "
            "this run"
        )
    if cfg.env.obs_positions or cfg.env.obs_trace_bins:
        what = "positions" if cfg.env.obs_positions else "cavity's traces"
        raise ConfigError(
            f"train.demos {str(demos.run_dir)!r}: with env.obs_positions or env.obs_trace_bins the {what} after each "
            "move are needed, and a step log does not hold them"
        )
    if source_cfg.n_axes != cfg.n_axes:
        raise ConfigError(
            f"train.demos {str(demos.run_dir)!r}: that run moved {source_cfg.n_axes} axes, this one {cfg.n_axes}"
        )
    inner = fiber_env(env)
    recorded = StepLog(source.steplog_path)
    try:
        episodes = recorded.query(
            "SELECT episode, start_step, end_step, start_power FROM episodes ORDER BY start_step, episode"
        )
        rows = {
            r[0]: r
            for r in recorded.query(
                "SELECT step, t, power, reward, p_ave, p_max, x_max, action_steps, outcome FROM steps"
            )
        }
    finally:
        recorded.close()
    transitions, used, reached = 0, 0, 0
    horizon = cfg.env.max_episode_steps
    for _, start, end, start_power in episodes:
        if demos.up_to_step is not None and int(end) > demos.up_to_step:
            continue
        steps = [rows.get(k) for k in range(int(start), int(end) + 1)]
        if not steps or any(r is None for r in steps):
            continue  # an episode whose steps were not all logged (train.log_steps off, or cut by a resume)
        obs = inner.first_observation(float(start_power))
        for _, t, power, reward, p_ave, p_max, x_max, action_json, outcome in steps:  # type: ignore[misc]
            sent = np.asarray(json.loads(action_json), dtype=np.float64)
            next_obs = inner.shifted_observation(obs, inner.observation_block(sent, p_ave, p_max, x_max, power))
            terminated = outcome in ("goal", "fail")
            truncated = not terminated and int(t) >= horizon
            action = np.clip(sent / cfg.env.max_action_steps, -1.0, 1.0).astype(np.float32)
            buffer.add(
                obs[None],
                next_obs[None],
                action[None],
                np.array([float(reward)]),
                np.array([terminated or truncated]),
                [{"TimeLimit.truncated": truncated}],
            )
            obs = next_obs
            transitions += 1
            reached += outcome == "goal"
        used += 1
    if transitions == 0:
        raise ConfigError(f"train.demos {str(demos.run_dir)!r}: its step log holds no complete episode")
    message = f"{transitions} transitions of {used} episodes from {demos.run_dir} (not new table steps)"
    if log is not None:
        log.event("demonstrations", f"demonstrations: {message}", int(model.num_timesteps))
    return DemonstrationResult(transitions, used, reached)
