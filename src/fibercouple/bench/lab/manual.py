"""A person at the table: move one axis, go to neutral, take one reading, see the table's state.

Every move goes through the safety guard (:meth:`~fibercouple.bench.safety.SafetyGuard.move_to`: the target checked
against the window before the first move, then moves of at most ``safety.max_reset_step_steps``). A plan — the moves
and the time they take at the controllers' stored velocity — can be printed without moving anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.lab.bench import LabBench
from fibercouple.bench.safety import SafetyGuard
from fibercouple.errors import ConfigError


@dataclass(frozen=True)
class MovePlan:
    """Where the axes go and how: ``moves`` strict moves of at most ``max_step`` steps, about ``seconds`` long."""

    start_steps: NDArray[np.int64]
    target_steps: NDArray[np.int64]
    moves: int
    max_step: int
    seconds: float

    def describe(self, axis_names: tuple[str, ...]) -> str:
        """The plan in one sentence per moving axis."""
        lines = [
            f"  {name}: {int(a)} → {int(b)} ({int(b) - int(a):+d} steps)"
            for name, a, b in zip(axis_names, self.start_steps, self.target_steps, strict=True)
            if a != b
        ]
        if not lines:
            return "nothing to move: the axes are there already"
        return "\n".join(
            [*lines, f"  in {self.moves} move(s) of at most {self.max_step} steps, about {self.seconds:.1f} s"]
        )


def plan_move(guard: SafetyGuard, bench: LabBench, target_steps: NDArray[np.int64]) -> MovePlan:
    """The plan to reach ``target_steps``; refused (nothing moves) if the target leaves the safety window."""
    target = np.asarray(target_steps, dtype=np.int64)
    guard.check_plan(target[None, :], "the move")
    start = guard.positions_steps()
    delta = np.abs(target - start)
    moves = max(1, math.ceil(int(delta.max(initial=0)) / guard.max_reset_step_steps)) if delta.any() else 0
    velocities = np.array([a.settings().max_velocity_steps_per_s for a in bench.actuators], dtype=float)
    seconds = float(np.max(delta / np.maximum(velocities, 1.0), initial=0.0)) + 0.05 * moves
    return MovePlan(start, target, moves, guard.max_reset_step_steps, seconds)


def target_of(guard: SafetyGuard, axis: str, by: int | None, to: int | None) -> NDArray[np.int64]:
    """The counters after moving ``axis`` by ``by`` steps or to ``to`` (exactly one of them), the others kept."""
    names = list(guard.axis_names)
    if axis not in names:
        raise ConfigError(f"--axis {axis!r}: the table's axes are {', '.join(names)}")
    if (by is None) == (to is None):
        raise ConfigError("lab move needs one of --by N (relative steps) or --to N (a counter position)")
    target = guard.positions_steps().copy()
    i = names.index(axis)
    target[i] = int(target[i]) + by if by is not None else int(to or 0)
    return target
