"""Calibrating a testbed from a table: scan and dead-zone measurements on the emulated table, then the fit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.bench import make_guard
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.bench.lab.calibration import measure_dead_zone, scan_axis, write_dead_zone_csv, write_scan_csv
from fibercouple.cli import app
from fibercouple.config import Config, load_config
from fibercouple.optics import fit_scan_file, load_dead_zone_csv
from tests.integration.conftest import lab_config

pytestmark = pytest.mark.slow


def test_a_scan_of_the_emulated_table_recovers_its_gaussian(tmp_path: Path, emulated: EmulatedLab) -> None:
    cfg = lab_config(emulated)
    bench = open_lab_bench(cfg.lab)
    try:
        guard = make_guard(cfg, bench)
        start = bench.positions_steps()
        positions, powers, efficiencies = scan_axis(guard, bench, "m1y", points=21, echo=lambda _: None)
        assert np.array_equal(bench.positions_steps(), start)  # back where it started
    finally:
        bench.close()
    path = write_scan_csv(tmp_path / "scan_m1y.csv", positions, powers, efficiencies)
    assert efficiencies.max() == pytest.approx(Config().testbed.amplitude, rel=0.01)  # the scan passes the peak
    fit = fit_scan_file(path)
    sigma = Config().testbed.width_steps[1]
    assert abs(fit.centre_steps - Config().testbed.centre_steps[1]) < 0.01 * sigma
    assert fit.width_steps == pytest.approx(sigma, rel=0.02)


def test_the_dead_zone_procedure_measures_the_play(tmp_path: Path) -> None:
    base = load_config(None, ["testbed.noise_factor=1", "testbed.actuator_model=backlash"])
    lab = EmulatedLab(base, velocity_steps_per_s=200_000.0, seed=3)
    lab.start()
    try:
        play = lab.table.axes[0].play_steps
        cfg = lab_config(lab)
        bench = open_lab_bench(cfg.lab)
        try:
            guard = make_guard(cfg, bench)
            # start on the slope of the peak, as the procedure asks
            guard.move(np.array([-8000, 0, 0, 0]))
            zones = measure_dead_zone(guard, bench, "m1x", repeats=3, far_steps=5000, echo=lambda _: None)
        finally:
            bench.close()
    finally:
        lab.close()
    # The play, plus the few steps the slope needs to change the power by more than the threshold.
    assert np.all(zones >= play - 10) and np.all(zones <= play + 150), (zones, play)
    dist = load_dead_zone_csv(write_dead_zone_csv(tmp_path / "dz.csv", zones))
    assert dist.quantiles_steps[0] == zones.min()


def test_calibrate_command_builds_a_testbed(tmp_path: Path, shared_data: Path) -> None:
    names = ("xm1", "ym1", "xm2", "ym2")
    scans = [str(shared_data / "scans" / f"moveRange_act{n}.csv") for n in names]
    zones = [str(shared_data / "dead_zone" / f"backlashStudy_act{n}.csv") for n in names]
    out = tmp_path / "testbed.toml"
    unmeasured = CliRunner().invoke(app, ["calibrate", *scans, "-o", str(out)])
    assert unmeasured.exit_code == 1 and "has no Efficiency column" in unmeasured.output and not out.exists()
    result = CliRunner().invoke(
        app, ["calibrate", *scans, "--dead-zone", *zones, "--amplitude", "0.92", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    cfg = load_config(out, ["testbed.noise_factor=1"])
    assert cfg.testbed.centre_steps[0] == pytest.approx(5462884, abs=1)  # the authors' second fit
    assert cfg.testbed.dead_zone_files is not None and len(cfg.testbed.dead_zone_files) == 4
    assert cfg.reset.neutral_steps == [round(c) for c in cfg.testbed.centre_steps]
    bad = CliRunner().invoke(app, ["calibrate", scans[0], "--amplitude", "0.92", "-o", str(out)])
    assert bad.exit_code == 1 and "1 scans for 4 axes" in bad.output


def test_calibrate_measures_the_amplitude_from_the_scans_efficiency(tmp_path: Path) -> None:
    widths = Config().testbed.width_steps
    scans = []
    for i, width in enumerate(widths):
        x = np.linspace(-4 * width, 4 * width, 31) + 5e6
        efficiency = 0.87 * np.exp(-((x - 5e6) ** 2) / (2 * width**2)) + 0.001 * i  # the best reads 0.873
        scans.append(str(write_scan_csv(tmp_path / f"scan{i}.csv", x, efficiency * 1e-3, efficiency)))
    out = tmp_path / "testbed.toml"
    result = CliRunner().invoke(app, ["calibrate", *scans, "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "amplitude 0.8730: the highest efficiency the scans read" in result.output
    assert load_config(out).testbed.amplitude == pytest.approx(0.873, abs=1e-6)
