"""A beam testbed from 1-D scans: each mount's tilt per step fitted to the widths, the coupling the optics imply."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.config import load_config
from fibercouple.optics.beam import fit_tilts_to_widths

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


@pytest.mark.parametrize("example", ["testbed-beam.toml", "testbed-beam-hg10-5pct.toml"])
def test_the_fit_finds_the_tilts_that_gave_the_widths(example: str) -> None:
    truth = load_config(EXAMPLES / example, ["testbed.beam.crosstalk=0.1"]).testbed.coupling()
    seen = truth.equivalent_gaussian()
    start = replace(truth, tilt_per_step_rad=np.full(4, 5e-9), centre_steps=np.zeros(4))
    fit = fit_tilts_to_widths(start, seen.width_steps, seen.centre_steps)
    assert fit.coupling.tilt_per_step_rad == pytest.approx(truth.tilt_per_step_rad, rel=1e-4)
    assert fit.equivalent.width_steps == pytest.approx(seen.width_steps, rel=1e-4)
    # The optimum, not the centre, within what the optimiser resolves (a few thousandths of a width).
    assert fit.equivalent.centre_steps == pytest.approx(seen.centre_steps, abs=0.005 * seen.width_steps.min())
    assert fit.equivalent.correlation == pytest.approx(seen.correlation, abs=1e-4)  # the optics' own, unfitted


def test_bad_widths_are_refused() -> None:
    coupling = load_config(None, ["testbed.model=beam"]).testbed.coupling()
    with pytest.raises(ValueError, match="4 positive widths"):
        fit_tilts_to_widths(coupling, [1.0, -2.0, 3.0, 4.0], np.zeros(4))
    with pytest.raises(ValueError, match="4 positive widths"):
        fit_tilts_to_widths(coupling, [1.0, 2.0], np.zeros(4))


def _scans(folder: Path, widths: list[float], centres: list[float], peak: float) -> list[Path]:
    """1-D scans of a Gaussian peak, as ``lab scan`` writes them (watts and the efficiency)."""
    files = []
    for axis, (width, centre) in enumerate(zip(widths, centres, strict=True)):
        path = folder / f"scan_{axis}.csv"
        positions = np.linspace(centre - 4 * width, centre + 4 * width, 41)
        efficiency = peak * np.exp(-0.5 * ((positions - centre) / width) ** 2)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["Position", "Power", "Efficiency"])
            writer.writerows(zip(positions.round(), efficiency * 1e-3, efficiency, strict=True))
        files.append(path)
    return files


def test_calibrate_writes_a_beam_testbed_whose_widths_are_the_scans(tmp_path: Path) -> None:
    widths, centres = [15_000.0, 21_000.0, 11_000.0, 16_000.0], [5.0e6, 5.1e6, 5.2e6, 5.3e6]
    scans = [str(p) for p in _scans(tmp_path, widths, centres, peak=0.95)]
    out = tmp_path / "beam.toml"
    result = CliRunner().invoke(app, ["calibrate", *scans, "--model", "beam", "--out", str(out)])
    assert result.exit_code == 0, result.output
    cfg = load_config(out, [])
    assert cfg.testbed.model == "beam" and cfg.testbed.beam is not None
    eq = cfg.testbed.coupling().equivalent_gaussian()
    assert eq.width_steps == pytest.approx(widths, rel=2e-3)
    assert eq.centre_steps == pytest.approx(centres, abs=30.0)
    assert eq.amplitude == pytest.approx(0.95, rel=1e-3)  # the peak the scans read, the optics' loss included
    assert "mode overlap 0.99" in result.output and "m1x–m2x -0.999" in result.output
    assert "note:" not in result.output


def test_a_measured_coupling_the_optics_cannot_make_is_said(tmp_path: Path) -> None:
    scans = [str(p) for p in _scans(tmp_path, [15_000.0, 21_000.0, 11_000.0, 16_000.0], [5.0e6] * 4, peak=0.95)]
    measured = tmp_path / "my-table.toml"
    measured.write_text("[testbed]\nprecision = [[1, 0, 0.6, 0], [0, 1, 0, 0.6], [0.6, 0, 1, 0], [0, 0.6, 0, 1]]\n")
    runner = CliRunner()
    result = runner.invoke(
        app, ["calibrate", *scans, "--model", "beam", "--coupling-from", str(measured), "--out", str(tmp_path / "b")]
    )
    assert result.exit_code == 0, result.output
    assert "m1x–m2x: the optics imply -0.999" in result.output and "measured -0.6000" in result.output
    assert "note: the measured coupling differs" in result.output
    no_precision = tmp_path / "plain.toml"
    no_precision.write_text("seed = 1\n")
    lacking = runner.invoke(app, ["calibrate", *scans, "--model", "beam", "--coupling-from", str(no_precision)])
    assert lacking.exit_code == 2 and "no testbed.precision" in lacking.output
    wrong = runner.invoke(app, ["calibrate", *scans, "--beam-config", str(EXAMPLES / "testbed-beam.toml")])
    assert wrong.exit_code == 2 and "with --model beam" in wrong.output
    unknown = runner.invoke(app, ["calibrate", *scans, "--model", "optics"])
    assert unknown.exit_code == 2 and "expected gaussian or beam" in unknown.output
    too_bright = runner.invoke(
        app, ["calibrate", *scans, "--model", "beam", "--amplitude", "0.9999", "--beam-config",
              str(EXAMPLES / "testbed-beam-hg10-5pct.toml"), "--out", str(tmp_path / "c")],
    )  # fmt: skip
    assert too_bright.exit_code == 2 and "above what these optics can couple" in too_bright.output
