"""What a ``hold`` session is told (:class:`HoldSettings`) and what it reports (:class:`HoldSummary`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from fibercouple.config import Config
from fibercouple.errors import ConfigError


@dataclass(frozen=True)
class HoldSettings:
    """What a ``hold`` session watches for and how it re-couples.

    :param threshold: re-couple when a reading falls below this efficiency.
    :param recouple_goal: a re-coupling ends when the power exceeds this (the env's goal while re-coupling).
    :param period_s: seconds between two readings while watching (the bench's clock).
    :param duration_s: how long to hold (the bench's clock); None holds until Ctrl-C.
    :param max_episodes: episodes per re-coupling before it gives up (and tries again at the next reading).
    :param travel_warning_s: warn once when an axis' travel runs out within this, at the drift's rate (s).
    :param travel_low_share: warn once when an axis has less than this share of its window left.
    :param travel_fit_s: the drift is fitted from the re-couplings of this last stretch of time (s).
    """

    threshold: float
    recouple_goal: float
    period_s: float = 10.0
    duration_s: float | None = None
    max_episodes: int = 10
    travel_warning_s: float = 86_400.0
    travel_low_share: float = 0.1
    travel_fit_s: float = 86_400.0

    def check(self, cfg: Config) -> None:
        """Refuse settings that cannot work, naming the option."""
        lowest = cfg.env.p_min + cfg.reset.target_margin
        if not 0 < self.threshold <= self.recouple_goal:
            raise ConfigError(
                f"--threshold {self.threshold}: expected a power above 0 and at most --goal {self.recouple_goal}"
            )
        if not lowest < self.recouple_goal <= 1:
            raise ConfigError(
                f"--goal {self.recouple_goal}: expected a power in ({lowest:g}, 1] (above env.p_min + "
                "reset.target_margin)"
            )
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ConfigError(f"--period {self.period_s}: expected a number of seconds > 0")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"--duration {self.duration_s}: expected a number of seconds > 0")
        if self.max_episodes < 1:
            raise ConfigError(f"max_episodes={self.max_episodes}: expected at least 1")
        if not (math.isfinite(self.travel_warning_s) and self.travel_warning_s > 0):
            raise ConfigError(f"--travel-warning {self.travel_warning_s}: expected a time above zero such as 24h")
        if not 0 <= self.travel_low_share < 1:
            raise ConfigError(f"--travel-low-share {self.travel_low_share}: expected a share in [0, 1), e.g. 0.1")
        if not (math.isfinite(self.travel_fit_s) and self.travel_fit_s > 0):
            raise ConfigError(f"travel_fit_s={self.travel_fit_s}: expected a number of seconds > 0")


@dataclass
class HoldSummary:
    """How a session went; written to ``summary.json``.

    :param fraction_above: the share of the session's time with the laser on that the power was at or above the
        threshold (the laser's pauses count neither way: there was no light to couple).
    :param stopped_by: ``duration``, ``ctrl-c``, ``sigterm``, ``travel`` (an axis reached its window while the
        optimum drifted on: ``error`` says which and what to do) or ``error``.
    :param travel: where each axis ended in its window, the drift's rate and the time left
        (:meth:`~fibercouple.holding.travel.Travel.as_dict`).
    :param laser_off_s: the seconds the laser was off (the bench's laser pauses), and ``laser_pauses`` how often.
    """

    coupler: str
    threshold: float
    recouple_goal: float
    period_s: float
    start_time_s: float
    end_time_s: float
    readings: int
    fraction_above: float
    recouplings: int
    recouplings_reached: int
    recoupling_seconds: dict[str, float]
    recoupling_steps: dict[str, float]
    stopped_by: str
    laser_off_s: float = 0.0
    laser_pauses: int = 0
    error: str | None = None
    travel: dict[str, Any] | None = None
    files: list[str] = field(default_factory=list)

    @property
    def hours(self) -> float:
        """The session's length on the bench's clock (h)."""
        return (self.end_time_s - self.start_time_s) / 3600.0


def final_line(summary: HoldSummary) -> str:
    """The session's last line: why it ended, the share of time above the threshold, the re-couplings."""
    why = {
        "duration": "the duration ended",
        "ctrl-c": "stopped by Ctrl-C",
        "sigterm": "stopped by SIGTERM",
        "error": "stopped by an error",
        "travel": "an axis reached its safety window",
    }
    if summary.readings == 0:
        return f"hold ended ({why[summary.stopped_by]}) before its first reading"
    seconds = summary.recoupling_seconds["median"]
    median = f" (median {seconds:.1f} s)" if summary.recouplings else ""
    laser = ""
    if summary.laser_pauses:
        laser = (
            f"; the laser was off {summary.laser_off_s:.1f} s in {summary.laser_pauses} "
            f"pause{'s' if summary.laser_pauses > 1 else ''} (not counted)"
        )
    on = " with the laser on" if summary.laser_pauses else ""
    return (
        f"hold ended ({why[summary.stopped_by]}) after {summary.hours:.2f} h: {summary.fraction_above:.2%} of the "
        f"time{on} at or above {summary.threshold:g}, {summary.recouplings} re-couplings{median}, "
        f"{summary.recouplings_reached} reached the goal{laser}"
    )
