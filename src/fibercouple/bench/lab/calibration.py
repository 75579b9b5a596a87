"""Measure a table to build its own virtual testbed: 1-D scans and the dead-zone procedure of the paper.

Both write CSV files in the formats of the paper's data (``moveRange_act*.csv``: ``Position``, ``Power``;
``backlashStudy_act*.csv``: ``Difference start-end``), so ``fibercouple calibrate`` — and anyone with the paper's
scripts — can read them. Every move goes through the safety guard; each procedure returns the axis to where it
started.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fibercouple.bench.lab.bench import LabBench
from fibercouple.bench.safety import SafetyGuard
from fibercouple.errors import ConfigError


def _axis_index(guard: SafetyGuard, axis: str) -> int:
    names = list(guard.axis_names)
    if axis not in names:
        raise ConfigError(f"--axis {axis!r} is not an axis of this table; expected one of {names}")
    return names.index(axis)


@dataclass(frozen=True)
class ProcedurePlan:
    """What a procedure on one axis would do: its moves, the counters it reaches and about how long it takes."""

    what: str
    axis: str
    lowest_steps: int
    highest_steps: int
    moves: int
    seconds: float

    def describe(self) -> str:
        """The plan in one sentence."""
        return (
            f"  {self.what}: {self.axis} between {self.lowest_steps} and {self.highest_steps} steps, {self.moves} "
            f"move(s), about {self.seconds:.0f} s (at most), every counter inside the safety window"
        )


def _seconds(bench: LabBench, i: int, travel_steps: float, moves: int) -> float:
    """Travel at the axis' stored velocity, and about 50 ms of commands and readings per move."""
    velocity = max(bench.actuators[i].settings().max_velocity_steps_per_s, 1.0)
    return travel_steps / velocity + 0.05 * moves


def plan_scan(guard: SafetyGuard, bench: LabBench, axis: str, range_steps: int, points: int) -> ProcedurePlan:
    """The plan of :func:`scan_axis` (refused, nothing moved, if it would leave the safety window)."""
    i = _axis_index(guard, axis)
    start = int(guard.positions_steps()[i])
    offsets = _scan_offsets(range_steps, points)
    _check_scan(guard, axis, range_steps, offsets)
    travel = float(np.abs(np.diff(np.concatenate([[0], offsets, [0]]))).sum())
    moves = _moves(guard, offsets)
    return ProcedurePlan(
        f"a scan of {points} points", axis, start + int(offsets.min()), start + int(offsets.max()), moves,
        _seconds(bench, i, travel, moves),
    )  # fmt: skip


def plan_dead_zone(
    guard: SafetyGuard, bench: LabBench, axis: str, repeats: int, far_steps: int, increment_steps: int = 10,
    max_steps: int = 5000,
) -> ProcedurePlan:  # fmt: skip
    """The plan of :func:`measure_dead_zone` at its longest (each repeat running to ``max_steps``)."""
    i = _axis_index(guard, axis)
    start = int(guard.positions_steps()[i])
    _check_dead_zone(guard, axis, far_steps, max_steps)
    per_repeat_moves = (
        2 * math.ceil(far_steps / guard.max_reset_step_steps) + math.ceil(max_steps / increment_steps) + 1
    )
    travel = repeats * (2 * far_steps + 2 * max_steps)
    moves = repeats * per_repeat_moves
    return ProcedurePlan(
        f"{repeats} dead-zone measurement(s)", axis, start, start + max(far_steps, max_steps), moves,
        _seconds(bench, i, travel, moves),
    )  # fmt: skip


def _scan_offsets(range_steps: int, points: int) -> np.ndarray:
    if points < 4:
        raise ConfigError(f"--points {points}: a scan needs at least 4 points")
    return np.rint(np.linspace(-range_steps / 2, range_steps / 2, points)).astype(np.int64)


