"""The virtual testbed.

Its coupling (the paper's fit or the beam's optics), actuators, meter and timing, and the ranges of a family of
testbeds (domain randomisation).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import Field, model_validator

from fibercouple.config.base import _Section
from fibercouple.config.cavity import CavityConfig
from fibercouple.optics import paper_data

if TYPE_CHECKING:
    from fibercouple.optics.actuators import StepSizeFigures
    from fibercouple.optics.coupling import Coupling


class RandomizeConfig(_Section):
    """Domain randomisation: each episode draws the testbed from these ranges ([low, high], uniform)."""

    width_scale: list[float] | None = Field(
        None, description="[low, high]: each axis' width is its configured width times U(low, high)."
    )
    rho: list[float] | None = Field(
        None, description="[low, high]: the coupling ρ between the mirrors' x and y axes (two_mirror_precision)."
    )
    amplitude: list[float] | None = Field(None, description="[low, high]: the peak efficiency.")
    noise_factor: list[float] | None = Field(None, description="[low, high]: the actuators' noise factor N.")
    offset_sigma: float | None = Field(
        None, ge=0, description="The optimum moves by U(−s, s)·σ per axis from its configured place."
    )
    focus_error_um: list[float] | None = Field(
        None, description="[low, high]: the fiber face's distance from the focal plane (µm; testbed.model = 'beam')."
    )
    crosstalk: list[float] | None = Field(
        None,
        description="[low, high]: the mounts' x–y crosstalk: the share of a mount's y tilt that also tilts its x, "
        "and the other way (model = 'beam': in the optics; 'gaussian': in σ units, a precision Mᵀ Λ M).",
    )
    waist_scale: list[float] | None = Field(
        None, description="[low, high]: the incoming beam's waist times U(low, high) (testbed.model = 'beam')."
    )
    mode_weight_scale: list[float] | None = Field(
        None,
        description="[low, high]: the weights of the beam's higher-order modes (all but HG00) times U(low, high): "
        "more or less of a clipped laser's HG10 (testbed.model = 'beam').",
    )
    mode_phase_rad: list[float] | None = Field(
        None,
        description="[low, high]: a phase added to the beam's higher-order modes against its HG00 (rad; "
        "testbed.model = 'beam').",
    )
    backlash_share: float | None = Field(
        None, ge=0, le=1, description="The share of episodes whose actuators have backlash play, not dead zones."
    )
    step_size_share: float | None = Field(
        None,
        ge=0,
        le=1,
        description="The share of tables whose actuators are piezo-inertia ones (steps of a size that differs by "
        "direction and varies per move, no play) instead of dead zones or backlash.",
    )
    step_backward_ratio: list[float] | None = Field(
        None, description="[low, high]: those tables' backward step over a forward one, drawn per axis."
    )
    told_play_share: float | None = Field(
        None,
        ge=0,
        le=1,
        description="Residual agents: the share of new backlash tables whose play the aligner is told "
        "(aligner.play_steps), as a lab that measured it; on the others it is not.",
    )
    step_loss: list[float] | None = Field(None, description="[low, high]: the mean fraction of steps lost at random.")
    meter_noise: list[float] | None = Field(None, description="[low, high]: the meter's relative noise σ.")
    drift_random_walk: list[float] | None = Field(
        None, description="[low, high]: σ of the optimum's random walk (steps per √s), the same on every axis."
    )
    episodes_per_table: int = Field(
        1,
        ge=1,
        description="Episodes on each drawn table before the next is drawn (1: a new table every episode). Above 1, "
        "a residual agent's aligner starts new on each new table, as it does on a table it has not learned.",
    )

    def optics_drawn(self) -> list[str]:
        """The keys set here that draw a beam testbed's optics."""
        keys = ("focus_error_um", "waist_scale", "mode_weight_scale", "mode_phase_rad")
        return [key for key in keys if getattr(self, key) is not None]

    def drifts(self) -> bool:
        """Whether some drawn tables lose steps, have an optimum that wanders or steps of uneven size."""
        uneven = self.step_size_share is not None and self.step_size_share > 0
        return uneven or any(r is not None and r[1] > 0 for r in (self.step_loss, self.drift_random_walk))

    @model_validator(mode="after")
    def _ranges(self) -> RandomizeConfig:
        allowed = {
            "width_scale": (lambda v: v > 0, "> 0"),
            "rho": (lambda v: -1 < v < 1, "in (-1, 1)"),
            "amplitude": (lambda v: 0 < v <= 1, "in (0, 1]"),
            "noise_factor": (lambda v: v >= 0, "≥ 0"),
            "focus_error_um": (lambda v: math.isfinite(v), "finite"),
            "crosstalk": (lambda v: -1 < v < 1, "in (-1, 1)"),
            "waist_scale": (lambda v: v > 0 and math.isfinite(v), "> 0"),
            "mode_weight_scale": (lambda v: v >= 0 and math.isfinite(v), "≥ 0"),
            "mode_phase_rad": (lambda v: math.isfinite(v), "finite"),
            "step_loss": (lambda v: 0 <= v <= 0.5, "in [0, 0.5]"),
            "meter_noise": (lambda v: 0 <= v < 1, "in [0, 1)"),
            "drift_random_walk": (lambda v: v >= 0 and math.isfinite(v), "≥ 0"),
            "step_backward_ratio": (lambda v: 0 < v <= 3, "in (0, 3]"),
        }
        for key, (ok, bounds) in allowed.items():
            value = getattr(self, key)
            if value is None:
                continue
            if len(value) != 2 or value[0] > value[1]:
                raise ValueError(f"testbed.randomize.{key}={value}: expected [low, high] with low ≤ high")
            if not all(ok(v) for v in value):
                raise ValueError(f"testbed.randomize.{key}={value}: expected values {bounds}")
        return self


