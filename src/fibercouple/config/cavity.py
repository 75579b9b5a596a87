"""``[testbed.cavity]``: the optics of ``testbed.model = "cavity"``, a beam mode-matched into a Fabry–Pérot cavity.

Six axes, in order: the two lenses on their translation stages, then the tilts of two steering mirrors (m1x, m1y,
m2x, m2y). The physics is :mod:`fibercouple.optics.cavity`.
"""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from fibercouple.config.base import _Section


class CavityConfig(_Section):
    """A two-mirror cavity and the path into it; every distance along the beam (mm)."""

    length_mm: float = Field(200.0, gt=0, allow_inf_nan=False, description="The cavity's length (mm).")
    r1_mm: float = Field(500.0, gt=0, description="The input mirror's radius of curvature (mm; inf: flat).")
    r2_mm: float = Field(1000.0, gt=0, description="The end mirror's radius of curvature (mm; inf: flat).")
    finesse: float = Field(300.0, gt=1, allow_inf_nan=False, description="The cavity's finesse.")
    wavelength_nm: float = Field(1064.0, gt=0, allow_inf_nan=False, description="The laser's wavelength (nm).")
    lens1_focal_mm: float = Field(100.0, description="The first lens' focal length (mm; negative: diverging).")
    lens2_focal_mm: float = Field(150.0, description="The second lens' focal length (mm).")
    lens_gap_mm: float = Field(300.0, gt=0, description="From lens 1 to lens 2 at their stages' centres (mm).")
    lens2_to_mirror1_mm: float = Field(150.0, gt=0, description="From lens 2 to steering mirror 1 (mm).")
    mirror_gap_mm: float = Field(100.0, gt=0, description="From steering mirror 1 to mirror 2 (mm).")
    mirror2_to_cavity_mm: float = Field(200.0, gt=0, description="From steering mirror 2 to the cavity (mm).")
    lens_step_um: float = Field(
        5.0, gt=0, allow_inf_nan=False, description="How far a lens moves along the beam per step of its stage (µm)."
    )
    detector_noise: float = Field(
        0.002,
        ge=0,
        lt=0.2,
        allow_inf_nan=False,
        description="The transmission detector's noise σ, as a share of the full transmission (an emulated scope's).",
    )
    scan_nonlinearity: float = Field(
        0.0,
        gt=-0.3,
        lt=0.3,
        allow_inf_nan=False,
        description="The ramp's bow: a record's share u of its time reaches detuning u + β·u·(1 − u) free spectral "
        "ranges, β this (a piezo's), while the reading assumes a straight ramp.",
    )
    read_from_trace: bool = Field(
        False,
        description="Every reading is the HG00 share read off a fresh trace (its peaks), as a table with a scope reads "
        "it, instead of the optics' share with testbed.meter_noise_relative: slower (a trace a reading), and biased "
        "as the reading is.",
    )
    tilt_per_step_nrad: list[float] = Field(
        default_factory=lambda: [50.0, 50.0, 50.0, 50.0],
        description="Each steering mirror axis' tilt per step (nrad), m1x, m1y, m2x, m2y; the beam turns by twice it.",
    )

    @model_validator(mode="after")
    def _a_cavity_that_holds_a_mode(self) -> CavityConfig:
        if len(self.tilt_per_step_nrad) != 4 or not all(math.isfinite(t) and t != 0 for t in self.tilt_per_step_nrad):
            raise ValueError(
                f"testbed.cavity.tilt_per_step_nrad={self.tilt_per_step_nrad}: expected 4 non-zero tilts, m1x, m1y, "
                "m2x, m2y (nrad)"
            )
        if self.lens1_focal_mm == 0 or self.lens2_focal_mm == 0:
            raise ValueError("testbed.cavity: a lens' focal length cannot be 0 mm")
        g1, g2 = 1 - self.length_mm / self.r1_mm, 1 - self.length_mm / self.r2_mm
        if not 0 < g1 * g2 < 1:
            raise ValueError(
                f"testbed.cavity: a cavity of {self.length_mm:g} mm with mirror radii {self.r1_mm:g} and "
                f"{self.r2_mm:g} mm has g1·g2 = {g1 * g2:.4g}, outside (0, 1): it is not stable and has no Gaussian "
                "mode (make the mirrors' radii longer than the cavity, or one flat and the other longer than it)"
            )
        return self
