"""What a person watching a run sees: a progress bar on a terminal, periodic lines in a log file."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from fibercouple.console import ConsoleLine


def clock_text(seconds: float) -> str:
    """Seconds as h:mm:ss."""
    seconds = int(max(0, seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}"


class Reporter:
    """Progress of a training run: steps, elapsed and remaining time, and the recent success rate.

    On a terminal it draws a live bar; otherwise (a log file, a service) it prints a line every ``interval_s``.
    Messages (evaluations, checkpoints, warnings) go through :meth:`line` so they do not garble the bar.
    """

    def __init__(
        self,
        total_steps: int,
        start_step: int = 0,
        interval_s: float = 30.0,
        stream: TextIO | None = None,
        live: bool | None = None,
    ) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.console = Console(file=self.stream, highlight=False, soft_wrap=True)
        self.live = self.stream.isatty() if live is None else live
        self.total_steps = total_steps
        self.start_step = start_step
        self.interval_s = interval_s
        self._t0 = time.monotonic()
        self._line = ConsoleLine(self.stream, interval_s, live=False, wait_first=True)  # without the live bar
        self._status = ""
        self.learner_status = ""  # the asynchronous learner's figures, when it runs
        self.watch_status = ""  # a residual agent's tests beside its aligner's (fibercouple.agents.watch)
        self._progress: Progress | None = None
        self._task = None
        if self.live:
            self._progress = Progress(
                TextColumn("[bold]training"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("left"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[status]}"),
                console=self.console,
                transient=False,
            )
            self._task = self._progress.add_task("train", total=total_steps, completed=start_step, status="")
            self._progress.start()

    def line(self, message: str) -> None:
        """Print a message above the bar (or as a line)."""
        self.console.print(message)

    def update(self, step: int, success_rate: float | None, fail_rate: float | None, goal: float) -> None:
        """Record the progress at ``step``; a line is printed every ``interval_s`` when there is no live bar."""
        parts = [f"goal {goal:.3f}"]
        if success_rate is not None and fail_rate is not None:
            parts.append(f"success {success_rate:.0%}, fail {fail_rate:.0%} (last 100 episodes)")  # exploring too
        if self.watch_status:
            parts.append(self.watch_status)
        if self.learner_status:
            parts.append(self.learner_status)
        self._status = ", ".join(parts)
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, completed=step, status=self._status)
            return
        if self._line.due():
            self._line.status(self.progress_line(step))

    def progress_line(self, step: int) -> str:
        """One line: step, share done, elapsed and remaining time, speed, and the status."""
        elapsed = time.monotonic() - self._t0
        done = step - self.start_step
        rate = done / elapsed if elapsed > 0 else 0.0
        remaining = (self.total_steps - step) / rate if rate > 0 else float("nan")
        left = clock_text(remaining) if remaining == remaining else "?"
        return (
            f"step {step}/{self.total_steps} ({step / self.total_steps:.0%}), elapsed {clock_text(elapsed)}, "
            f"left {left}, {rate:.1f} steps/s; {self._status}"
        )

    def close(self) -> None:
        """End the live bar."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
