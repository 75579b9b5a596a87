from __future__ import annotations

import math

import pytest

from fibercouple.bench.lab.devices.errors import DeviceTimeoutError
from fibercouple.bench.lab.laser import LaserSuspender, LaserTimeoutError


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds

    def __call__(self) -> float:
        return self.now


def _suspender(readings: list[object], clock: FakeClock, events: list[tuple[str, str]], timeout_s: float = 60.0):
    values = iter(readings)

    def read() -> float:
        value = next(values)
        if isinstance(value, Exception):
            raise value
        return float(value)  # type: ignore[arg-type]

    return LaserSuspender(
        read,
        3e-4,
        3.5e-4,
        settle_s=2.0,
        poll_s=1.0,
        timeout_s=timeout_s,
        report=lambda kind, message: events.append((kind, message)),
        sleep=clock.sleep,
        clock=clock,
    )


def test_a_lit_laser_passes_without_sleeping() -> None:
    clock, events = FakeClock(), []
    assert _suspender([4e-4], clock, events).check() == 4e-4
    assert clock.sleeps == [] and events == []


@pytest.mark.parametrize(
    ("bad", "said"),
    [
        (1e-7, "reference power 1e-07 W"),
        (math.nan, "reads NaN"),
        (9.9e37, "over range"),
    ],
)
def test_a_failure_pauses_by_sleeping_until_the_laser_is_back(bad: object, said: str) -> None:
    clock, events = FakeClock(), []
    # bad, still bad, back (above resume), still back after the settle time
    suspender = _suspender([bad, bad, 3.2e-4, 4e-4, 4e-4], clock, events)
    assert suspender.check() == 4e-4
    assert [k for k, _ in events] == ["laser_pause", "laser_resume"]
    assert said in events[0][1] and "below the pause threshold 0.0003 W" in events[0][1]
    # 3.2e-4 is above the pause threshold but below the resume threshold: still paused
    assert clock.sleeps == [1.0, 1.0, 1.0, 2.0]
    assert suspender.pauses == 1 and suspender.paused_s == pytest.approx(5.0)


def test_a_long_outage_gives_up_with_a_clear_error() -> None:
    clock, events = FakeClock(), []
    suspender = _suspender([1e-7] * 100, clock, events, timeout_s=5.0)
    with pytest.raises(LaserTimeoutError, match=r"lab.laser_timeout_s=5 s"):
        suspender.check()


def test_thresholds_are_validated_as_a_pair() -> None:
    with pytest.raises(ValueError, match="resume_above_w"):
        LaserSuspender(lambda: 1.0, 3e-4, 2e-4, 1, 1, 1)


def test_a_reference_meter_that_does_not_answer_is_a_device_fault_not_a_pause() -> None:
    clock, events = FakeClock(), []
    suspender = _suspender([DeviceTimeoutError("reference meter (PM160 1)", "no answer")], clock, events)
    with pytest.raises(DeviceTimeoutError, match="no answer"):
        suspender.check()
    assert events == [] and clock.sleeps == [] and suspender.pauses == 0
