"""Unattended work on the emulated table: finding light after a knock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fibercouple.bench.emulators import EmulatedLab
from fibercouple.config import Config, save_config
from fibercouple.optics import GaussianCoupling
from tests.conftest import Command
from tests.integration.conftest import lab_config

pytestmark = pytest.mark.slow
MU = np.array(Config().testbed.centre_steps)
SIGMA = np.array(Config().testbed.width_steps)


def _knock(lab: EmulatedLab, offset_steps: list[float]) -> None:
    """Someone bumped the table: the optimum is now elsewhere, the counters did not change."""
    old = lab.table.coupling
    lab.table.coupling = GaussianCoupling(old.amplitude, MU + np.array(offset_steps), old.width_steps, old.precision)


def test_lab_find_light_finds_the_light_again_after_a_knock(tmp_path: Path, emulated: EmulatedLab) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app

    _knock(emulated, [40_000, 0, 0, 0])
    assert emulated.table.efficiency() < 0.01
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    result = CliRunner().invoke(app, ["lab", "find-light", "--config", str(path), "--radius", "40000"])
    assert result.exit_code == 0, result.output
    assert "point 1/624:" in result.output
    assert "light found: P" in result.output and "reset.neutral_steps=" in result.output
    assert emulated.table.efficiency() >= 0.09
    counters = np.array([a.counter for a in emulated.table.axes])
    assert np.all(np.abs(counters - MU) <= 40_000 + 10_000)  # the grid, then climbs of at most a few steps


def test_lab_find_light_goes_to_neutral_first_and_keeps_a_better_neutral(tmp_path: Path, emulated: EmulatedLab) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app

    axis = emulated.table.axes[0]  # the mirrors were moved off by hand: light, but dim; neutral is still the peak
    axis.counter = axis.mechanism = axis._target = float(MU[0] + 2 * SIGMA[0])
    assert 0.09 < emulated.table.efficiency() < 0.2
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    result = CliRunner().invoke(app, ["lab", "find-light", "--config", str(path)])
    assert result.exit_code == 0, result.output
    assert "centre: P 0.9" in result.output and "light at neutral" in result.output
    assert "reset.neutral_steps=" not in result.output  # nothing worse than neutral is suggested
    assert emulated.table.efficiency() > 0.9


def test_lab_find_light_says_where_it_looked_when_the_fiber_is_dark(tmp_path: Path, emulated: EmulatedLab) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app

    _knock(emulated, [400_000, 0, 0, 0])
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    result = CliRunner().invoke(
        app, ["lab", "find-light", "--config", str(path), "--radius", "20000", "--spacing", "20000"]
    )
    assert result.exit_code == 1, result.output
    assert "no light: 80 points of a grid of 20000 steps out to ±20000 steps per axis" in result.output


def _hold_quadratic(tmp_path: Path, emulated: EmulatedLab) -> tuple[Command, Path]:
    """``hold --aligner quadratic`` on the emulated table, a reading every 0.2 s, read up to its first line."""
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    out = tmp_path / "hold"
    guard = Command("hold", "--aligner", "quadratic", "--config", str(path), "--period", "0.2s", "--out", str(out))
    guard.read_until("hold: quadratic on the table")
    return guard, out


def test_guard_on_the_emulated_table_re_couples_after_a_knock_waits_for_the_laser_and_stops_on_ctrl_c(
    tmp_path: Path, emulated: EmulatedLab
) -> None:
    import json
    import sqlite3

    guard, out = _hold_quadratic(tmp_path, emulated)
    _knock(emulated, [0.6 * SIGMA[0], -0.6 * SIGMA[1], 0, 0])
    guard.read_until("re-coupled: P")
    emulated.laser(False)  # the laser pauses the session as it pauses training, and the log says so
    guard.read_until("pausing until")
    emulated.laser(True)
    guard.read_until("resuming")
    output = guard.interrupt()
    assert guard.proc.returncode == 130, output
    assert "hold ended (stopped by Ctrl-C)" in output
    assert emulated.table.efficiency() > 0.85
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "ctrl-c" and summary["recouplings_reached"] >= 1
    # The pause is told apart: not counted as coupled time, nor as lost time.
    assert summary["laser_pauses"] == 1 and 0 < summary["laser_off_s"] < summary["end_time_s"] - summary["start_time_s"]
    assert "the laser was off" in output and "in 1 pause (not counted)" in output
    with sqlite3.connect(out / "hold.sqlite") as db:
        kinds = [k for (k,) in db.execute("SELECT kind FROM events")]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert "laser_pause" in kinds and "laser_resume" in kinds
    assert not any(axis.moving for axis in emulated.table.axes)


def test_a_watching_guard_polls_the_controllers_and_ends_when_one_freezes(
    tmp_path: Path, emulated: EmulatedLab
) -> None:
    import json
    import time

    from fibercouple.bench.emulators.faults import Fault, apply

    guard, out = _hold_quadratic(tmp_path, emulated)
    assert emulated.table.efficiency() > 0.85  # nothing to re-couple: the guard only watches
    time.sleep(1.0)  # a few readings
    apply(emulated, Fault("freeze", "m2y"))
    output = "".join(guard.lines) + guard.proc.communicate(timeout=120)[0]
    assert guard.proc.returncode == 1, output
    assert "m2y" in output and "hold ended (stopped by an error)" in output
    assert "Traceback" not in output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "error" and "m2y" in summary["error"] and summary["recouplings"] == 0
    assert summary["readings"] >= 2 and "position query failed" in summary["error"]
