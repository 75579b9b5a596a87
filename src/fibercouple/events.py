"""One event fan-out: a bench's laser pauses, retries and stops, told to every sink that wants them, in order.

The sinks that keep an event (a log) come before those that only show or send it, so that an event on the screen or
in an alert is never missing from the log. Like :mod:`fibercouple.stops`, it imports nothing, so every layer may
use it.
"""

from __future__ import annotations

from collections.abc import Callable

#: Where an event goes: ``sink(kind, message)``.
EventSink = Callable[[str, str], None]


class EventFanOut:
    """An event sink that tells each of its sinks, in the order they were given.

    :param sinks: the sinks; a None is skipped (an option not given).
    """

    def __init__(self, *sinks: EventSink | None) -> None:
        self.sinks: list[EventSink] = [s for s in sinks if s is not None]

    def add(self, sink: EventSink, first: bool = False) -> None:
        """Tell ``sink`` too (``first``: before the others: a log opened later)."""
        if first:
            self.sinks.insert(0, sink)
        else:
            self.sinks.append(sink)

    def remove(self, sink: EventSink) -> None:
        """Tell ``sink`` no more (a log that closed)."""
        self.sinks = [s for s in self.sinks if s is not sink]

    def __call__(self, kind: str, message: str) -> None:
        """One event, to every sink."""
        for sink in list(self.sinks):
            sink(kind, message)
