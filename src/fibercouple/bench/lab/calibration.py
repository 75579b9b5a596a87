"""Measure a table to build its own virtual testbed: 1-D scans and the dead-zone procedure of the paper.

Both write CSV files in the formats of the paper's data (``moveRange_act*.csv``: ``Position``, ``Power``;
``backlashStudy_act*.csv``: ``Difference start-end``), so ``fibercouple calibrate`` — and anyone with the paper's
scripts — can read them. Every move goes through the safety guard; each procedure returns the axis to where it
started.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fibercouple.bench.lab.bench import LabBench
from fibercouple.bench.safety import SafetyGuard
from fibercouple.errors import ConfigError


def _axis_index(guard: SafetyGuard, axis: str) -> int:
    names = list(guard.axis_names)
    if axis not in names:
        raise ConfigError(f"--axis {axis!r} is not an axis of this table; expected one of {names}")
    return names.index(axis)


def _fiber_power_w(bench: LabBench) -> float:
    bench.laser.check()
    return bench.read_fiber_w()


def scan_axis(
    guard: SafetyGuard,
    bench: LabBench,
    axis: str,
    range_steps: int = 150_000,
    points: int = 41,
    echo: Callable[[str], None] = print,
) -> tuple[np.ndarray, np.ndarray]:
    """Scan ``axis`` over ``range_steps`` centred on its position, in ``points`` points; return to the start.

    :returns: positions (counter steps) and fiber power (W).
    """
    if points < 4:
        raise ConfigError(f"--points {points}: a scan needs at least 4 points")
    i = _axis_index(guard, axis)
    start = guard.positions_steps()
    offsets = np.rint(np.linspace(-range_steps / 2, range_steps / 2, points)).astype(np.int64)
    plan = np.repeat(start[None, :], points, axis=0)
    plan[:, i] += offsets
    guard.check_plan(plan, f"the scan of {axis} over {range_steps} steps")
    positions, powers = [], []
    try:
        for k, offset in enumerate(offsets):
            target = start.copy()
            target[i] += offset
            guard.move_to(target)
            positions.append(int(guard.positions_steps()[i]))
            powers.append(_fiber_power_w(bench))
            if k % 10 == 0:
                echo(f"  {axis}: point {k + 1}/{points} at {positions[-1]} steps: {powers[-1]:.3g} W")
    finally:
        guard.move_to(start)
    return np.asarray(positions), np.asarray(powers)


def measure_dead_zone(
    guard: SafetyGuard,
    bench: LabBench,
    axis: str,
    repeats: int = 100,
    far_steps: int = 20_000,
    increment_steps: int = 10,
    min_change: float = 0.002,
    max_steps: int = 5000,
    echo: Callable[[str], None] = print,
) -> np.ndarray:
    """The paper's appendix B: move far out and back, then reverse and count the steps until the power changes.

    Start on the slope of the coupling peak (at the peak the response is of second order). A change counts when the
    efficiency moves by more than ``min_change``.

    :returns: one dead zone (steps) per repeat.
    """
    i = _axis_index(guard, axis)
    start = guard.positions_steps()
    far = start + np.where(np.arange(len(start)) == i, far_steps, 0)
    guard.check_plan(
        np.stack([far, start + np.where(np.arange(len(start)) == i, max_steps, 0)]),
        f"the dead-zone measurement of {axis}",
    )
    zones = []
    step = np.zeros(len(start), dtype=np.int64)
    try:
        for r in range(repeats):
            guard.move_to(far)
            guard.move_to(start)  # back to high coupling, arriving in the − direction
            reference = bench.read_power()
            moved = 0
            step[i] = increment_steps  # reversed: now in the + direction
            while moved < max_steps:
                guard.move(step)
                moved += increment_steps
                if abs(bench.read_power() - reference) > min_change:
                    break
            zones.append(moved)
            guard.move_to(start)
            if r % 10 == 0:
                echo(f"  {axis}: repeat {r + 1}/{repeats}: dead zone {moved} steps")
    finally:
        guard.move_to(start)
    return np.asarray(zones)


def write_scan_csv(path: Path, positions: np.ndarray, powers: np.ndarray) -> Path:
    """Write a scan in the format of the paper's ``moveRange_act*.csv``."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["", "Position", "Power"])
        writer.writerows((k, int(x), f"{p:.6g}") for k, (x, p) in enumerate(zip(positions, powers, strict=True)))
    return path


def write_dead_zone_csv(path: Path, zones: np.ndarray) -> Path:
    """Write dead zones in the format of the paper's ``backlashStudy_act*.csv``."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["", "Difference start-end", "summed up"])
        writer.writerows((k, int(z), int(z)) for k, z in enumerate(zones))
    return path
