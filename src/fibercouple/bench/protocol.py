"""The hardware abstraction: what the env needs from a bench, as small protocols.

A bench moves all mirror axes at once by integer steps and reports the coupling efficiency sampled *during* the
move plus one settled reading after it. The virtual testbed, the real table and the safety guard that wraps
either all satisfy :class:`Bench`, so the env never knows which one it drives.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MoveResult:
    """What one move of all axes observed.

    :param in_motion: efficiencies sampled along the path, oldest first; the virtual bench samples m points at
        equal fractions of the move, both ends included.
    :param settled: one efficiency reading after every axis stopped.
    :param duration_s: the move's duration on the bench's clock (s).
    :param positions_steps: the controller counters after the move (steps).
    :param sample_times_s: the time of each in-motion sample relative to the move's start (s).
    """

    in_motion: NDArray[np.float64]
    settled: float
    duration_s: float
    positions_steps: NDArray[np.int64]
    sample_times_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


@runtime_checkable
class PowerReadable(Protocol):
    """A bench that reads the coupling efficiency."""

    def read_power(self) -> float:
        """One settled efficiency reading (0 to 1, may slightly exceed 1 on a miscalibrated table)."""
        ...


@runtime_checkable
class StepMovable(Protocol):
    """A bench whose axes move by relative integer steps."""

    @property
    def axis_names(self) -> tuple[str, ...]:
        """The axis names, in the order of every step vector."""
        ...

    def positions_steps(self) -> NDArray[np.int64]:
        """The controller counters (steps): where the bench believes each axis is."""
        ...

    def move(self, steps: NDArray[np.int64]) -> MoveResult:
        """Move every axis by ``steps`` (relative, all at once) and wait until all have stopped."""
        ...


@runtime_checkable
class Stoppable(Protocol):
    """A bench that can be stopped at once, from another thread or a signal handler."""

    def stop(self) -> None:
        """Stop every axis at once; every later move raises EmergencyStopError until :meth:`clear_stop`."""
        ...

    def clear_stop(self) -> None:
        """Accept moves again after :meth:`stop`."""
        ...


@runtime_checkable
class Closable(Protocol):
    """A bench that releases its hardware."""

    def close(self) -> None:
        """Release the hardware (or the simulation); nothing moves afterwards."""
        ...


@runtime_checkable
class Clocked(Protocol):
    """A bench with a clock."""

    def time_s(self) -> float:
        """The bench's clock (s): simulated on the virtual testbed, wall time on the table."""
        ...


@runtime_checkable
class Bench(PowerReadable, StepMovable, Stoppable, Closable, Clocked, Protocol):
    """Everything the env needs: power, relative moves, stop, close and a clock."""


@runtime_checkable
class Restartable(Protocol):
    """A bench that can return to its initial state without moving anything (simulations only)."""

    def restart(self, rng: np.random.Generator) -> None:
        """Back to the initial state, with a new random source."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """The full state, for a checkpoint."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        ...

    @property
    def varies(self) -> bool:
        """Whether every episode runs on a testbed drawn anew (domain randomisation)."""
        ...

    def seed_variation(self, rng: np.random.Generator) -> None:
        """The random source of those draws."""
        ...

    def new_episode(self) -> dict[str, Any] | None:
        """An episode begins: draw its testbed if the bench varies; returns the draw as plain data (None if not)."""
        ...


@runtime_checkable
class Waitable(Protocol):
    """A bench with a simulated clock that lets time pass without a move (the virtual testbed).

    A real table's clock is the wall clock: whoever waits on it sleeps.
    """

    def wait(self, duration_s: float) -> float:
        """Advance the clock by ``duration_s`` seconds; returns the clock (s)."""
        ...


@runtime_checkable
class Pollable(Protocol):
    """A bench whose controllers can be asked how they are, without a move (the table).

    A bench that only watches (``hold`` between re-couplings) polls them, so that a controller that froze or was
    moved by someone else is noticed then, not at the next move.
    """

    def poll_positions(self) -> NDArray[np.int64]:
        """Ask every controller for its counter now (steps); one that does not answer is a device error."""
        ...
