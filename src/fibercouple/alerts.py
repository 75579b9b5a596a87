"""Alerts: a command of the lab's choosing, run when a table that nobody watches needs a person.

``--alert CMD`` (on ``hold``, ``train`` and ``commission``) names a program and its arguments (split as a shell
would, run without a shell). It runs once per event, with the event in environment variables —
``FIBERCOUPLE_ALERT_KIND``, ``FIBERCOUPLE_ALERT_MESSAGE``, ``FIBERCOUPLE_ALERT_SOURCE`` — and as one JSON object on
its standard input (``kind``, ``message``, ``source``, ``time`` and the event's figures). The events:

| kind | when |
|---|---|
| ``coupling-lost`` | (hold) below the threshold through ``recouplings`` re-couplings in a row, or for ``lost`` |
| ``coupling-regained`` | (hold) the power is above the threshold again after a ``coupling-lost`` |
| ``travel-low`` | (hold) an axis' travel runs out within ``travel`` at the drift's rate, or less than the hold's |
| | ``--travel-low-share`` of it is left |
| ``laser-off`` | the laser has been off (the reference meter dark) for ``laser`` |
| ``fault`` | the command stopped on a device fault or another error: the message is its sentence |
| ``finished`` | the command ended as planned |

``--alert-after`` sets the thresholds: ``recouplings=N`` (default 3), ``lost=TIME`` (default 30m), ``laser=TIME``
(default 10m), ``travel=TIME`` (default 24h); a TIME is ``90s``, ``30m``, ``2h`` or ``1d``. The program must exist
and be executable when the command starts (an empty ``--alert`` is refused). An alert command that fails or hangs
(it is given 30 s) is tried once more, then said on the console and in the session's log (``hold``, which logs every
alert), and never stops the command. This module imports nothing of the package but its errors, so every layer can
raise alerts.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Any

from fibercouple.durations import parse_duration
from fibercouple.errors import ConfigError

#: How long an alert command may run before it is given up on (s).
ALERT_TIMEOUT_S = 30.0
KINDS = ("coupling-lost", "coupling-regained", "travel-low", "laser-off", "fault", "finished")
#: The settings of ``--alert-after`` that take a TIME.
_TIMES = ("lost", "laser", "travel")


@dataclass(frozen=True)
class AlertRules:
    """When an alert is raised (see the module docstring)."""

    recouplings: int = 3
    lost_s: float = 1800.0
    laser_s: float = 600.0
    travel_s: float = 86_400.0


def parse_alert_after(texts: Iterable[str]) -> AlertRules:
    """The rules of ``--alert-after KEY=VALUE`` (repeatable): recouplings=N, or lost, laser or travel=TIME."""
    rules = AlertRules()
    for text in texts:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or key not in ("recouplings", *_TIMES):
            raise ConfigError(
                f"--alert-after {text!r}: expected recouplings=N, lost=TIME, laser=TIME or travel=TIME (e.g. lost=30m)"
            )
        if key == "recouplings":
            if not value.strip().isdigit() or int(value) < 1:
                raise ConfigError(f"--alert-after recouplings={value!r}: expected a whole number of at least 1")
            rules = replace(rules, recouplings=int(value))
        else:
            seconds = parse_duration(value, f"--alert-after {key}={value!r}")
            rules = replace(
                rules,
                lost_s=seconds if key == "lost" else rules.lost_s,
                laser_s=seconds if key == "laser" else rules.laser_s,
                travel_s=seconds if key == "travel" else rules.travel_s,
            )
    return rules


class Alerter:
    """Raises alerts for one command (``command`` None: none is raised, the events are still followed).

    :param source: what the alert is about, e.g. ``hold runs/hold-20261215`` (in every alert).
    :param echo: where a line about each alert, and about an alert command that failed, goes.
    """

    def __init__(
        self,
        command: str | None,
        rules: AlertRules | None = None,
        source: str = "",
        echo: Callable[[str], None] = print,
    ) -> None:
        self.argv = _argv(command) if command is not None else None
        #: Told of every alert that could not be delivered (after its retry): the session's log keeps it.
        self.on_failure: Callable[[str], None] | None = None
        #: Told of every alert as it is raised (kind, message): the session's log keeps it.
        self.on_send: Callable[[str, str], None] | None = None
        self.rules = rules or AlertRules()
        self.source = source
        self.echo = echo
        self.sent: list[dict[str, Any]] = []
        self._laser_timer: threading.Timer | None = None
        self._lock = threading.Lock()

    def send(self, kind: str, message: str, **figures: Any) -> None:
        """Raise an alert now (see the module docstring); never raises."""
        event = {"kind": kind, "message": message, "source": self.source, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        event.update(figures)
        with self._lock:
            self.sent.append(event)
        if self.argv is None:
            return
        if self.on_send is not None:
            self.on_send(kind, message)
        env = {
            **os.environ,
            "FIBERCOUPLE_ALERT_KIND": kind,
            "FIBERCOUPLE_ALERT_MESSAGE": message,
            "FIBERCOUPLE_ALERT_SOURCE": self.source,
        }
        problem = ""
        for attempt in (1, 2):  # a failed alert is tried once more before it is given up
            problem = self._run(self.argv, json.dumps(event, default=str), env)
            if not problem:
                self.echo(f"alert sent: {kind}")
                return
            if attempt == 1:
                self.echo(f"note: the {kind} alert failed ({problem}); trying once more")
        text = f"the {kind} alert could not be sent ({problem}): {message}"
        self.echo(f"note: {text}")
        if self.on_failure is not None:
            self.on_failure(text)

    @staticmethod
    def _run(argv: list[str], payload: str, env: dict[str, str]) -> str:
        """Run the alert command once; what went wrong, or "" when it ran and ended with status 0."""
        try:
            done = subprocess.run(
                argv, input=payload, text=True, env=env, capture_output=True, timeout=ALERT_TIMEOUT_S, check=False
            )
        except (OSError, subprocess.TimeoutExpired) as err:
            return f"{shlex.join(argv)} could not run: {err}"
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or [""]
            return f"status {done.returncode}: {tail[0]}" if tail[0] else f"status {done.returncode}"
        return ""

    def bench_event(self, kind: str, message: str) -> None:
        """A bench event: a laser pause starts the clock of ``laser-off``, its end stops it."""
        if kind == "laser_pause":
            self._cancel_laser()
            timer = threading.Timer(self.rules.laser_s, self._laser_off, args=(message,))
            timer.daemon = True
            self._laser_timer = timer
            timer.start()
        elif kind == "laser_resume":
            self._cancel_laser()

    def close(self) -> None:
        """No more alerts from the bench (a laser pause that outlasts the command raises none)."""
        self._cancel_laser()

    def _laser_off(self, message: str) -> None:
        minutes = self.rules.laser_s / 60
        self.send("laser-off", f"the laser has been off for {minutes:g} min: {message}", laser_off_s=self.rules.laser_s)

    def _cancel_laser(self) -> None:
        if self._laser_timer is not None:
            self._laser_timer.cancel()
            self._laser_timer = None


class CouplingWatch:
    """``coupling-lost`` and ``coupling-regained`` for a hold: fed each reading and each re-coupling's outcome."""

    def __init__(self, alerter: Alerter, threshold: float) -> None:
        self.alerter = alerter
        self.threshold = threshold
        self.failed_in_row = 0
        self.below_since_s: float | None = None
        self.lost = False

    def reading(self, time_s: float, power: float) -> None:
        """A reading of the power on the bench's clock (s)."""
        if power >= self.threshold:
            if self.lost:
                self.alerter.send("coupling-regained", f"the power is back above {self.threshold:g}: P {power:.3f}",
                                  power=power)  # fmt: skip
            self.lost, self.failed_in_row, self.below_since_s = False, 0, None
            return
        if self.below_since_s is None:
            self.below_since_s = time_s
        below_s = time_s - self.below_since_s
        if not self.lost and below_s >= self.alerter.rules.lost_s:
            self._lose(f"the power has been below {self.threshold:g} for {below_s / 60:.0f} min: P {power:.3f}", power)

    def recoupling(self, reached: bool, power: float) -> None:
        """A re-coupling ended (``reached``: at the goal)."""
        self.failed_in_row = 0 if reached else self.failed_in_row + 1
        rules = self.alerter.rules
        if not self.lost and self.failed_in_row >= rules.recouplings:
            self._lose(
                f"{self.failed_in_row} re-couplings in a row did not bring the power back above {self.threshold:g}: "
                f"P {power:.3f}",
                power,
            )

    def _lose(self, message: str, power: float) -> None:
        self.lost = True
        self.alerter.send("coupling-lost", message, power=power, failed_recouplings=self.failed_in_row)


def _argv(command: str) -> list[str]:
    try:
        argv = shlex.split(command)
    except ValueError as err:
        raise ConfigError(f"--alert {command!r} cannot be read as a command ({err})") from None
    if not argv:
        raise ConfigError(
            "--alert is empty: give the command to run, e.g. --alert 'mail -s fibercouple lab@example.org'"
        )
    program = argv[0]
    found = shutil.which(program)
    if found is None:
        where = "is not a file" if os.sep in program else "is not on PATH"
        if os.sep in program and os.path.isfile(program):
            where = "is not executable (chmod +x)"
        raise ConfigError(f"--alert {command!r}: the program {program!r} {where}; the first alert would be lost")
    return argv