def _check_scan(guard: SafetyGuard, axis: str, range_steps: int, offsets: np.ndarray) -> None:
    i = _axis_index(guard, axis)
    start = guard.positions_steps()
    plan = np.repeat(start[None, :], len(offsets), axis=0)
    plan[:, i] += offsets
    guard.check_plan(plan, f"the scan of {axis} over {range_steps} steps")


def _check_dead_zone(guard: SafetyGuard, axis: str, far_steps: int, max_steps: int) -> None:
    i = _axis_index(guard, axis)
    start = guard.positions_steps()
    far = start + np.where(np.arange(len(start)) == i, far_steps, 0)
    guard.check_plan(
        np.stack([far, start + np.where(np.arange(len(start)) == i, max_steps, 0)]),
        f"the dead-zone measurement of {axis}",
    )


def _moves(guard: SafetyGuard, offsets: np.ndarray) -> int:
    """Moves of at most ``safety.max_reset_step_steps`` along the scan and back."""
    hops = np.abs(np.diff(np.concatenate([[0], offsets, [0]])))
    return int(sum(max(1, math.ceil(int(h) / guard.max_reset_step_steps)) for h in hops if h))


class ScanReadings(NamedTuple):
    """What a scan read at each point: the counter (steps), the fiber power (W) and the efficiency."""

    positions_steps: np.ndarray
    power_w: np.ndarray
    efficiency: np.ndarray


def scan_axis(
    guard: SafetyGuard,
    bench: LabBench,
    axis: str,
    range_steps: int = 150_000,
    points: int = 41,
    echo: Callable[[str], None] = print,
) -> ScanReadings:
    """Scan ``axis`` over ``range_steps`` centred on its position, in ``points`` points; return to the start.

    Each point reads the reference (the laser check) and the fiber once: the power in watts, as the paper's files
    hold it, and the efficiency, which gives ``calibrate`` the table's peak.
    """
    offsets = _scan_offsets(range_steps, points)
    i = _axis_index(guard, axis)
    start = guard.positions_steps()
    _check_scan(guard, axis, range_steps, offsets)
    positions, powers, efficiencies = [], [], []
    try:
        for k, offset in enumerate(offsets):
            target = start.copy()
            target[i] += offset
            guard.move_to(target)
            positions.append(int(guard.positions_steps()[i]))
            reference_w = bench.laser.check()
            powers.append(bench.read_fiber_w())
            efficiencies.append(bench.efficiency_of(powers[-1], reference_w))
            if k % 10 == 0:
                echo(f"  {axis}: point {k + 1}/{points} at {positions[-1]} steps: {powers[-1]:.3g}{bench.unit}")
    finally:
        guard.move_to(start)
    return ScanReadings(np.asarray(positions), np.asarray(powers), np.asarray(efficiencies))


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
    _check_dead_zone(guard, axis, far_steps, max_steps)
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


def write_scan_csv(
    path: Path, positions: np.ndarray, powers: np.ndarray, efficiencies: np.ndarray | None = None
) -> Path:
    """Write a scan in the format of the paper's ``moveRange_act*.csv``, with an ``Efficiency`` column if given."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        if efficiencies is None:
            writer.writerow(["", "Position", "Power"])
            writer.writerows((k, int(x), f"{p:.6g}") for k, (x, p) in enumerate(zip(positions, powers, strict=True)))
        else:
            writer.writerow(["", "Position", "Power", "Efficiency"])
            rows = zip(positions, powers, efficiencies, strict=True)
            writer.writerows((k, int(x), f"{p:.6g}", f"{e:.6g}") for k, (x, p, e) in enumerate(rows))
    return path


def write_dead_zone_csv(path: Path, zones: np.ndarray) -> Path:
    """Write dead zones in the format of the paper's ``backlashStudy_act*.csv``."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["", "Difference start-end", "summed up"])
        writer.writerows((k, int(z), int(z)) for k, z in enumerate(zones))
    return path
