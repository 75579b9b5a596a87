"""``fibercouple lab check``: verify the table before a run. It never homes an axis.

In order: connect every device and compare serial numbers and models with the config (refuse on a mismatch), read
back and print each controller's velocity, acceleration and backlash settings, check the reference power (the laser),
check the counters against the safety window, then wiggle each axis by a couple of thousand steps and back — through the
safety guard — and report whether the fiber power responds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fibercouple.bench.factory import make_guard
from fibercouple.bench.lab.bench import LabBench, open_lab_bench
from fibercouple.bench.lab.devices.errors import DeviceError
from fibercouple.bench.safety import SafetyLimitError
from fibercouple.config import Config


@dataclass
class CheckReport:
    """The outcome of ``lab check``: passed or not, the problems found, each axis' response."""

    ok: bool = True
    problems: list[str] = field(default_factory=list)
    responses: dict[str, float] = field(default_factory=dict)  # axis → largest |ΔP| of its wiggle
    input_power_w: float | None = None  # the laser power at the fiber, from the reference meter's calibration

    def fail(self, message: str) -> None:
        """Record a problem; the check then fails."""
        self.ok = False
        self.problems.append(message)


#: Readings averaged per point of the wiggle: at the peak the response is of second order and small.
READINGS_PER_POINT = 3


def _mean_power(bench: LabBench) -> float:
    return float(np.mean([bench.read_power() for _ in range(READINGS_PER_POINT)]))


def run_lab_check(
    cfg: Config, wiggle_steps: int = 2000, echo: Callable[[str], None] = print, dark_below: float | None = None
) -> CheckReport:
    """Check the table of ``cfg`` (see the module docstring); every line goes to ``echo``. Never homes an axis.

    :param dark_below: an efficiency below which the fiber counts as dark: there no axis can show a response, so a
        wiggle without one is a note, not a failure (``commission`` looks for light after the check). None: a
        wiggle must always show one.
    """
    report = CheckReport()
    if cfg.bench.kind != "lab":
        report.fail("bench.kind is 'virtual': lab check needs a lab configuration (bench.kind = 'lab')")
        return report
    lab = cfg.lab
    meters = "a scope and a meter" if lab.scope is not None else "2 meters"
    echo(f"connecting {len(lab.actuators)} controllers and {meters} ...")
    try:
        bench = open_lab_bench(lab, on_event=lambda kind, message: echo(f"  {message}"))
    except (DeviceError, ImportError) as err:
        report.fail(str(err))
        echo(f"refused: {err}")
        return report
    try:
        _check_devices(bench, cfg, report, echo)
        if report.ok:
            _wiggle(bench, cfg, wiggle_steps, report, echo, dark_below)
    except DeviceError as err:
        report.fail(str(err))
        echo(f"refused: {err}")
    finally:
        bench.close()
    echo("lab check passed" if report.ok else "lab check FAILED:\n  " + "\n  ".join(report.problems))
    return report


def _check_devices(bench: LabBench, cfg: Config, report: CheckReport, echo: Callable[[str], None]) -> None:
    for actuator in bench.actuators:
        info = actuator.info()
        settings = actuator.settings()
        echo(
            f"  {actuator.name}: {info.model} {info.serial}, firmware {info.firmware}; velocity "
            f"{settings.max_velocity_steps_per_s:.0f} steps/s, acceleration {settings.acceleration_steps_per_s2:.0f} "
            f"steps/s², backlash {settings.backlash_steps:g} steps"
        )
        if settings.backlash_steps != 0:
            echo(
                f"    note: {actuator.name} has a controller backlash correction of {settings.backlash_steps:g} "
                "steps; it adds an overshoot on every reversal and changes the noisy-action statistics"
            )
    for meter in (bench.fiber, bench.reference):
        identity = meter.info()
        # An scpi meter (a voltmeter on a photodiode) has no wavelength to set: say what it reads instead.
        reads = getattr(meter, "reading_query", None)
        echo(
            f"  {meter.label}: {identity.vendor} {identity.model} {identity.serial}, firmware {identity.firmware}, "
            + (
                f"reading {reads}"
                if getattr(meter, "kind", "thorlabs-pm") in ("scpi", "scope")
                else f"wavelength {meter.wavelength_nm:g} nm"
            )
        )
    reference = bench.reference.read_w()
    if not (np.isfinite(reference) and reference >= cfg.lab.laser_min_reference_w):
        report.fail(
            f"the reference meter reads {reference:.3g} W, below lab.laser_min_reference_w="
            f"{cfg.lab.laser_min_reference_w:g} W: is the laser on and the reference meter in the beam?"
        )
        return
    efficiency = bench.read_power()
    report.input_power_w = bench.input_power_w(reference)
    echo(
        f"  reference {reference:.4g} W → input power {bench.input_power_w(reference):.4g} W; "
        f"{'mode-matching' if cfg.lab.scope is not None else 'fiber efficiency'} "
        f"{efficiency:.3f}"
    )
    positions = bench.positions_steps()
    lo, hi = cfg.window_steps()
    for name, x, low, high in zip(bench.axis_names, positions, lo, hi, strict=True):
        inside = low <= x <= high
        echo(f"  {name}: counter {x} steps, safety window [{low:g}, {high:g}]" + ("" if inside else " — OUTSIDE"))
        if not inside:
            report.fail(f"axis {name} is at {x} steps, outside its safety window [{low:g}, {high:g}]")


def _wiggle(
    bench: LabBench, cfg: Config, steps: int, report: CheckReport, echo: Callable[[str], None], dark_below: float | None
) -> None:
    guard = make_guard(cfg, bench)
    if dark_below is not None and _mean_power(bench) < dark_below:
        echo(
            f"the fiber is dark here (efficiency below {dark_below:g}): no axis can show a response, so the wiggle is "
            "left for after first light"
        )
        return
    noise = float(np.std([bench.read_power() for _ in range(8)]))
    threshold = max(4 * noise / np.sqrt(READINGS_PER_POINT), 0.001)
    echo(f"wiggling each axis by ±{steps} steps (power noise {noise:.2g}, response threshold {threshold:.2g}) ...")
    for i, name in enumerate(bench.axis_names):
        start = _mean_power(bench)
        move = np.zeros(len(bench.axis_names), dtype=np.int64)
        changes = []
        try:
            for sign in (1, -1, -1, 1):  # out, back, out the other way, back
                move[i] = sign * steps
                guard.move(move)
                changes.append(abs(_mean_power(bench) - start))
        except SafetyLimitError as err:
            report.fail(f"axis {name}: {err}")
            continue
        largest = max(changes)
        report.responses[name] = largest
        if largest >= threshold:
            echo(f"  {name}: the power responds (largest change {largest:.4f})")
        else:
            echo(
                f"  {name}: NO response (largest change {largest:.4f}); is the axis cabled to the controller the "
                "config names, and is the beam on the fiber?"
            )
            report.fail(f"axis {name}: the power does not respond to a ±{steps}-step wiggle")
