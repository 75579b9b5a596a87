"""The one event fan-out: every sink told, in order, the log before the screen; a sink added late goes first."""

from __future__ import annotations

from fibercouple.events import EventFanOut


def test_each_sink_is_told_in_order_and_a_log_opened_later_goes_first() -> None:
    told: list[tuple[str, str, str]] = []

    def sink(name: str):  # type: ignore[no-untyped-def]
        return lambda kind, message: told.append((name, kind, message))

    screen, log = sink("screen"), sink("log")
    fan = EventFanOut(screen, None)  # an option not given is no sink
    fan("retry", "a")
    fan.add(log, first=True)
    fan("laser_pause", "b")
    fan.remove(log)
    fan("laser_resume", "c")
    assert told == [
        ("screen", "retry", "a"),
        ("log", "laser_pause", "b"),
        ("screen", "laser_pause", "b"),
        ("screen", "laser_resume", "c"),
    ]
