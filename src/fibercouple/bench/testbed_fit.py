"""A virtual testbed fitted to the table's scans, as ``fibercouple calibrate`` writes it.

The paper's Gaussian comes from :func:`~fibercouple.optics.calibration.calibrate_testbed`; a beam testbed has its
tilts per step fitted to the scans (:func:`beam_testbed`), set beside the coupling the table measured.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.config import BeamConfig, Config
from fibercouple.errors import ConfigError
from fibercouple.optics.calibration import calibrate_beam
from fibercouple.optics.correlation import correlation_of

#: A measured coupling further than this from the optics' (in correlation) is worth a note.
COUPLING_NOTE_ABOVE = 0.1


def is_dead_zone_csv(path: Path) -> bool:
    """Whether ``path`` is a dead-zone CSV (``lab dead-zone``'s), not a scan: by its header."""
    try:
        with path.open() as fh:
            return "Difference start-end" in fh.readline()
    except OSError:
        return False


@dataclass(frozen=True)
class BeamFit:
    """What :func:`beam_testbed` found."""

    tilt_per_step_nrad: list[float]
    peak: float  # the highest efficiency the scans read
    amplitude: float  # the losses besides the mode overlap: peak / overlap
    overlap: float  # the optics' mode overlap at the peak
    implied: NDArray[np.float64]  # the correlation between the axes that the optics imply
    measured: NDArray[np.float64] | None  # the correlation the table measured (None: not given)

    @property
    def worst_difference(self) -> float:
        """The largest difference between the implied and the measured correlation (0 without a measurement)."""
        if self.measured is None:
            return 0.0
        return float(np.max(np.abs(np.triu(self.implied - self.measured, 1))))


def beam_testbed(sections: dict[str, Any], base: Config, measured_precision: Any = None) -> BeamFit:
    """Make ``sections`` (a Gaussian testbed's, from the scans) a beam testbed with ``base``'s optics.

    :param measured_precision: ``testbed.precision`` measured on the table, compared with the optics' coupling.
    :raises ConfigError: the scans peak above what the optics can couple.
    """
    tb = sections["testbed"]
    beam = base.testbed.beam or BeamConfig()
    template = base.testbed.model_copy(
        update={"model": "beam", "beam": beam, "amplitude": tb["amplitude"], "centre_steps": tb["centre_steps"]}
    ).coupling()
    keys, fit = calibrate_beam(sections, template)  # type: ignore[arg-type]
    tilts = [float(t) for t in keys.pop("tilt_per_step_nrad")]  # type: ignore[attr-defined]
    tb.update(keys)
    tb["beam"] = {**beam.model_dump(mode="json", exclude_none=True), "tilt_per_step_nrad": tilts}
    eq = fit.equivalent
    peak = float(tb["amplitude"])
    overlap = eq.amplitude / peak  # the template's amplitude was the peak: what the optics lose comes on top
    if peak / overlap > 1:
        raise ConfigError(
            f"the scans peak at {peak:.4f}, above what these optics can couple ({overlap:.4f}, their mode overlap): "
            "check the waist, the lens and the fiber in --beam-config"
        )
    tb["amplitude"] = round(peak / overlap, 6)
    measured = None if measured_precision is None else correlation_of(np.asarray(measured_precision))
    return BeamFit(tilts, peak, peak / overlap, overlap, eq.correlation, measured)
