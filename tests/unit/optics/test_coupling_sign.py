"""One sign convention for the mirrors' coupling: the correlation, with the valley's direction in words, everywhere."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.episodes.evaluation import wilson_interval
from fibercouple.optics.correlation import correlation_of, coupling_words

NAMES = ("m1x", "m1y", "m2x", "m2y")


def _precision(entry: float) -> list[list[float]]:
    return [[1, 0, entry, 0], [0, 1, 0, entry], [entry, 0, 1, 0], [0, entry, 0, 1]]


@pytest.mark.parametrize(("entry", "sign", "along"), [(-0.6, "+", "m1x + m2x"), (0.6, "-", "m1x − m2x")])
def test_a_precision_entry_is_a_correlation_of_the_other_sign_and_the_valley_says_which(
    entry: float, sign: str, along: str
) -> None:
    correlation = correlation_of(_precision(entry))
    assert np.sign(correlation[0, 2]) == -np.sign(entry) and abs(correlation[0, 2]) == pytest.approx(0.6)
    words = coupling_words(correlation, NAMES)
    assert words == [
        f"m1x and m2x correlated {sign}0.60: the valley runs along {along}",
        f"m1y and m2y correlated {sign}0.60: the valley runs along {along.replace('x', 'y')}",
    ]
    spread = np.full((4, 4), 0.004)
    assert coupling_words(correlation, NAMES, spread)[0].startswith(f"m1x and m2x correlated {sign}0.600 ± 0.004")
    assert coupling_words(np.eye(4), NAMES) == []


@pytest.mark.parametrize(("entry", "shown", "along"), [(-0.6, "0.6000", "m1x + m2x"), (0.6, "-0.6000", "m1x − m2x")])
def test_testbed_show_prints_the_correlation_and_the_valley(
    tmp_path: Path, entry: float, shown: str, along: str
) -> None:
    config = tmp_path / "table.toml"
    config.write_text(f"[testbed]\nprecision = {_precision(entry)}\n")
    result = CliRunner().invoke(app, ["testbed", "show", "--config", str(config), "--out", str(tmp_path / "l.png")])
    assert result.exit_code == 0, result.output
    m1x_row = next(line for line in result.output.splitlines() if line.strip().startswith("m1x ") and "." in line)
    assert m1x_row.split()[3] == shown  # the m1x–m2x entry
    assert f"the valley runs along {along}" in result.output


def _scans(folder: Path) -> list[str]:
    files = []
    for axis, width in enumerate((15_000.0, 21_000.0, 11_000.0, 16_000.0)):
        path = folder / f"scan_{axis}.csv"
        positions = np.linspace(5e6 - 4 * width, 5e6 + 4 * width, 41)
        efficiency = 0.95 * np.exp(-0.5 * ((positions - 5e6) / width) ** 2)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["Position", "Power", "Efficiency"])
            writer.writerows(zip(positions.round(), efficiency * 1e-3, efficiency, strict=True))
        files.append(str(path))
    return files


def test_calibrate_sets_the_measured_correlation_beside_the_optics_and_names_a_flipped_sign(tmp_path: Path) -> None:
    scans = _scans(tmp_path)
    runner = CliRunner()
    outputs = {}
    for entry in (-0.6, 0.6):
        measured = tmp_path / f"table{entry}.toml"
        measured.write_text(f"[testbed]\nprecision = {_precision(entry)}\n")
        result = runner.invoke(app, ["calibrate", *scans, "--model", "beam", "--coupling-from", str(measured),
                                     "--out", str(tmp_path / f"b{entry}")])  # fmt: skip
        assert result.exit_code == 0, result.output
        outputs[entry] = result.output
    # The default optics couple each mirror's axis to the other's at −1.00: the valley along their difference.
    for output in outputs.values():
        assert "the optics: m1x and m2x correlated -1.00: the valley runs along m1x − m2x" in output
    assert "measured +0.6000" in outputs[-0.6] and "measured: m1x and m2x correlated +0.60" in outputs[-0.6]
    assert "note: m1x–m2x, m1y–m2y have opposite signs in the optics and on the table" in outputs[-0.6]
    assert "measured -0.6000" in outputs[0.6] and "opposite signs" not in outputs[0.6]


def test_the_wilson_interval_of_a_deployment_test() -> None:
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(29, 30) == pytest.approx((0.8333, 0.9941), abs=1e-4)
    assert wilson_interval(0, 4)[0] == pytest.approx(0.0, abs=1e-12) and wilson_interval(0, 4)[1] < 0.5
    low, high = wilson_interval(15, 30)
    assert low < 0.5 < high and high - 0.5 == pytest.approx(0.5 - low)  # symmetric about one half
    with pytest.raises(ValueError, match="11 successes of 10 trials"):
        wilson_interval(11, 10)