class BeamMode(_Section):
    """One mode of the incoming beam: ``hg = [m, n]`` (Hermite–Gauss) or ``lg = [p, l]`` (Laguerre–Gauss), a weight."""

    hg: list[int] | None = Field(None, description="[m, n]: the Hermite–Gauss mode HG_mn.")
    lg: list[int] | None = Field(None, description="[p, l]: the Laguerre–Gauss mode LG_pl (through its HG expansion).")
    weight: list[float] = Field(default_factory=lambda: [1.0, 0.0], description="[re, im]: the mode's complex weight.")

    @model_validator(mode="after")
    def _one_kind(self) -> BeamMode:
        if (self.hg is None) == (self.lg is None):
            raise ValueError("testbed.beam.modes: each mode is either hg = [m, n] or lg = [p, l]")
        order = self.hg if self.hg is not None else self.lg
        assert order is not None
        if len(order) != 2:
            raise ValueError(f"testbed.beam.modes: {order} needs two numbers")
        if self.hg is not None and (min(self.hg) < 0 or max(self.hg) > 8):
            raise ValueError(f"testbed.beam.modes: hg = {self.hg}: expected orders 0 to 8")
        if self.lg is not None and (self.lg[0] < 0 or 2 * self.lg[0] + abs(self.lg[1]) > 8):
            raise ValueError(f"testbed.beam.modes: lg = {self.lg}: expected p ≥ 0 and 2p + |l| ≤ 8")
        if len(self.weight) != 2 or not all(math.isfinite(v) for v in self.weight):
            raise ValueError(f"testbed.beam.modes: weight = {self.weight}: expected [re, im]")
        return self


