"""Pause while the laser is off: a suspender on the reference meter, in the manner of Bluesky's suspenders.

The reference meter sees a fixed fraction of the laser before the experiment. When it reads below the suspend
threshold, NaN or over-range, the bench waits — sleeping, not busy-waiting (the paper's code spun
in a ``sleep(0)`` loop) — until the reference is back above the resume threshold for ``settle_s``; past
``timeout_s`` it gives up with :class:`LaserTimeoutError`. Each pause and resume is reported in one sentence that
names the signal, its value and the thresholds.

A reference meter that does not answer at all (after the bench's retries) is not a laser that is off: its cable, its
USB port or the whole table is gone. That :class:`~fibercouple.errors.DeviceError` is raised at once, so the run
stops with a checkpoint instead of waiting out ``timeout_s`` for a laser that may be fine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from fibercouple.bench.lab.devices.powermeter import OVER_RANGE_W, is_power
from fibercouple.errors import LaserTimeoutError


class LaserSuspender:
    """Pauses while the reference meter says the laser is off (see the module docstring).

    :param read_reference_w: one reading of the reference meter (W); a
        :class:`~fibercouple.errors.DeviceError` it raises is passed on.
    :param suspend_below_w: pause when the reference reads below this.
    :param resume_above_w: resume once it reads at or above this (≥ ``suspend_below_w``).
    :param settle_s: wait this long after the laser is back, then check again before resuming.
    :param poll_s: sleep between checks while paused.
    :param timeout_s: give up after this long.
    :param report: receives (kind, sentence) for the console and the run log; kind is ``laser_pause`` or
        ``laser_resume``.
    """

    def __init__(
        self,
        read_reference_w: Callable[[], float],
        suspend_below_w: float,
        resume_above_w: float,
        settle_s: float,
        poll_s: float,
        timeout_s: float,
        report: Callable[[str, str], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if resume_above_w < suspend_below_w:
            raise ValueError(f"resume_above_w={resume_above_w} must be ≥ suspend_below_w={suspend_below_w}")
        self.read_reference_w = read_reference_w
        self.suspend_below_w = suspend_below_w
        self.resume_above_w = resume_above_w
        self.settle_s, self.poll_s, self.timeout_s = settle_s, poll_s, timeout_s
        self.report = report or (lambda kind, message: None)
        self.sleep, self.clock = sleep, clock
        self.pauses = 0
        self.paused_s = 0.0

    def _read(self) -> tuple[float | None, str]:
        value = self.read_reference_w()  # a DeviceError (no answer) is raised: a device fault, not a laser state
        if math.isnan(value):
            return None, "the reference meter reads NaN"
        if abs(value) >= OVER_RANGE_W:
            return None, f"the reference meter is over range ({value:.3g})"
        return value, f"the reference power {value:.3g} W"

    def is_on(self, reference_w: float) -> bool:
        """Whether one reference reading (W) says the laser is on: a number at or above the pause threshold."""
        return is_power(reference_w) and reference_w >= self.suspend_below_w

    def _ok(self, value: float | None, threshold: float) -> bool:
        return value is not None and value >= threshold

    def check(self) -> float:
        """Return at once if the laser is on; otherwise pause until it is back. Returns the reference (W)."""
        value, what = self._read()
        if self._ok(value, self.suspend_below_w):
            assert value is not None
            return value
        start = self.clock()
        self.pauses += 1
        self.report(
            "laser_pause",
            f"laser check: {what} is below the pause threshold {self.suspend_below_w:.3g} W; pausing until it is "
            f"≥ {self.resume_above_w:.3g} W, checking every {self.poll_s:g} s, giving up after {self.timeout_s:g} s",
        )
        while True:
            if self.clock() - start > self.timeout_s:
                self.paused_s += self.clock() - start
                raise LaserTimeoutError(
                    f"the laser has been off for more than lab.laser_timeout_s={self.timeout_s:g} s (last: {what}); "
                    "check the laser and the reference meter, then resume the run"
                )
            self.sleep(self.poll_s)
            value, what = self._read()
            if self._ok(value, self.resume_above_w):
                self.sleep(self.settle_s)
                value, what = self._read()
                if self._ok(value, self.resume_above_w):
                    paused = self.clock() - start
                    self.paused_s += paused
                    self.report(
                        "laser_resume",
                        f"laser check: {what} is back above {self.resume_above_w:.3g} W after {paused:.1f} s; resuming",
                    )
                    assert value is not None
                    return value
