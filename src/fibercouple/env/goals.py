"""Goal schedules (curricula): the goal in effect as a function of the *training* step.

The paper raises P_goal during training (appendix C, Figure 8b). Its code had two bugs (SPEC §1.6): the step
curriculum never reached the model's env, and the linear one was unbounded and counted evaluation steps. Here a
schedule is a pure function of the training step that the trainer passes in — evaluation never advances it — and
every schedule is capped at its final goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from fibercouple.config import Config


@runtime_checkable
class GoalSchedule(Protocol):
    """The goal as a function of the training step, capped at :attr:`final`."""

    @property
    def final(self) -> float:
        """The goal the schedule ends at (``env.p_goal``)."""
        ...

    def goal_at(self, training_step: int) -> float:
        """P_goal in effect after ``training_step`` training steps."""
        ...


def _check_step(training_step: int) -> None:
    if training_step < 0:
        raise ValueError(f"training_step={training_step}: expected ≥ 0")


@dataclass(frozen=True)
class ConstantGoal:
    """The same goal at every step."""

    final: float

    def goal_at(self, training_step: int) -> float:
        """The constant goal."""
        _check_step(training_step)
        return self.final


@dataclass(frozen=True)
class StepGoal:
    """From ``start`` to ``final`` in ``raises`` equal raises, one every ``duration_steps / (raises + 1)`` steps.

    The paper's staircase (P0 → 0.9 over 1e5 steps, a raise after each 1e4 block) is ``raises=9``.
    """

    start: float
    final: float
    raises: int
    duration_steps: int

    def goal_at(self, training_step: int) -> float:
        """The goal after ``training_step`` steps: raised in equal steps, capped at the final goal."""
        _check_step(training_step)
        block = self.duration_steps / (self.raises + 1)
        level = min(self.raises, math.floor(training_step / block))
        return min(self.final, self.start + level * (self.final - self.start) / self.raises)


@dataclass(frozen=True)
class LinearGoal:
    """From ``start`` at step 0 linearly to ``final`` at ``duration_steps``, then constant."""

    start: float
    final: float
    duration_steps: int

    def goal_at(self, training_step: int) -> float:
        """The goal after ``training_step`` steps: raised linearly, capped at the final goal."""
        _check_step(training_step)
        fraction = min(1.0, training_step / self.duration_steps)
        return min(self.final, self.start + fraction * (self.final - self.start))


def make_goal_schedule(cfg: Config) -> GoalSchedule:
    """The schedule that ``cfg.goal`` describes, ending at ``cfg.env.p_goal``."""
    g = cfg.goal
    final = cfg.env.p_goal
    if g.schedule == "constant":
        return ConstantGoal(final)
    assert g.start is not None  # the config validation guarantees it
    if g.schedule == "step":
        return StepGoal(g.start, final, g.raises, g.duration_steps)
    return LinearGoal(g.start, final, g.duration_steps)
