"""Evaluation protocols: how the paper tests its agents, with the flaws of its scripts fixed (SPEC §2.6, §3).

* ``episodes`` — N episodes: success and failure rates, mean final power, steps to goal.
* ``until-goal`` — the paper's lab test: each try runs episodes (resetting after a failure or T steps) until the
  goal is reached; the time runs on the bench's clock from the end of the try's first reset and includes the later
  resets. Each try starts from where the previous one reached the goal.
* ``shift`` — the paper's appendix: k = 0…4 coordinates of the optimum shifted by ±σ, N episodes each.

All protocols run on an env of their own (never the training env) and use deterministic actions unless asked.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from statistics import NormalDist
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.virtual import VirtualBench
from fibercouple.episodes.loop import EpisodeRecord, run_episode
from fibercouple.episodes.policy import Policy
from fibercouple.errors import ConfigError
from fibercouple.optics.coupling import shifted_offsets

#: Seeds of the evaluation envs, derived from the run seed and distinct from the training env's (the run seed):
#: the evaluations during training, and those of ``fibercouple evaluate``.
IN_TRAINING_EVAL_SEED_OFFSET = 1_000_003
EVALUATE_COMMAND_SEED_OFFSET = 2_000_003


def distribution(values: list[float]) -> dict[str, float]:
    """Median, 75th and 90th percentiles and maximum (NaN for no values)."""
    if not values:
        return {"median": math.nan, "p75": math.nan, "p90": math.nan, "max": math.nan}
    arr = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(arr)),
        "p75": float(np.percentile(arr, 75)),
        "p90": float(np.percentile(arr, 90)),
        "max": float(arr.max()),
    }


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate: ``successes`` of ``trials`` (E. B. Wilson, JASA 22, 209, 1927).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n successes: 10 of 10 gives
    [0.722, 1], 29 of 30 [0.833, 0.994] at 95 %.
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"{successes} successes of {trials} trials: expected 0 ≤ successes ≤ trials, trials ≥ 1")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class EpisodesResult:
    """The ``episodes`` protocol: rates, mean final power, mean return and steps to goal."""

    episodes: int
    p_goal: float
    p_fail: float
    mean_final_power: float
    mean_return: float
    steps_to_goal: dict[str, float]
    records: list[EpisodeRecord]
    deferred: float | None = None  # a residual agent: the share of its moves left to its aligner

    def summary(self) -> dict[str, Any]:
        """Everything but the episode records (for JSON)."""
        return {k: v for k, v in asdict(self).items() if k != "records"}


def evaluate_episodes(env: gym.Env, policy: Policy, episodes: int) -> EpisodesResult:
    """Run ``episodes`` episodes, each after a reset of ``env`` (its sequence continues, it is not reseeded)."""
    if episodes < 1:
        raise ValueError(f"episodes={episodes}: expected at least 1")
    records = []
    for _ in range(episodes):
        obs, info = env.reset()
        records.append(run_episode(env, policy, obs, info))
    outcomes = [r.outcome for r in records]
    return EpisodesResult(
        episodes=episodes,
        p_goal=outcomes.count("goal") / episodes,
        p_fail=outcomes.count("fail") / episodes,
        mean_final_power=float(np.mean([r.end_power for r in records])),
        mean_return=float(np.mean([r.episode_return for r in records])),
        steps_to_goal=distribution([r.steps for r in records if r.outcome == "goal"]),
        records=records,
        deferred=deferred_share(
            [TryRecord(0, False, math.nan, 0, r.steps, r.figures.get("deferred"), r.steps) for r in records]
        ),
    )


@dataclass
class TryRecord:
    """One try of the until-goal protocol."""

    try_index: int
    reached: bool
    seconds_to_goal: float  # from the end of the try's first reset; NaN if not reached
    resets: int  # resets after the first one
    steps_in_final_episode: int
    deferred: int | None = None  # a residual agent: its moves, in all the try's episodes, left to its aligner
    moves: int = 0  # the moves of all the try's episodes


@dataclass
class UntilGoalResult:
    """The until-goal protocol: one record per try, the power curve of every try, and where each try started."""

    tries: list[TryRecord]
    rows: list[tuple[int, int, float, float]]  # (try, reset_number, time_s since the try's start, power)
    starts: list[tuple[float, list[int]]] = field(default_factory=list)  # (power, counters) after each try's reset

    def summary(self) -> dict[str, Any]:
        """Reached, first-episode success, and the distributions of seconds, steps and resets to the goal."""
        reached = [t for t in self.tries if t.reached]
        n = len(self.tries)
        return {
            "tries": n,
            "reached": len(reached) / n,
            "first_episode_success": sum(t.reached and t.resets == 0 for t in self.tries) / n,
            "seconds_to_goal": distribution([t.seconds_to_goal for t in reached]),
            "steps_to_goal": distribution([t.steps_in_final_episode for t in reached]),
            "resets": distribution([t.resets for t in reached]),
            "deferred": deferred_share(self.tries),
        }


def deferred_share(tries: list[TryRecord]) -> float | None:
    """The share of moves a residual agent left to its aligner, over ``tries`` (None: not a residual agent)."""
    counted = [t for t in tries if t.deferred is not None]
    moves = sum(t.moves for t in counted)
    return sum(t.deferred or 0 for t in counted) / moves if counted and moves else None


def _run_try(
    env: gym.Env,
    policy: Policy,
    k: int,
    obs: NDArray[np.float32],
    info: dict[str, Any],
    max_episodes: int,
    rows: list[tuple[int, int, float, float]],
) -> TryRecord:
    """Try ``k`` from a fresh reset (``obs``, ``info``): episodes until the goal, at most ``max_episodes``."""
    t0, resets = float(info["time_s"]), 0
    rows.append((k, 0, 0.0, float(info["power"])))
    deferred: int | None = None
    moves = 0
    while True:
        episode = run_episode(env, policy, obs, info)
        rows.extend((k, resets, t - t0, p) for t, p in episode.trace[1:])
        moves += episode.steps
        if "deferred" in episode.figures:
            deferred = (deferred or 0) + int(episode.figures["deferred"])
        if episode.outcome == "goal":
            return TryRecord(k, True, episode.end_time_s - t0, resets, episode.steps, deferred, moves)
        if resets + 1 >= max_episodes:
            return TryRecord(k, False, math.nan, resets, episode.steps, deferred, moves)
        resets += 1
        obs, info = env.reset()
        rows.append((k, resets, float(info["time_s"]) - t0, float(info["power"])))


def evaluate_until_goal(env: gym.Env, policy: Policy, tries: int, max_episodes_per_try: int = 100) -> UntilGoalResult:
    """The paper's reset-until-goal test (see the module docstring); a try gives up after ``max_episodes_per_try``."""
    if tries < 1:
        raise ValueError(f"tries={tries}: expected at least 1")
    records: list[TryRecord] = []
    rows: list[tuple[int, int, float, float]] = []
    obs, info = env.reset()
    for k in range(tries):
        records.append(_run_try(env, policy, k, obs, info, max_episodes_per_try, rows))
        obs, info = env.reset()
    return UntilGoalResult(records, rows)