class BeamConfig(_Section):
    """The table's optics for ``testbed.model = "beam"`` (``fibercouple.optics.beam``).

    The defaults: a 1064 nm beam of 1.2 mm waist, mirrors 10 cm apart and 20 cm before an 11 mm lens, a fiber of
    6.2 µm mode-field diameter; the tilts per step make the 1-D widths the paper's (within 0.01 %).
    """

    wavelength_nm: float = Field(1064.0, gt=0, allow_inf_nan=False, description="The light's wavelength (nm).")
    waist_um: float = Field(1200.0, gt=0, allow_inf_nan=False, description="The incoming beam's waist radius (µm).")
    waist_before_mirror1_m: float = Field(
        0.0, allow_inf_nan=False, description="Where that waist is, before mirror 1 (m; negative: after it)."
    )
    mirror_gap_m: float = Field(0.10, ge=0, allow_inf_nan=False, description="Mirror 1 to mirror 2 (m).")
    mirror_to_lens_m: float = Field(0.20, ge=0, allow_inf_nan=False, description="Mirror 2 to the coupling lens (m).")
    focal_mm: float = Field(11.0, gt=0, allow_inf_nan=False, description="The coupling lens' focal length (mm).")
    focus_error_um: float = Field(
        0.0, allow_inf_nan=False, description="The fiber face's distance from the lens' focal plane (µm)."
    )
    fiber_mfd_um: float = Field(
        6.2, gt=0, allow_inf_nan=False, description="The fiber's mode-field diameter at the wavelength (µm)."
    )
    tilt_per_step_nrad: list[float] = Field(
        default_factory=lambda: [8.271, 5.181, 7.785, 5.558],
        description="Each axis' mirror tilt per motor step (nrad): the actuator's travel per step over the mount's "
        "lever arm (m1x, m1y, m2x, m2y).",
    )
    crosstalk: float = Field(
        0.0, gt=-1, lt=1, description="The share of a mount's y tilt that also tilts its x (and the other way)."
    )
    modes: list[BeamMode] = Field(
        default_factory=lambda: [BeamMode(hg=[0, 0])], min_length=1, description="The incoming beam's modes."
    )

    @model_validator(mode="after")
    def _tilts(self) -> BeamConfig:
        if len(self.tilt_per_step_nrad) != 4 or not all(math.isfinite(v) and v != 0 for v in self.tilt_per_step_nrad):
            raise ValueError(
                f"testbed.beam.tilt_per_step_nrad={self.tilt_per_step_nrad}: expected 4 non-zero tilts "
                "(m1x, m1y, m2x, m2y)"
            )
        if all(v == 0 for m in self.modes for v in m.weight):
            raise ValueError("testbed.beam.modes: every weight is zero; the beam carries no light")
        return self


