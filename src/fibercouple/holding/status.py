"""``status.json`` of a hold session: what it is doing now, for ``fibercouple serve`` (which only reads files).

Rewritten whole (never half-written) as the session goes: its state (watching, re-coupling at episode and step, or
ended and why), the power, every axis' counter against its window, the travel left and the drift, the last alert, a
cavity's last trace, and while it runs its PID and the command that stops it safely.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.safety import SafetyGuard
from fibercouple.holding.travel import Travel
from fibercouple.store.jsonfile import write_json

if TYPE_CHECKING:
    from fibercouple.holding.records import HoldSettings


@dataclass(frozen=True)
class HoldNow:
    """A session's state at one moment.

    :param state: ``starting``, ``watching`` or ``re-coupling``.
    :param episode: the re-coupling's episode (from 1; 0 while watching), and ``step`` its step.
    :param elapsed_s: the time since the session's first reading (the bench's clock), None before it.
    :param last_alert: the last alert raised (kind, message, time_s), None if none was.
    """

    state: str
    power: float
    episode: int
    step: int
    recouplings: int
    elapsed_s: float | None
    last_alert: dict[str, Any] | None


def write_status(
    path: Path,
    now: HoldNow,
    settings: HoldSettings,
    guard: SafetyGuard,
    counters: NDArray[np.int64] | None,
    travel: Travel | None,
    ended: str | None = None,
) -> Path:
    """Write ``status.json`` for ``now``; ``ended`` is the summary's ``stopped_by`` once the session is over.

    :param counters: the counters last read (none is asked of the controllers here: one that froze has already
        ended the session, and its status must still be written).
    """
    names = guard.axis_names
    pid = os.getpid()
    status = {
        "state": "ended" if ended else now.state,
        "stopped_by": ended,
        "hours": None if now.elapsed_s is None else now.elapsed_s / 3600,
        "power": now.power,
        "threshold": settings.threshold,
        "episode": now.episode,
        "max_episodes": settings.max_episodes,
        "step": now.step,
        "recouplings": now.recouplings,
        "counters": None if counters is None else {n: int(c) for n, c in zip(names, counters, strict=True)},
        "window": {
            n: [int(lo), int(hi)]
            for n, lo, hi in zip(names, guard.window_min_steps, guard.window_max_steps, strict=True)
        },
        "travel": None if travel is None else travel.as_dict(),
        "trace": _trace_of(guard),
        "last_alert": now.last_alert,
        "pid": None if ended else pid,
        "stop_command": None if ended else f"kill -TERM {pid}",
        "updated": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    return write_json(path, status)


def _trace_of(guard: SafetyGuard) -> dict[str, Any] | None:
    """A cavity table's last trace (its scope's snapshot), or None for a fiber's meter and the testbed."""
    snapshot = getattr(getattr(guard.bench, "fiber", None), "snapshot", None)
    return snapshot() if callable(snapshot) else None
