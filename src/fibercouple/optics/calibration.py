"""Calibrate a virtual testbed from a lab's own measurements.

A 1-D scan moves one axis through the coupling peak while the others stay at their best position; a Gaussian fit
gives that axis' centre and width. The fit follows the paper's method (its code's ``fit.py``): both the positions
and the powers are min-max normalised per scan, and ``exp(-(s − c)²/(2w²))`` (amplitude 1, no offset) is fitted
from the start values c = 0.5, w = 0.1. Centre and width are then converted back to motor steps.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import curve_fit

from fibercouple.errors import DataFileError
from fibercouple.optics.beam import BeamCoupling, BeamFit, fit_tilts_to_widths


@dataclass(frozen=True)
class Scan:
    """A 1-D scan: positions (motor steps), the fiber power measured there (W) and, if recorded, the efficiency."""

    positions_steps: NDArray[np.float64]
    power_w: NDArray[np.float64]
    efficiency: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class AxisFit:
    """A fitted axis: centre and width in motor steps, and the same in the scan's normalised units."""

    centre_steps: float
    width_steps: float
    centre_normalised: float
    width_normalised: float
    scan_min_steps: float
    scan_max_steps: float
    #: The fit's standard errors of the centre and the width (steps): its covariance, scaled by the residuals.
    centre_sd_steps: float = float("nan")
    width_sd_steps: float = float("nan")


def load_scan_csv(path: str | Path) -> Scan:
    """Read a scan file (the format of the paper's ``moveRange_act*.csv``: columns ``Position``, ``Power``)."""
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"scan file {path} does not exist")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = {"Position", "Power"} - set(reader.fieldnames or [])
        if missing:
            raise DataFileError(
                f"{path}: expected columns 'Position' (steps) and 'Power' (W); missing {sorted(missing)}"
            )
        columns = ["Position", "Power"] + (["Efficiency"] if "Efficiency" in (reader.fieldnames or []) else [])
        try:
            rows = [[float(r[c]) for c in columns] for r in reader]
        except (TypeError, ValueError) as err:
            raise DataFileError(f"{path}: {', '.join(columns)} must be numbers ({err})") from None
    if len(rows) < 4:
        raise DataFileError(f"{path}: a scan needs at least 4 points to fit a Gaussian, found {len(rows)}")
    data = np.asarray(rows, dtype=np.float64)
    return Scan(data[:, 0], data[:, 1], data[:, 2] if len(columns) == 3 else None)


def _unit_gaussian(s: NDArray[np.float64], centre: float, width: float) -> NDArray[np.float64]:
    return np.exp(-((s - centre) ** 2) / (2 * width**2))


def fit_scan(positions_steps: ArrayLike, power_w: ArrayLike) -> AxisFit:
    """Fit one axis' Gaussian to a 1-D scan, the paper's way (see the module docstring)."""
    x = np.asarray(positions_steps, dtype=np.float64)
    p = np.asarray(power_w, dtype=np.float64)
    if x.shape != p.shape or x.ndim != 1:
        raise ValueError("positions and powers must be 1-D arrays of the same length")
    x_min, x_max = float(x.min()), float(x.max())
    p_min, p_max = float(p.min()), float(p.max())
    if x_max <= x_min or p_max <= p_min:
        raise DataFileError("a scan must span more than one position and show a power change")
    s = (x - x_min) / (x_max - x_min)
    y = (p - p_min) / (p_max - p_min)
    (centre, width), covariance = curve_fit(_unit_gaussian, s, y, p0=(0.5, 0.1))
    width = abs(float(width))
    span = x_max - x_min
    sd = np.sqrt(np.clip(np.diag(covariance), 0.0, None)) * span if np.all(np.isfinite(covariance)) else [np.nan] * 2
    return AxisFit(
        centre_steps=x_min + float(centre) * span,
        width_steps=width * span,
        centre_normalised=float(centre),
        width_normalised=width,
        scan_min_steps=x_min,
        scan_max_steps=x_max,
        centre_sd_steps=float(sd[0]),
        width_sd_steps=float(sd[1]),
    )


def fit_scan_file(path: str | Path) -> AxisFit:
    """Read a scan file and fit its Gaussian (see :func:`fit_scan`)."""
    scan = load_scan_csv(path)
    return fit_scan(scan.positions_steps, scan.power_w)


