"""What a study costs before it starts: core-hours from measured training rates.

The rates are ``benchmarks/train_speed.py``'s medians on a 2-core x86 lab PC without a GPU (one torch thread, the
paper's network sizes, the virtual testbed): a training step there is an env step, one gradient update, the step
log and the checkpoints. A faster machine, other network sizes or the table itself change them; the estimate is
there to tell an hour from a week before anything starts, not to schedule to the minute.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fibercouple.agents.registry import ALGORITHMS

#: Training steps per second on one core, by algorithm: the registry's (benchmarks/train_speed.py, medians of 3).
STEPS_PER_S: dict[str, float] = {
    name: spec.steps_per_s for name, spec in ALGORITHMS.items() if spec.steps_per_s is not None
}
#: An algorithm not measured is taken as slow as SAC.
_DEFAULT_STEPS_PER_S = STEPS_PER_S["sac"]
#: ``study run`` asks before a full-scale study that would take more than this (core-hours).
CONFIRM_ABOVE_CORE_HOURS = 1.0


def seconds_per_step(algo: str) -> float:
    """The measured seconds of one training step of ``algo`` on one core (the registry's ``steps_per_s``)."""
    spec = ALGORITHMS.get(algo)
    rate = spec.steps_per_s if spec is not None and spec.steps_per_s is not None else _DEFAULT_STEPS_PER_S
    return 1.0 / rate


@dataclass(frozen=True)
class Estimate:
    """What a set of runs costs: ``core_hours`` in all, ``wall_hours`` with ``jobs`` of them at a time."""

    runs: int
    core_hours: float
    wall_hours: float
    jobs: int

    def sentence(self) -> str:
        """E.g. "105 runs, about 98 core-hours (about 49 h with 2 at a time)"."""
        return (
            f"{self.runs} runs, about {_hours(self.core_hours)} core-hours (about {_hours(self.wall_hours)} h with "
            f"{self.jobs} at a time, at the training rates of a 2-core lab PC)"
        )


def estimate(costs_s: Sequence[float], jobs: int) -> Estimate:
    """The estimate of runs that cost ``costs_s`` seconds each on one core, run ``jobs`` at a time.

    The wall time is that of the longest-first order the runner uses: never less than the longest run.
    """
    total = float(sum(costs_s))
    longest = max(costs_s, default=0.0)
    jobs = max(1, jobs)
    return Estimate(len(costs_s), total / 3600.0, max(total / jobs, longest) / 3600.0, jobs)


def _hours(value: float) -> str:
    if value >= 10:
        return f"{value:.0f}"
    if value >= 0.1:
        return f"{value:.1f}"
    return f"{value:.2f}"
