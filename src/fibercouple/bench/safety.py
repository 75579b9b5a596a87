"""The safety guard: the only path to a move of any bench.

Every command — agent actions, reset moves, moves to neutral — passes here, in one fixed order: read the counters,
check the travel window and the maximum step (and raise *before* anything moves), move, then honour a stop that
arrived meanwhile. Agent moves are clipped to the limits (the clip is counted and reported in ``info``); every
other command that would leave the window or exceed the reset step limit is refused with :class:`SafetyLimitError`.
The paper's first run damaged its mirror mounts with oversized moves, and a beam that wanders off the table is a
laser-safety hazard: these limits are what stands between a policy and the hardware.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fibercouple.bench.protocol import Bench, MoveResult, Pollable
from fibercouple.errors import EmergencyStopError, SafetyLimitError


@dataclass(frozen=True)
class AgentMove:
    """An agent move after the guard: what was sent, how many axes were clipped, and what the bench saw."""

    sent_steps: NDArray[np.int64]
    clipped_axes: int
    result: MoveResult


class SafetyGuard:
    """Wraps a bench; satisfies the same :class:`Bench` protocol, with strict checks on :meth:`move`.

    :param bench: the bench to protect.
    :param window_min_steps: lowest allowed counter position per axis (or one value for all axes).
    :param window_max_steps: highest allowed counter position per axis (or one value for all axes).
    :param max_agent_step_steps: largest agent move per axis and command; larger requests are clipped.
    :param max_reset_step_steps: largest move per axis of any other command; larger requests are refused.
    """

    def __init__(
        self,
        bench: Bench,
        window_min_steps: float | Sequence[float],
        window_max_steps: float | Sequence[float],
        max_agent_step_steps: int,
        max_reset_step_steps: int,
    ) -> None:
        n = len(bench.axis_names)
        self.bench = bench
        self.window_min_steps = np.broadcast_to(np.asarray(window_min_steps, dtype=np.int64), (n,)).copy()
        self.window_max_steps = np.broadcast_to(np.asarray(window_max_steps, dtype=np.int64), (n,)).copy()
        if np.any(self.window_min_steps >= self.window_max_steps):
            raise ValueError("every axis' window_min_steps must be below its window_max_steps")
        if max_agent_step_steps <= 0 or max_reset_step_steps <= 0:
            raise ValueError("the maximum steps of the guard must be positive")
        self.max_agent_step_steps = int(max_agent_step_steps)
        self.max_reset_step_steps = int(max_reset_step_steps)
        self.clipped_axes_total = 0
        self.refused_total = 0
        self._stopped = False
        positions = bench.positions_steps()
        outside = (positions < self.window_min_steps) | (positions > self.window_max_steps)
        if np.any(outside):
            raise SafetyLimitError(
                f"the bench starts outside the safety window: {self._describe(positions, outside)}; "
                "move it inside by hand or widen safety.window_min_steps / window_max_steps"
            )

    # -- delegated reads ---------------------------------------------------------------------------------------
    @property
    def axis_names(self) -> tuple[str, ...]:
        """The bench's axis names."""
        return self.bench.axis_names

    def positions_steps(self) -> NDArray[np.int64]:
        """The bench's counters (steps)."""
        return self.bench.positions_steps()

    def poll_positions(self) -> NDArray[np.int64]:
        """The counters asked of every controller now (a :class:`Pollable` bench), else the bench's counters."""
        if isinstance(self.bench, Pollable):
            return self.bench.poll_positions()
        return self.bench.positions_steps()

    def read_power(self) -> float:
        """The bench's settled reading."""
        return self.bench.read_power()

    def time_s(self) -> float:
        """The bench's clock (s)."""
        return self.bench.time_s()

    def close(self) -> None:
        """Close the bench."""
        self.bench.close()

    # -- stop --------------------------------------------------------------------------------------------------
    @property
    def stopped(self) -> bool:
        """Whether the emergency stop is set."""
        return self._stopped

    def stop(self) -> None:
        """Emergency stop: stop every axis now and refuse every move until :meth:`clear_stop`."""
        self._stopped = True  # SAFETY: set first, so a move racing this call is refused
        self.bench.stop()

    def clear_stop(self) -> None:
        """Accept moves again: clears the guard's stop and the bench's."""
        self.bench.clear_stop()
        self._stopped = False

    def room_steps(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """How far each axis may move down (≤ 0) and up (≥ 0) before leaving its window (steps)."""
        positions = self.bench.positions_steps()
        return self.window_min_steps - positions, self.window_max_steps - positions

    # -- moves -------------------------------------------------------------------------------------------------
    def move(self, steps: ArrayLike) -> MoveResult:
        """A strict move (resets, moves to neutral).

        Refused unless every axis stays in its window and within ``max_reset_step_steps``.
        """
        command = self._as_command(steps)
        positions = self.bench.positions_steps()
        too_large = np.abs(command) > self.max_reset_step_steps
        target = positions + command
        outside = (target < self.window_min_steps) | (target > self.window_max_steps)
        if np.any(too_large):
            self.refused_total += 1
            names = [self.axis_names[i] for i in np.flatnonzero(too_large)]
            raise SafetyLimitError(
                f"move {command.tolist()} refused: axes {names} exceed safety.max_reset_step_steps="
                f"{self.max_reset_step_steps}; nothing was moved"
            )
        if np.any(outside):
            self.refused_total += 1
            raise SafetyLimitError(
                f"move {command.tolist()} refused: it would leave the safety window "
                f"({self._describe(target, outside)}); nothing was moved"
            )
        return self._send(command)

    def move_agent(self, steps: ArrayLike) -> AgentMove:
        """An agent move: clipped to ``max_agent_step_steps`` and to the window, the clipped axes counted."""
        requested = self._as_command(steps)
        positions = self.bench.positions_steps()
        command = np.clip(requested, -self.max_agent_step_steps, self.max_agent_step_steps)
        command = np.clip(positions + command, self.window_min_steps, self.window_max_steps) - positions
        clipped = int(np.count_nonzero(command != requested))
        self.clipped_axes_total += clipped
        return AgentMove(sent_steps=command, clipped_axes=clipped, result=self._send(command))

    def move_to(self, target_steps: ArrayLike) -> list[MoveResult]:
        """Move to absolute counter positions in strict moves of at most ``max_reset_step_steps`` each.

        The target is checked against the window before the first move.
        """
        target = self._as_command(target_steps)
        outside = (target < self.window_min_steps) | (target > self.window_max_steps)
        if np.any(outside):
            self.refused_total += 1
            raise SafetyLimitError(
                f"move_to {target.tolist()} refused: the target is outside the safety window "
                f"({self._describe(target, outside)}); nothing was moved"
            )
        delta = target - self.bench.positions_steps()
        chunks = max(1, int(np.ceil(np.abs(delta).max(initial=0) / self.max_reset_step_steps)))
        marks = np.rint(np.outer(np.arange(chunks + 1), delta) / chunks).astype(np.int64)
        return [self.move(marks[k + 1] - marks[k]) for k in range(chunks)]

    def check_plan(self, targets_steps: ArrayLike, what: str) -> None:
        """Refuse a whole plan of absolute targets (one row per point) before its first move.

        Each target is reached by :meth:`move_to` in moves within ``max_reset_step_steps``, so the window is what
        a plan can break; the message names the first point that would leave it.
        """
        targets = np.atleast_2d(np.asarray(targets_steps))
        for k, target in enumerate(targets):
            command = self._as_command(target)
            outside = (command < self.window_min_steps) | (command > self.window_max_steps)
            if np.any(outside):
                self.refused_total += 1
                raise SafetyLimitError(
                    f"{what} refused before its first move: point {k + 1} of {len(targets)} would leave the safety "
                    f"window ({self._describe(command, outside)}); nothing was moved"
                )

    # -- helpers -----------------------------------------------------------------------------------------------
    def _as_command(self, steps: ArrayLike) -> NDArray[np.int64]:
        array = np.asarray(steps)
        n = len(self.axis_names)
        if array.shape != (n,):
            raise ValueError(f"a move needs {n} integer steps (one per axis), got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"move {array.tolist()} refused: steps must be finite numbers; nothing was moved")
        if not np.array_equal(array, np.round(array)):
            raise ValueError(f"move {array.tolist()} refused: steps must be integers; nothing was moved")
        return array.astype(np.int64)

    def _send(self, command: NDArray[np.int64]) -> MoveResult:
        if self._stopped:
            raise EmergencyStopError("the safety guard is stopped: no move is sent until clear_stop() is called")
        result = self.bench.move(command)
        if self._stopped:
            # A stop arrived during the move: report it rather than carrying on as if nothing happened.
            raise EmergencyStopError("stopped during a move; the bench was told to stop all axes")
        return result

    def _describe(self, positions: NDArray[np.int64], mask: NDArray[np.bool_]) -> str:
        parts = [
            f"{self.axis_names[i]} at {int(positions[i])}, window [{self.window_min_steps[i]}, "
            f"{self.window_max_steps[i]}]"
            for i in np.flatnonzero(mask)
        ]
        return "; ".join(parts)