def calibrate_testbed(
    scan_files: Sequence[str | Path],
    dead_zone_files: Sequence[str | Path] | None = None,
    axis_names: list[str] | None = None,
    amplitude: float | None = None,
) -> dict[str, dict[str, object]]:
    """A testbed calibration from one scan per axis (in axis order) and, optionally, one dead-zone file per axis.

    Returns the ``[testbed]`` and ``[reset]`` sections of a config: the fitted centres and widths, the amplitude,
    the dead-zone files, and neutral positions at the fitted optimum.

    :param amplitude: the table's peak efficiency; None: the highest efficiency the scans read (their ``Efficiency``
        column). That is the peak when a scan passes through the optimum, a little below it otherwise: a scan through
        a point beside the optimum of coupled axes peaks lower (``fibercouple commission`` probes the peak itself).
    :raises DataFileError: a scan cannot be read, or ``amplitude`` is None and a scan has no efficiency.
    """
    from fibercouple.optics.actuators import load_dead_zone_csv

    scans = [load_scan_csv(p) for p in scan_files]
    fits = [fit_scan(s.positions_steps, s.power_w) for s in scans]
    if amplitude is None:
        without = [str(p) for p, s in zip(scan_files, scans, strict=True) if s.efficiency is None]
        if without:
            raise DataFileError(
                f"{without[0]} has no Efficiency column, so the table's peak efficiency cannot be measured from it "
                "(scans of the paper's code record watts only): give --amplitude, e.g. --amplitude 0.92"
            )
        amplitude = max(float(np.max(s.efficiency)) for s in scans if s.efficiency is not None)
    names = axis_names or [f"axis{i}" for i in range(len(fits))]
    if len(names) != len(fits):
        raise DataFileError(f"{len(fits)} scans for {len(names)} axes {names}: give one scan per axis, in order")
    testbed: dict[str, object] = {
        "axis_names": list(names),
        "amplitude": float(amplitude),
        "centre_steps": [round(f.centre_steps, 1) for f in fits],
        "width_steps": [round(f.width_steps, 1) for f in fits],
    }
    if dead_zone_files:
        if len(dead_zone_files) != len(fits):
            raise DataFileError(f"{len(dead_zone_files)} dead-zone files for {len(fits)} axes: give one per axis")
        for path in dead_zone_files:
            load_dead_zone_csv(path)  # refuse a broken file now rather than when the testbed starts
        testbed["dead_zone_files"] = [str(Path(p).resolve()) for p in dead_zone_files]
    return {"testbed": testbed, "reset": {"neutral_steps": [round(f.centre_steps) for f in fits]}}


def calibrate_beam(sections: dict[str, dict[str, object]], template: BeamCoupling) -> tuple[dict[str, object], BeamFit]:
    """The ``[testbed]`` of a beam testbed from :func:`calibrate_testbed`'s sections and a description of the optics.

    The tilts per step of ``template`` are fitted to the scans' widths and its centres placed at the scans' optimum
    (:func:`~fibercouple.optics.beam.fit_tilts_to_widths`); the geometry, the beam's modes and the crosstalk are the
    template's. Returns the section's new keys (``model``, ``centre_steps``, ``tilt_per_step_nrad``) and the fit.
    """
    testbed = sections["testbed"]
    widths = np.asarray(testbed["width_steps"], dtype=np.float64)
    centres = np.asarray(testbed["centre_steps"], dtype=np.float64)
    if widths.size != 4:
        raise DataFileError(
            f"a beam testbed steers one beam with two mirrors: 4 scans (m1x, m1y, m2x, m2y), got {widths.size}"
        )
    try:
        fit = fit_tilts_to_widths(template, widths, centres)
    except ValueError as err:
        raise DataFileError(f"the beam's tilts per step cannot be fitted to these scans: {err}") from None
    keys: dict[str, object] = {
        "model": "beam",
        "centre_steps": [round(float(c), 1) for c in fit.coupling.centre_steps],
        "tilt_per_step_nrad": [round(float(t) * 1e9, 5) for t in fit.coupling.tilt_per_step_rad],
    }
    return keys, fit
