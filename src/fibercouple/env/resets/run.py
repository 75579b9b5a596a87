"""The bookkeeping of one reset: its moves through the guard, the current power, its phases, and its report."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.safety import SafetyGuard


@dataclass(frozen=True)
class ResetReport:
    """What a reset did.

    :param phases: the phases in order (``neutral``, ``search``, ``first_light``, ``climb``, ``reverse``,
        ``walk_down``, ``hill_climb``, ``final_random``, ``random_box``).
    :param moves: the number of moves sent through the guard.
    :param start_power: the efficiency before the reset.
    :param power: the efficiency after it (P_0 of the episode).
    :param target_power: case 1's drawn target, if case 1 ran.
    :param duration_s: time the reset took on the bench's clock (s).
    :param episode_index: 0 for the first reset after a restart.
    :param centre_power: ``find_light``: the reading at the centre of the search (neutral, or where the bench was).
    """

    method: str
    phases: tuple[str, ...]
    moves: int
    neutral_visits: int
    start_power: float
    power: float
    target_power: float | None
    duration_s: float
    episode_index: int
    centre_power: float | None = None

    def as_info(self) -> dict[str, Any]:
        """The report as plain data, for the env's ``info``."""
        return {
            "method": self.method,
            "phases": self.phases,
            "moves": self.moves,
            "neutral_visits": self.neutral_visits,
            "start_power": self.start_power,
            "power": self.power,
            "target_power": self.target_power,
            "duration_s": self.duration_s,
            "episode_index": self.episode_index,
            "centre_power": self.centre_power,
        }


class BudgetExhaustedError(Exception):
    """The move cap of a reset was reached (the procedure turns it into a :class:`ResetError` that says why)."""


class ResetRun:
    """The bookkeeping of one reset: moves through the guard, the current power, the phases."""

    def __init__(
        self, guard: SafetyGuard, power: float, max_moves: int, echo: Callable[[str], None] | None = None
    ) -> None:
        self.guard = guard
        self.echo = echo
        self.start_time_s = guard.time_s()
        self.start_power = power
        self.power = power
        self.max_moves = max_moves
        self.moves = 0
        self.phases: list[str] = []
        self.neutral_visits = 0

    def report(self, method: str, episode_index: int, target_power: float | None = None) -> ResetReport:
        """What this run of the procedure did, from its start to now."""
        return ResetReport(
            method=method,
            phases=tuple(self.phases),
            moves=self.moves,
            neutral_visits=self.neutral_visits,
            start_power=self.start_power,
            power=self.power,
            target_power=target_power,
            duration_s=self.guard.time_s() - self.start_time_s,
            episode_index=episode_index,
        )

    def allow(self, moves: int) -> None:
        """Raise the move cap by ``moves`` (a phase with a bound of its own, such as the first-light search)."""
        self.max_moves += moves

    def enter(self, phase: str) -> None:
        """The reset is now in ``phase`` (recorded once for consecutive moves of the same phase)."""
        if not self.phases or self.phases[-1] != phase:
            self.phases.append(phase)

    def move(self, steps: NDArray[np.int64]) -> float:
        """Move by ``steps`` through the guard; returns the settled power."""
        if self.moves >= self.max_moves:
            raise BudgetExhaustedError
        self.moves += 1
        self.power = self.guard.move(steps).settled
        return self.power

    def move_to(self, target: NDArray[np.int64]) -> float:
        """Move to ``target`` (counters) through the guard, in chunks it allows; returns the settled power."""
        if self.moves >= self.max_moves:
            raise BudgetExhaustedError
        results = self.guard.move_to(target)
        self.moves += len(results)
        self.power = results[-1].settled
        return self.power
