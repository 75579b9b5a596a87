"""Faults to rehearse on the emulated table: ``KIND[@TARGET][:WHEN]``, as ``lab emulate --fault`` takes them.

| kind | target | what happens |
|---|---|---|
| ``drop`` | an axis (default the first), ``fiber`` or ``reference`` | the next N replies are lost (default 1) |
| ``freeze`` | an axis (default the first) | the controller stops answering anything, for good |
| ``laser-off`` | — | the laser goes off (the reference meter reads nothing) |
| ``nan`` | ``fiber`` (default) or ``reference`` | the meter answers NaN |
| ``over-range`` | ``fiber`` (default) or ``reference`` | the meter answers its over-range marker, 9.9e37 |
| ``vanish`` | — | every instrument disappears (USB unplugged, power cut): connections cut, ports closed |

``WHEN`` is ``T`` (seconds after the first client connects to any of the table's instruments, default 0) or
``T+D`` (then for D seconds, after which the fault clears; ``vanish`` and ``freeze`` never clear). For ``drop``,
``WHEN`` may end in ``xN`` for N replies: ``drop@m2x:30x3`` drops three replies of m2x's controller 30 s after the
first connection.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fibercouple.errors import ConfigError

if TYPE_CHECKING:
    from fibercouple.bench.emulators.lab import EmulatedLab

KINDS = ("drop", "freeze", "laser-off", "nan", "over-range", "vanish")
METERS = ("fiber", "reference")
_SYNTAX = re.compile(
    r"(?P<kind>[a-z-]+)(?:@(?P<target>[A-Za-z0-9_]+))?"
    r"(?::(?P<at>\d+(?:\.\d*)?)(?:\+(?P<duration>\d+(?:\.\d*)?))?(?:x(?P<count>\d+))?)?"
)


@dataclass(frozen=True)
class Fault:
    """One fault of the plan.

    :param kind: one of :data:`KINDS`.
    :param target: an axis name, ``fiber`` or ``reference``, or None for the kind's default.
    :param at_s: seconds after the start.
    :param duration_s: how long it lasts (None: until the emulator stops).
    :param count: replies to drop (``drop`` only).
    """

    kind: str
    target: str | None = None
    at_s: float = 0.0
    duration_s: float | None = None
    count: int = 1

    def describe(self) -> str:
        """The fault in a few words, for the emulator's console."""
        what = self.kind + (f" on {self.target}" if self.target else "")
        if self.kind == "drop":
            what += f" ({self.count} repl{'y' if self.count == 1 else 'ies'})"
        when = f"at {self.at_s:g} s" + (f" for {self.duration_s:g} s" if self.duration_s is not None else "")
        return f"{what} {when}"


#: The latest start and the longest duration of a rehearsed fault (s).
MAX_FAULT_TIME_S = 86_400.0


def parse_fault(text: str, axis_names: tuple[str, ...]) -> Fault:
    """``KIND[@TARGET][:WHEN]`` (see the module docstring); a bad one is a ConfigError that shows the syntax."""
    match = _SYNTAX.fullmatch(text.strip())
    expected = f"expected KIND[@TARGET][:T[+D][xN]] with KIND one of {', '.join(KINDS)}"
    if match is None or match["kind"] not in KINDS:
        raise ConfigError(f"--fault {text!r}: {expected}")
    kind, target = match["kind"], match["target"]
    allowed: tuple[str, ...] = {
        "drop": (*axis_names, *METERS),
        "freeze": axis_names,
        "nan": METERS,
        "over-range": METERS,
    }.get(kind, ())
    if target is not None and target not in allowed:
        where = f"one of {', '.join(allowed)}" if allowed else "no target"
        raise ConfigError(f"--fault {text!r}: {kind} takes {where}, not {target!r}")
    if match["count"] is not None and kind != "drop":
        raise ConfigError(f"--fault {text!r}: only drop takes a count (xN)")
    if match["duration"] is not None and kind in ("vanish", "freeze", "drop"):
        raise ConfigError(f"--fault {text!r}: {kind} does not clear by itself, so it takes no +D")
    for part, value in (("T", match["at"]), ("D", match["duration"])):
        # A timer thread takes at most about 49 days; a rehearsal is minutes long.
        if value is not None and float(value) > MAX_FAULT_TIME_S:
            raise ConfigError(f"--fault {text!r}: {part}={value} s is more than a day ({MAX_FAULT_TIME_S:g} s)")
    return Fault(
        kind=kind,
        target=target,
        at_s=float(match["at"] or 0.0),
        duration_s=None if match["duration"] is None else float(match["duration"]),
        count=int(match["count"] or 1),
    )


def apply(lab: EmulatedLab, fault: Fault, on: bool = True) -> None:
    """Start (``on``) or clear a fault on ``lab`` now."""
    if fault.kind == "laser-off":
        lab.laser(not on)
    elif fault.kind in ("nan", "over-range"):
        meter = lab.reference if fault.target == "reference" else lab.fiber
        assert meter is not None
        if fault.kind == "nan":
            meter.faults.nan = on
        else:
            meter.faults.over_range = on
    elif fault.kind == "drop" and on:
        if fault.target in METERS:
            meter = lab.reference if fault.target == "reference" else lab.fiber
            assert meter is not None
            meter.faults.drop_replies += fault.count
        else:
            lab.controller(fault.target or lab.cfg.testbed.axis_names[0]).faults.drop_replies += fault.count
    elif fault.kind == "freeze" and on:
        lab.controller(fault.target or lab.cfg.testbed.axis_names[0]).faults.frozen = True
    elif fault.kind == "vanish" and on:
        lab.close()


class FaultSchedule:
    """Runs a plan of faults on ``lab`` in a background thread, from :meth:`start` on.

    :param report: receives one sentence as each fault starts and clears.
    """

    def __init__(self, lab: EmulatedLab, faults: list[Fault], report: Callable[[str], None] = print) -> None:
        """See the class docstring."""
        self.lab, self.faults, self.report = lab, faults, report
        self._stop = threading.Event()
        self._timers: list[threading.Timer] = []

    def start(self, after: threading.Event | None = None) -> None:
        """Arm every fault of the plan, counting from now, or from when ``after`` is set (the first connection)."""
        if after is not None:

            def arm_when_set() -> None:
                while not after.wait(0.05):
                    if self._stop.is_set():
                        return
                if not self._stop.is_set():
                    if self.faults:
                        self.report("first connection: the planned faults count from now")
                    self._arm_all()

            threading.Thread(target=arm_when_set, name="fault-clock", daemon=True).start()
            return
        self._arm_all()

    def _arm_all(self) -> None:
        for fault in self.faults:
            self._arm(fault.at_s, fault, True)
            if fault.duration_s is not None:
                self._arm(fault.at_s + fault.duration_s, fault, False)

    def _arm(self, delay_s: float, fault: Fault, on: bool) -> None:
        def fire() -> None:
            if self._stop.is_set():
                return
            apply(self.lab, fault, on)
            self.report(f"fault {'started' if on else 'cleared'}: {fault.describe()}")

        timer = threading.Timer(delay_s, fire)
        timer.daemon = True
        self._timers.append(timer)
        timer.start()

    def cancel(self) -> None:
        """Disarm the faults that have not fired yet."""
        self._stop.set()
        for timer in self._timers:
            timer.cancel()
