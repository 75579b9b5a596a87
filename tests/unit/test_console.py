"""The one status line: in place on a terminal, a line per interval elsewhere; training's progress uses it too."""

from __future__ import annotations

import io

from fibercouple.agents.progress import Reporter
from fibercouple.console import ConsoleLine


def test_a_terminal_line_is_rewritten_in_place_and_messages_go_above_it() -> None:
    out = io.StringIO()
    line = ConsoleLine(out, 3600.0, live=True)
    line.status("watching, P 0.91")
    line.status("watching, P 0.90")
    line.message("re-coupled in 3 moves")
    assert out.getvalue() == "\r\x1b[2Kwatching, P 0.91\r\x1b[2Kwatching, P 0.90\r\x1b[2Kre-coupled in 3 moves\n"


def test_elsewhere_a_line_is_written_once_per_interval() -> None:
    out = io.StringIO()
    line = ConsoleLine(out, 3600.0, live=False)
    line.status("first")  # at once
    line.status("second")  # within the interval: not shown
    line.message("a message always")
    assert out.getvalue() == "first\na message always\n"
    waiting = ConsoleLine(io.StringIO(), 3600.0, live=False, wait_first=True)
    assert not waiting.due()


def test_trainings_progress_lines_go_through_it() -> None:
    out = io.StringIO()
    reporter = Reporter(100, interval_s=0.0, stream=out, live=False)
    reporter.update(10, 0.5, 0.1, 0.9)
    text = out.getvalue()
    assert text.startswith("step 10/100 (10%), elapsed 0:00:00") and "success 50%, fail 10%" in text
