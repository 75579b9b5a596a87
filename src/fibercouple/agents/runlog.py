"""The one log of a training run: what is written to the step log and what a person watching sees.

Every event of a run — a note when it opens, a checkpoint, a goal change, an evaluation, a laser pause or a retry of
the bench, demonstrations and prior data, an error — goes through :class:`RunLog`: into the step log's ``events``
table first, then onto the progress display, so an event that was shown is never missing from the log (a Ctrl-C
right after a printed line finds it written).
"""

from __future__ import annotations

from collections.abc import Callable

from fibercouple.agents.progress import Reporter
from fibercouple.events import EventFanOut
from fibercouple.store.steplog import StepLog


class RunLog:
    """The step log and the progress display of one run, and the training step their events belong to.

    :param steplog: the run's SQLite log (``None`` logs nothing: a command that only shows).
    :param reporter: the progress display.
    :param relay: also told every bench event, once logged (an alerter's ``bench_event``: ``laser-off``).
    """

    def __init__(
        self, steplog: StepLog | None, reporter: Reporter, relay: Callable[[str, str], None] | None = None
    ) -> None:
        self.steplog = steplog
        self.reporter = reporter
        self.relay = relay
        #: The current training step (the model's, once it exists).
        self.step: Callable[[], int] = lambda: 0

    def event(self, kind: str, message: str, step: int | None = None, show: bool = True) -> None:
        """Log ``message`` as an event of ``kind`` at ``step`` (default: the current one), then show it."""
        if self.steplog is not None:
            self.steplog.log_event(self.step() if step is None else step, kind, message)
        if show:
            self.reporter.line(message)

    def line(self, message: str) -> None:
        """Show ``message`` without logging it (what the step log already holds in its rows)."""
        self.reporter.line(message)

    def bench_event(self, kind: str, message: str) -> None:
        """Where the benches report pauses, retries and stops (an :data:`~fibercouple.bench.factory.EventSink`)."""
        EventFanOut(self.event, self.relay)(kind, message)

    def close(self) -> None:
        """End the display and close the step log."""
        try:
            self.reporter.close()
        finally:
            if self.steplog is not None:
                self.steplog.close()