class TestbedConfig(_Section):
    """The virtual testbed: coupling model, actuator imprecision, meter noise and timing (paper, appendix C)."""

    __test__ = False  # not a pytest test class

    axis_names: list[str] = Field(default_factory=lambda: list(paper_data.AXIS_NAMES), min_length=1)
    model: Literal["gaussian", "beam", "cavity"] = Field(
        "gaussian",
        description="gaussian: the paper's fit (centres, widths, precision); beam: the efficiency computed from "
        "[testbed.beam], the table's optics (centre_steps is where the beam is on the fiber's axis); cavity: the "
        "mode-matching of a beam into a Fabry–Pérot cavity over six axes, two lenses and two mirrors "
        "([testbed.cavity]; centre_steps is where it is matched).",
    )
    beam: BeamConfig | None = Field(
        None, description="The optics of testbed.model = 'beam' (none: the defaults of [testbed.beam])."
    )
    cavity: CavityConfig | None = Field(
        None, description="The cavity of testbed.model = 'cavity' (none: the defaults of [testbed.cavity])."
    )
    amplitude: float = Field(
        paper_data.AMPLITUDE,
        gt=0,
        le=1,
        description="Peak efficiency (with model = 'beam': the losses besides the mode overlap).",
    )
    centre_steps: list[float] = Field(default_factory=lambda: list(paper_data.CENTRE_STEPS))
    width_steps: list[float] = Field(default_factory=lambda: list(paper_data.WIDTH_STEPS))
    precision: list[list[float]] | None = Field(
        None, description="Λ in σ units (unit diagonal); none = the paper's uncoupled axes."
    )
    optimum_offset_steps: list[float] | None = Field(None, description="Misalignment of the optimum (steps).")
    drift_steps_per_s: list[float] | None = Field(None, description="Drift of the optimum (steps per second).")
    drift_random_walk_steps: list[float] | None = Field(
        None, description="σ of a random walk of the optimum (steps per √s): N(0, σ²t) after t seconds."
    )
    step_loss_fraction: float | list[float] = Field(
        0.0, description="Mean fraction of each move's steps lost at random (per axis; the counter still counts them)."
    )
    actuator_model: Literal["dead_zone", "backlash", "inertia", "picomotor"] = "dead_zone"
    noise_factor: float = Field(0.0, ge=0, description="N: 0 ideal, 1 like the paper's lab.")
    mount_seed: int = Field(
        0,
        ge=0,
        description="backlash: the seed of the mounts' play, drawn once per axis from its dead-zone distribution, so "
        "that every reset meets the same mounts, as on a real table.",
    )
    new_mount_each_reset: bool = Field(
        False,
        description="backlash: draw a new play at every seeded reset instead (a family of mounts, not one table).",
    )
    step_backward_ratio: float | list[float] | None = Field(
        None, description="inertia, picomotor: a backward step's size over a forward one's; none = the model's."
    )
    step_spread: float | None = Field(
        None, ge=0, le=1, description="inertia, picomotor: relative σ of a move's step size; none = the model's."
    )
    step_walk: float | None = Field(
        None, ge=0, le=0.1, description="inertia, picomotor: relative σ per move of a slow walk of the step size."
    )
    dead_zone_files: list[Path] | None = Field(
        None, description="One dead-zone CSV per axis; none = the paper's measured figures."
    )
    meter_noise_relative: float = Field(0.0, ge=0, lt=1, description="Relative σ of each power reading.")
    in_motion_samples: int = Field(10, ge=2, description="Power samples along each move, both ends included.")
    move_overhead_s: float = Field(0.3, ge=0, description="Time of a move besides travel (s).")
    move_time_per_step_s: float = Field(
        1.0 / 6000.0, ge=0, description="Travel time per step of the longest axis (s); 6000 steps ≈ 1.3 s in all."
    )
    moves_in_turns: bool = Field(
        False,
        description="The axes move one after another, as a KIM101 or a Picomotor 8742 drives them: a move lasts the "
        "sum of the axes' travel, and the in-motion samples follow the axes in turn.",
    )
    real_time_factor: float = Field(
        0.0, ge=0, description="Wall seconds per simulated second of a move: 0 none, 1 real time, 0.1 ten times faster."
    )
    randomize: RandomizeConfig | None = Field(None, description="Per-episode ranges (domain randomisation).")

    def step_size_figures(self) -> StepSizeFigures | None:
        """The piezo-inertia or Picomotor step sizes: the model's defaults, with what is set here (else None)."""
        from fibercouple.optics.actuators import STEP_SIZE_DEFAULTS, StepSizeFigures

        if self.actuator_model not in STEP_SIZE_DEFAULTS:
            return None
        base = STEP_SIZE_DEFAULTS[self.actuator_model]
        ratio = self.step_backward_ratio
        return StepSizeFigures(
            backward_ratio=base.backward_ratio
            if ratio is None
            else (tuple(ratio) if isinstance(ratio, list) else ratio),
            spread=base.spread if self.step_spread is None else self.step_spread,
            walk=base.walk if self.step_walk is None else self.step_walk,
            walk_bound=base.walk_bound,
        )

    def coupling(self) -> Coupling:
        """The coupling model described here: the paper's Gaussian fit, or the efficiency of the table's optics."""
        from fibercouple.optics.beam import BeamCoupling, BeamGeometry, modes_from_settings
        from fibercouple.optics.coupling import GaussianCoupling

        if self.model == "cavity":
            return self.cavity_coupling()
        if self.model == "gaussian":
            return GaussianCoupling(
                amplitude=self.amplitude,
                centre_steps=np.asarray(self.centre_steps),
                width_steps=np.asarray(self.width_steps),
                precision=None if self.precision is None else np.asarray(self.precision),
            )
        beam = self.beam or BeamConfig()
        geometry = BeamGeometry(
            wavelength_m=beam.wavelength_nm * 1e-9,
            waist_m=beam.waist_um * 1e-6,
            waist_before_mirror1_m=beam.waist_before_mirror1_m,
            mirror_gap_m=beam.mirror_gap_m,
            mirror_to_lens_m=beam.mirror_to_lens_m,
            focal_m=beam.focal_mm * 1e-3,
            focus_error_m=beam.focus_error_um * 1e-6,
            fiber_mode_radius_m=beam.fiber_mfd_um * 0.5e-6,
        )
        return BeamCoupling(
            amplitude=self.amplitude,
            centre_steps=np.asarray(self.centre_steps),
            tilt_per_step_rad=np.asarray(beam.tilt_per_step_nrad) * 1e-9,
            geometry=geometry,
            modes=modes_from_settings([m.model_dump(exclude_none=True) for m in beam.modes]),
            crosstalk=beam.crosstalk,
        )

    def cavity_coupling(self) -> Coupling:
        """The mode-matching of ``testbed.model = "cavity"``, from ``[testbed.cavity]``."""
        from fibercouple.optics.cavity import Cavity, CavityCoupling, CavityOptics

        c = self.cavity or CavityConfig()
        mm = 1e-3
        cavity = Cavity(c.length_mm * mm, c.r1_mm * mm, c.r2_mm * mm, c.finesse, c.wavelength_nm * 1e-9)
        optics = CavityOptics(
            cavity,
            lens1_focal_m=c.lens1_focal_mm * mm,
            lens2_focal_m=c.lens2_focal_mm * mm,
            lens_gap_m=c.lens_gap_mm * mm,
            lens2_to_mirror1_m=c.lens2_to_mirror1_mm * mm,
            mirror_gap_m=c.mirror_gap_mm * mm,
            mirror2_to_cavity_m=c.mirror2_to_cavity_mm * mm,
        )
        return CavityCoupling(
            self.amplitude,
            np.asarray(self.centre_steps, dtype=np.float64),
            optics,
            c.lens_step_um * 1e-6,
            np.asarray(c.tilt_per_step_nrad) * 1e-9,
        )

    def step_loss_fractions(self, n_axes: int) -> list[float]:
        """``step_loss_fraction`` as one value per axis."""
        value = self.step_loss_fraction
        return list(value) if isinstance(value, list) else [value] * n_axes

    def drifts(self) -> bool:
        """Whether the optimum moves or the counters lose track of the mechanism (drift, step loss, step sizes)."""
        return bool(
            any(self.drift_steps_per_s or [])
            or any(self.drift_random_walk_steps or [])
            or any(self.step_loss_fractions(len(self.axis_names)))
            or self.actuator_model in ("inertia", "picomotor")
            or (self.randomize is not None and self.randomize.drifts())
        )


