"""What every stage is given: the configuration as found so far, the folder, the options and the table itself."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.alerts import Alerter
from fibercouple.bench.factory import make_guard
from fibercouple.bench.lab.bench import LabBench, open_lab_bench
from fibercouple.bench.safety import SafetyGuard
from fibercouple.commission.folder import CommissionFolder
from fibercouple.config import Config, config_from_dict, config_to_dict
from fibercouple.errors import FiberCoupleError
from fibercouple.events import EventFanOut


class CommissionError(FiberCoupleError):
    """A stage could not go on; the message says what was measured, what went wrong and what to do."""


class NotConfirmedError(CommissionError):
    """The person at the table did not confirm a plan; nothing of it moved."""


@dataclass(frozen=True)
class CommissionOptions:
    """How much each stage measures and what it is allowed to do (the command's options)."""

    wiggle_steps: int = 2000
    scan_range_steps: int = 150_000
    scan_points: int = 41
    play_repeats: int = 20
    play_far_steps: int = 20_000
    probe_readings: int = 3
    noise_readings: int = 30
    tries: int = 30
    agent: str = "none"
    table_steps: int = 2000
    chunk_steps: int = 250
    pretrain_steps: int = 20_000
    yes: bool = False

    def __post_init__(self) -> None:
        for key in ("wiggle_steps", "scan_range_steps", "play_repeats", "play_far_steps", "probe_readings",
                    "tries", "table_steps", "chunk_steps", "pretrain_steps"):  # fmt: skip
            value = getattr(self, key)
            if value < 1:
                raise CommissionError(f"--{key.replace('_', '-')} {value}: expected a positive number")
        if self.scan_points < 5:
            raise CommissionError(f"--scan-points {self.scan_points}: a scan needs at least 5 points for its fit")
        if self.noise_readings < 5:
            raise CommissionError(f"--noise-readings {self.noise_readings}: expected at least 5 readings")


#: The testbed's actuator model for each controller kind: the play of an encoder-less stepper, the unequal steps
#: of piezo-inertia and Picomotor mounts.
ACTUATOR_MODEL_OF_KIND = {"kst101": "backlash", "kim101": "inertia", "picomotor8742": "picomotor"}


def mount_model(cfg: Config) -> str:
    """The actuator model of this table's mounts.

    One kind of mount: its model; a mixed table (or a registered kind): the play of encoder-less steppers.
    """
    kinds = {a.kind for a in cfg.lab.actuators}
    return ACTUATOR_MODEL_OF_KIND.get(next(iter(kinds)), "backlash") if len(kinds) == 1 else "backlash"


def with_found(cfg: Config, found: dict[str, Any]) -> Config:
    """``cfg`` with the settings the stages found (dotted keys such as ``reset.neutral_steps``)."""
    data = config_to_dict(cfg)
    for key, value in found.items():
        section, _, name = key.partition(".")
        data.setdefault(section, {})[name] = value
    return config_from_dict(data)


@dataclass
class StageContext:
    """One stage's view: the configuration with what earlier stages found, the folder, the options, the table."""

    cfg: Config
    folder: CommissionFolder
    options: CommissionOptions
    echo: Callable[[str], None]
    confirm: Callable[[str], bool]
    table_s: float = 0.0
    moves: int = 0
    alerter: Alerter | None = None

    def bench_event(self, kind: str, message: str) -> None:
        """A bench event (a laser pause, a retry): on the console, and to the alerts (a laser off too long)."""
        alert = None if self.alerter is None else self.alerter.bench_event
        EventFanOut(lambda _, text: self.echo(f"  {text}"), alert)(kind, message)

    @property
    def axis_names(self) -> tuple[str, ...]:
        """The axes, in the configuration's order."""
        return tuple(self.cfg.testbed.axis_names)

    def path(self, *parts: str) -> Path:
        """A path in the folder (its parent made)."""
        target = self.folder.path.joinpath(*parts)
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    def best_steps(self) -> np.ndarray:
        """The best point known so far: neutral as the stages found it (or the configuration's)."""
        return np.rint(np.asarray(self.cfg.reset.neutral_steps)).astype(np.int64)

    def found(self, key: str, value: Any) -> None:
        """Record a setting this stage found; later stages (and a later command) see it."""
        self.folder.found[key] = value
        self.cfg = with_found(self.cfg, {key: value})

    def ask(self, question: str) -> None:
        """Ask before moving (``--yes`` skips); refused → :class:`NotConfirmedError`, nothing moved."""
        if not self.options.yes and not self.confirm(question):
            raise NotConfirmedError(f"not confirmed: {question} Nothing of it was moved")

    @contextlib.contextmanager
    def table(self) -> Iterator[tuple[LabBench, SafetyGuard]]:
        """The table's bench (its lock held) and the safety guard, for one stage; the time held is counted."""
        bench = open_lab_bench(self.cfg.lab, on_event=self.bench_event)
        start = time.monotonic()
        try:
            yield bench, make_guard(self.cfg, bench)
        finally:
            self.table_s += time.monotonic() - start - bench.laser.paused_s
            bench.close()


def mean_efficiency(bench: LabBench, readings: int) -> tuple[float, float]:
    """The mean of ``readings`` efficiency readings and their standard deviation (each after the laser check)."""
    values = np.array([bench.read_power() for _ in range(readings)])
    return float(values.mean()), float(values.std(ddof=1)) if readings > 1 else 0.0
