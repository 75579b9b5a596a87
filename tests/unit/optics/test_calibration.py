from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from fibercouple.errors import DataFileError
from fibercouple.optics import fit_scan, fit_scan_file, load_scan_csv
from tests.conftest import AXES_FILES

FIT_KEYS = ("x1", "y1", "x2", "y2")


def _read_params(path: Path) -> dict[str, float]:
    with path.open() as fh:
        return {r["parameter"]: float(r["value"]) for r in csv.DictReader(fh)}


def test_fit_reproduces_the_authors_second_fit(shared_data: Path) -> None:
    params = _read_params(shared_data / "fits" / "2nd_param_fit.csv")
    ranges = _read_params(shared_data / "fits" / "2nd_min_max_positions.csv")
    for name, key in zip(AXES_FILES, FIT_KEYS, strict=True):
        fit = fit_scan_file(shared_data / "scans" / f"moveRange_act{name}.csv")
        span = ranges[f"max_{name}"] - ranges[f"min_{name}"]
        mu = ranges[f"min_{name}"] + params[f"center_{key}"] * span
        sigma = params[f"sigma_{key}"] * span
        assert abs(fit.centre_steps - mu) < 0.01 * sigma
        assert abs(fit.width_steps - sigma) < 0.01 * sigma


def test_fit_recovers_a_synthetic_gaussian() -> None:
    x = np.linspace(5.0e6, 5.15e6, 41)
    power = 1e-7 + 8e-4 * np.exp(-((x - 5.07e6) ** 2) / (2 * 15000.0**2))
    fit = fit_scan(x, power)
    # The paper's method normalises the power by its minimum, so a small baseline barely moves the fit.
    assert fit.centre_steps == pytest.approx(5.07e6, abs=50)
    assert fit.width_steps == pytest.approx(15000, rel=0.01)


def test_scan_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFileError):
        load_scan_csv(tmp_path / "none.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text(",Pos,Power\n0,1,2\n")
    with pytest.raises(ValueError, match="Position"):
        load_scan_csv(bad)
    short = tmp_path / "short.csv"
    short.write_text(",Position,Power\n0,1,2\n0,2,3\n")
    with pytest.raises(ValueError, match="at least 4 points"):
        load_scan_csv(short)
    with pytest.raises(ValueError, match="power change"):
        fit_scan([1, 2, 3, 4], [1, 1, 1, 1])
