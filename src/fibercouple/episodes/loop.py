"""One episode of a policy in an env, and episodes one after the other (``fibercouple rollout``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from fibercouple.episodes.policy import Policy


@dataclass
class EpisodeRecord:
    """One episode: powers are efficiencies, times on the bench's clock (s)."""

    start_power: float
    end_power: float
    steps: int
    outcome: str  # "goal", "fail" or "truncated"
    episode_return: float
    start_time_s: float
    end_time_s: float
    reset_s: float
    trace: list[tuple[float, float]] = field(default_factory=list)  # (time_s, power), P_0 first
    #: the policy's own counts (:meth:`~fibercouple.episodes.policy.Policy.episode_figures`): a residual agent's
    #: ``deferred`` moves, where its aligner moved alone.
    figures: dict[str, Any] = field(default_factory=dict)


def run_episode(
    env: gym.Env,
    policy: Policy,
    obs: np.ndarray,
    info: dict[str, Any],
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
) -> EpisodeRecord:
    """Run one episode from a fresh reset (``obs``, ``info``) to its end, calling the policy's hooks.

    :param on_step: called after each step with its number (from 1) and the step's ``info``.
    """
    record = EpisodeRecord(
        start_power=float(info["power"]),
        end_power=float(info["power"]),
        steps=0,
        outcome="truncated",
        episode_return=0.0,
        start_time_s=float(info["time_s"]),
        end_time_s=float(info["time_s"]),
        reset_s=float(info["reset"]["duration_s"]),
        trace=[(float(info["time_s"]), float(info["power"]))],
    )
    policy.begin_episode(info)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, env))
        policy.observe(info)
        record.steps += 1
        record.episode_return += float(reward)
        record.trace.append((float(info["time_s"]), float(info["power"])))
        done = terminated or truncated
        if on_step is not None:
            on_step(record.steps, info)
        if terminated:
            record.outcome = info["outcome"]
    record.end_power = float(info["power"])
    record.end_time_s = float(info["time_s"])
    counted = getattr(policy, "episode_figures", None)  # (a wrapper that only acts may not count)
    record.figures = counted() if callable(counted) else {}
    return record


def run_episodes(
    env: gym.Env,
    policy: Policy,
    episodes: int,
    seed: int | None = None,
    on_episode: Callable[[int, EpisodeRecord], None] = lambda index, record: None,
    records: list[EpisodeRecord] | None = None,
) -> list[EpisodeRecord]:
    """``episodes`` episodes one after the other, the first reset seeded with ``seed``.

    :param on_episode: called with the episode's number (from 1) and its record as each one ends.
    :param records: the list the records are appended to as they end (so a caller still has them after Ctrl-C).
    """
    records = [] if records is None else records
    obs, info = env.reset(seed=seed)
    for episode in range(1, episodes + 1):
        record = run_episode(env, policy, obs, info)
        records.append(record)
        on_episode(episode, record)
        if episode < episodes:
            obs, info = env.reset()
    return records


def summarize_episodes(records: list[EpisodeRecord]) -> dict[str, float]:
    """Shares of goal, fail and truncated, the mean end power and the median steps of ``records``."""
    n = len(records)
    outcomes = [r.outcome for r in records]
    return {
        "episodes": n,
        "goal": outcomes.count("goal") / n,
        "fail": outcomes.count("fail") / n,
        "truncated": outcomes.count("truncated") / n,
        "mean_end_power": float(np.mean([r.end_power for r in records])),
        "median_steps": float(np.median([r.steps for r in records])),
        "end_time_s": records[-1].end_time_s,
    }