def evaluate_common_starts(
    env: gym.Env, policy: Policy, tries: int, seed: int, max_episodes_per_try: int = 1
) -> UntilGoalResult:
    """The until-goal protocol from starts that do not depend on the agent: try k begins with ``reset(seed=seed + k)``.

    The seeded reset restarts a virtual bench (its positions, clock and noise) and the reset procedure, so every
    contender that runs with the same ``seed`` meets the same start powers and positions; what an agent or aligner
    learned carries over between tries (nothing else does). ``max_episodes_per_try=1`` gives the first-episode
    success rate; later episodes of a try follow the ordinary reset. ``rows`` hold (try, reset, time, power).
    """
    if tries < 1:
        raise ValueError(f"tries={tries}: expected at least 1")
    records: list[TryRecord] = []
    rows: list[tuple[int, int, float, float]] = []
    starts: list[tuple[float, list[int]]] = []
    for k in range(tries):
        obs, info = env.reset(seed=seed + k)
        starts.append((float(info["power"]), [int(x) for x in info["positions_steps"]]))
        records.append(_run_try(env, policy, k, obs, info, max_episodes_per_try, rows))
    return UntilGoalResult(records, rows, starts)


@dataclass
class ShiftResult:
    """The shifted-means protocol at one k (the number of shifted coordinates)."""

    k: int
    episodes: int
    p_goal: float
    p_fail: float
    mean_final_power: float


def evaluate_shift(
    env: gym.Env, policy: Policy, episodes: int, rng: np.random.Generator, ks: range = range(5)
) -> list[ShiftResult]:
    """The shifted-means test: before each episode, k random coordinates of the optimum move by ±σ."""
    inner = env.unwrapped
    bench = getattr(inner, "bench", None)
    if not isinstance(bench, VirtualBench):
        raise ConfigError("the shift protocol needs the virtual testbed (bench.kind = 'virtual'): it moves the optimum")
    width = bench.coupling.width_steps
    results = []
    for k in ks:
        records = []
        for _ in range(episodes):
            bench.misalign(shifted_offsets(width, k, rng))
            obs, info = env.reset(options={"measure_power": True})
            records.append(run_episode(env, policy, obs, info))
        outcomes = [r.outcome for r in records]
        results.append(
            ShiftResult(
                k=k,
                episodes=episodes,
                p_goal=outcomes.count("goal") / episodes,
                p_fail=outcomes.count("fail") / episodes,
                mean_final_power=float(np.mean([r.end_power for r in records])),
            )
        )
    bench.misalign(np.zeros_like(width))
    return results
