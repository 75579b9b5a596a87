"""The one live status line of a long command (``train``, ``hold``).

Rewritten in place on a terminal, a line every ``interval_s`` of wall time otherwise (a log file, a service), with
messages printed above it. It imports nothing of the package, so every layer may show its status through it.
"""

from __future__ import annotations

import math
import time
from typing import TextIO

#: Back to the start of the line and clear it (a terminal's status line rewritten in place).
_CLEAR = "\r\x1b[2K"


class ConsoleLine:
    """See the module docstring.

    :param live: rewrite the line in place (default: whether ``stream`` is a terminal).
    :param wait_first: without ``live``, the first line after ``interval_s`` (default: at once).
    """

    def __init__(self, stream: TextIO, interval_s: float, live: bool | None = None, wait_first: bool = False) -> None:
        self.stream = stream
        self.live = stream.isatty() if live is None else live
        self.interval_s = interval_s
        self._last = time.monotonic() if wait_first else -math.inf
        self._shown = False

    def due(self) -> bool:
        """Whether a status line would be shown now (live: always; else once ``interval_s`` has passed)."""
        return self.live or time.monotonic() - self._last >= self.interval_s

    def status(self, text: str) -> None:
        """Show the status (in place, or as a line when one is due)."""
        if self.live:
            self.stream.write(_CLEAR + text)
            self.stream.flush()
            self._shown = True
        elif self.due():
            self._last = time.monotonic()
            self.stream.write(text + "\n")
            self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own, above the status."""
        if self.live and self._shown:
            self.stream.write(_CLEAR)
        self.stream.write(text + "\n")
        self.stream.flush()