def _check_step_sizes(tb: TestbedConfig, n_axes: int) -> None:
    """The step-size settings belong to the piezo-inertia and Picomotor models, and the dead zones to the others."""
    step_model = tb.actuator_model in ("inertia", "picomotor")
    given = [k for k in ("step_backward_ratio", "step_spread", "step_walk") if getattr(tb, k) is not None]
    if given and not step_model:
        raise ValueError(
            f"testbed.{given[0]} sets the step sizes of actuator_model 'inertia' or 'picomotor', not "
            f"{tb.actuator_model!r}"
        )
    if not step_model:
        return
    if tb.noise_factor > 0 or (tb.randomize is not None and tb.randomize.noise_factor is not None):
        raise ValueError(
            f"testbed.noise_factor scales the dead zones of 'dead_zone' and 'backlash'; actuator_model="
            f"{tb.actuator_model!r} has none (its steps vary by testbed.step_backward_ratio, step_spread, step_walk)"
        )
    ratio = tb.step_backward_ratio
    ratios = [] if ratio is None else (list(ratio) if isinstance(ratio, list) else [ratio])
    if (isinstance(ratio, list) and len(ratios) != n_axes) or any(
        not (math.isfinite(r) and 0.2 <= r <= 5) for r in ratios
    ):
        raise ValueError(
            f"testbed.step_backward_ratio={ratio!r}: expected one ratio, or one per axis ({n_axes}), each in [0.2, 5]"
        )
