"""Every setting of fibercouple, validated, with the paper's values as defaults.

The defaults are the paper's main experiment: Table 1 (P_min, P_fail, P_goal, a_max, T, n), Table 2 (the eleven
reward constants), appendix C (the virtual testbed) and the reset procedure of §3 with the constants of the
authors' code (SPEC §1.5, §2.4). A config is loaded from TOML, changed with ``section.key=value`` overrides, and
validated as a whole before anything moves: an invalid value raises :class:`ConfigError` naming the key, the value
and what is allowed. ``docs/config.md`` lists every key.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fibercouple.errors import ConfigError
from fibercouple.optics import paper_data

if TYPE_CHECKING:
    from fibercouple.optics.actuators import StepSizeFigures
    from fibercouple.optics.coupling import Coupling


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class EnvConfig(_Section):
    """The MDP: thresholds (Table 1), action scaling and the observation."""

    p_min: float = Field(0.2, gt=0, lt=1, description="P_min: a reset ends at or above this efficiency.")
    p_fail: float = Field(0.05, ge=0, lt=1, description="P_fail: an episode fails below this efficiency.")
    p_goal: float = Field(0.85, gt=0, le=1, description="P_goal: an episode succeeds above this efficiency.")
    max_action_steps: int = Field(6000, gt=0, description="a_max: an action of ±1 moves an axis by this many steps.")
    max_episode_steps: int = Field(30, gt=0, description="T: episodes are truncated after T steps.")
    history_length: int = Field(4, ge=1, description="n: number of past steps in the observation.")
    obs_power_average: bool = Field(True, description="Observe P_ave, the mean power during each move.")
    obs_power_max: bool = Field(True, description="Observe P_max and x_max, the peak during each move and where.")
    obs_positions: bool = Field(
        False, description="Append the standardized absolute positions (the paper shows this hurts under drift)."
    )
    position_scale_steps: float = Field(
        75000.0, gt=0, description="Positions are observed as (x − neutral)/scale; 75k is half the paper's scan."
    )


class RewardConfig(_Section):
    """The reward constants of the paper's §3 (Table 2)."""

    amp_step: float = Field(10.0, ge=0, description="A_s")
    amp_fail: float = Field(100.0, ge=0, description="A_f (≥ A_s)")
    amp_goal: float = Field(100.0, ge=0, description="A_g (≥ A_s)")
    alpha_step: float = Field(0.9, ge=0, le=1, description="α_s")
    alpha_fail: float = Field(0.5, ge=0, le=1, description="α_f")
    alpha_goal: float = Field(0.5, ge=0, le=1, description="α_g")
    beta_step: float = Field(5.0, description="β_s")
    beta_fail_time: float = Field(5.0, description="β_f1")
    beta_fail_power: float = Field(5.0, description="β_f2")
    beta_goal_time: float = Field(5.0, description="β_g1")
    beta_goal_power: float = Field(1.0, description="β_g2")

    @model_validator(mode="after")
    def _amplitudes_ordered(self) -> RewardConfig:
        # The paper (§3): "the return should never be higher when staying just below the goal than when actually
        # reaching the goal", enforced by A_f, A_g ≥ A_s.
        for key in ("amp_fail", "amp_goal"):
            if getattr(self, key) < self.amp_step:
                raise ValueError(
                    f"reward.{key}={getattr(self, key)} is below reward.amp_step={self.amp_step}: "
                    "the paper requires A_f, A_g ≥ A_s so that failing never pays and the goal always does"
                )
        return self


class GoalConfig(_Section):
    """The goal schedule (curriculum): the goal in effect as a function of the training step.

    ``constant`` keeps ``env.p_goal``; ``step`` raises it from ``start`` to ``env.p_goal`` in ``raises`` equal
    steps spread over ``duration_steps``; ``linear`` raises it linearly over ``duration_steps`` and then holds it.
    Only training steps count (not evaluation steps), and the value is capped at ``env.p_goal``.
    """

    schedule: Literal["constant", "step", "linear"] = "constant"
    start: float | None = Field(None, gt=0, le=1, description="P_goal at training step 0 (step/linear).")
    raises: int = Field(9, ge=1, description="Number of raises of the step schedule (the paper: 9).")
    duration_steps: int = Field(100_000, gt=0, description="Training steps until the final goal is reached.")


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
        """Whether some drawn tables lose steps or have an optimum that wanders."""
        return any(r is not None and r[1] > 0 for r in (self.step_loss, self.drift_random_walk))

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
    model: Literal["gaussian", "beam"] = Field(
        "gaussian",
        description="gaussian: the paper's fit (centres, widths, precision); beam: the efficiency computed from "
        "[testbed.beam], the table's optics (centre_steps is where the beam is on the fiber's axis).",
    )
    beam: BeamConfig | None = Field(
        None, description="The optics of testbed.model = 'beam' (none: the defaults of [testbed.beam])."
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


class ResetConfig(_Section):
    """The reset procedure (the paper's §3; appendix C's methods B and C)."""

    method: Literal["paper", "neutral", "random_box", "authors"] = Field(
        "paper",
        description="paper (A), neutral every episode (B), uniform random box (C, virtual only); authors: what the "
        "authors' code does (SPEC §1.5, virtual only), for point-by-point comparisons with the paper's curves.",
    )
    neutral_steps: list[float] = Field(default_factory=lambda: list(paper_data.CENTRE_STEPS))
    neutral: Literal["auto", "fixed", "follow"] = Field(
        "auto",
        description="fixed: neutral stays at neutral_steps; follow: it moves to where the goal was last reached; "
        "auto: follow on the table and on a testbed that drifts or loses steps, else fixed.",
    )
    follow_goals: int = Field(5, ge=1, description="follow: neutral is the median of the counters at the last K goals.")
    neutral_every_episodes: int = Field(10, ge=1, description="Case 3: go to neutral every this many episodes.")
    neutral_below_power: float = Field(0.09, ge=0, lt=1, description="Case 3: go to neutral below this power.")
    neutral_search_step_steps: int = Field(10_000, ge=0, description="Random search around neutral: ± steps.")
    neutral_search_moves: int = Field(10, ge=0, description="Random search around neutral: number of moves.")
    search_radius_steps: int = Field(
        60_000, ge=0, description="First-light search: out to ± this many steps per axis around neutral (0: none)."
    )
    search_spacing_steps: int = Field(20_000, gt=0, description="First-light search: grid spacing (steps).")
    search_threshold: float = Field(
        0.01, gt=0, lt=1, description="First-light search: a reading above this is light; climb from there."
    )
    target_margin: float = Field(0.1, ge=0, description="Case 1 target is U(P_min + margin, P_goal).")
    random_step_steps: int = Field(10_000, ge=1, description="Case 1 random steps: ± steps per axis.")
    hill_step_steps: int = Field(1000, ge=1, description="Case 2 hill climb: step size before the random scale.")
    hill_step_scale_min: float = Field(0.5, gt=0)
    hill_step_scale_max: float = Field(2.0, gt=0)
    hill_drop_tolerance: float = Field(0.002, ge=0, description="A drop larger than this reverses an axis.")
    final_random_step_steps: int = Field(1000, ge=0, description="Final random steps: ± steps per axis.")
    max_moves: int = Field(500, ge=1, description="A reset that needs more moves stops with an error.")
    box_half_width_steps: int = Field(21_000, ge=0, description="Method C: half width of the box (4.2e4 / 2).")
    authors_radius_steps: int = Field(
        109_227, ge=0, description="authors: every reset starts at a random position within ± this of neutral."
    )
    authors_neutral: Literal["random", "peak"] = Field(
        "random",
        description="authors: the 'neutral' visit of their testbed's unpublished helper. random: a fresh random "
        "position within ±authors_radius_steps of neutral (the reading that reproduces their reset samples); peak: "
        "neutral itself.",
    )
    authors_max_draws: int = Field(
        10_000,
        ge=1,
        description="authors: a reset that needs more fresh draws than this stops with an error (their code has no "
        "cap); each draw restarts the count of max_moves.",
    )

    @model_validator(mode="after")
    def _scale_ordered(self) -> ResetConfig:
        if self.hill_step_scale_min > self.hill_step_scale_max:
            raise ValueError(
                f"reset.hill_step_scale_min={self.hill_step_scale_min} exceeds "
                f"reset.hill_step_scale_max={self.hill_step_scale_max}"
            )
        if 0 < self.search_radius_steps < self.search_spacing_steps:
            raise ValueError(
                f"reset.search_radius_steps={self.search_radius_steps} is below reset.search_spacing_steps="
                f"{self.search_spacing_steps}: the search would have no point; use 0 to turn it off"
            )
        return self


class SafetyConfig(_Section):
    """The safety guard: a travel window per axis and a maximum step per command."""

    window_min_steps: float | list[float] = Field(3e6, description="Lowest allowed counter position (steps).")
    window_max_steps: float | list[float] = Field(7e6, description="Highest allowed counter position (steps).")
    max_agent_step_steps: int = Field(6000, gt=0, description="Largest agent move per axis (steps); clipped.")
    max_reset_step_steps: int = Field(10_000, gt=0, description="Largest reset move per axis (steps); refused.")

    @model_validator(mode="after")
    def _window_is_a_range_of_counter_values(self) -> SafetyConfig:
        # A KST101 counter is a signed 32-bit integer: a window beyond it (or infinite) protects nothing and would
        # overflow the step arithmetic.
        for key in ("window_min_steps", "window_max_steps"):
            value = getattr(self, key)
            for v in value if isinstance(value, list) else [value]:
                if not (math.isfinite(v) and abs(v) <= COUNTER_LIMIT_STEPS):
                    raise ValueError(
                        f"safety.{key}={v!r} is not a controller position: expected a finite number of steps within "
                        f"±{COUNTER_LIMIT_STEPS} (the KST101's 32-bit counter)"
                    )
        return self


#: The range of a KST101 position counter (signed 32 bits).
COUNTER_LIMIT_STEPS = 2**31 - 1

_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?|mps")


AlignerName = Literal["random", "hill", "separable", "quadratic", "spsa", "nelder-mead"]


class AgentConfig(_Section):
    """The learning algorithm and its hyperparameters (the paper's appendix D unless overridden)."""

    algo: str = Field(
        "tqc",
        pattern=r"^[a-z][a-z0-9_]*$",
        description="The algorithm, a name of the registry (fibercouple.agents.registry): sac, tqc, crossq, td3, ddpg, "
        "ppo or a2c (the paper's main experiments used TQC).",
    )
    hyperparameters: dict[str, Any] = Field(
        default_factory=dict, description="Overrides of the paper's hyperparameters, e.g. {learning_rate = 1e-3}."
    )
    net_arch: list[int] | None = Field(None, description="Hidden layer sizes of actor and critic; none = default.")
    device: str = Field("auto", description="torch device: auto, cpu, cuda, cuda:N or mps.")
    critic_layer_norm: bool = Field(False, description="LayerNorm after each hidden layer of the critics (sac, tqc).")
    critic_dropout: float = Field(
        0.0, ge=0, lt=1, description="Dropout after each hidden layer of the critics (DroQ: 0.01; sac, tqc)."
    )
    critic_ensemble: int | None = Field(
        None, ge=2, description="REDQ (sac): N critics, the target's minimum over a random subset of them."
    )
    critic_target_subset: int = Field(2, ge=1, description="REDQ: M, the size of the target's random subset.")
    residual: AlignerName | None = Field(
        None,
        description="A residual agent over this aligner (e.g. quadratic): the move is the aligner's proposal plus "
        "residual_scale times the agent's action, and the agent sees the proposal; none = a plain agent.",
    )
    residual_scale: float = Field(
        0.5, gt=0, le=2, description="Residual agents: the agent's action in units of a_max, added to the aligner's."
    )
    residual_filter: bool = Field(
        False, description="Residual agents: true is residual_defer = 'q-filter' (the setting residual_defer replaces)."
    )
    residual_defer: Literal["off", "q-filter", "agree"] = Field(
        "agree",
        description="Residual agents, when tested and deployed (evaluate, compare, hold, commission, the evaluations "
        "of train): agree = the aligner moves alone unless every critic values the correction above none by more "
        "than residual_defer_margin; q-filter = unless the critics' minimum values it above none; off = always "
        "corrected. The rule of the command's config, else of the run's.",
    )
    residual_defer_margin: float = Field(
        0.0, ge=0, allow_inf_nan=False, description="Residual agents, agree: the margin (in the return's units)."
    )
    residual_noise: float = Field(
        0.1,
        gt=0,
        le=1,
        description="Residual agents: the spread σ of the agent's exploration at the start (before the squashing) "
        "and the entropy target's (SAC, TQC, CrossQ); the action noise of TD3 and DDPG.",
    )

    @model_validator(mode="after")
    def _shapes(self) -> AgentConfig:
        # What each algorithm accepts (critic options, hyperparameter values) is the registry's to say:
        # fibercouple.agents.registry.check_settings.
        if self.critic_ensemble is not None and not 1 <= self.critic_target_subset <= self.critic_ensemble:
            raise ValueError(
                f"agent.critic_target_subset={self.critic_target_subset}: expected 1 … agent.critic_ensemble="
                f"{self.critic_ensemble}"
            )
        if not _DEVICE.fullmatch(self.device):
            raise ValueError(f"agent.device={self.device!r}: expected auto, cpu, cuda, cuda:N or mps")
        if self.residual_filter and "residual_defer" not in self.model_fields_set:
            object.__setattr__(self, "residual_defer", "q-filter")  # what residual_filter = true meant
        if self.residual == "nelder-mead":
            raise ValueError(
                "agent.residual='nelder-mead': its simplex runs in a thread of its own, whose place within an episode "
                "a checkpoint cannot hold; expected quadratic, separable, hill, spsa or random"
            )
        if self.net_arch is not None and (not self.net_arch or any(width < 1 for width in self.net_arch)):
            raise ValueError(f"agent.net_arch={self.net_arch}: expected one or more layer widths, each ≥ 1")
        return self


class TrainConfig(_Section):
    """Training, checkpoints and evaluation during training."""

    total_steps: int = Field(100_000, gt=0, description="Env steps to train for.")
    checkpoint_every_steps: int = Field(1000, gt=0, description="Write a checkpoint every this many steps.")
    keep_checkpoints: int = Field(3, ge=1, description="Keep the last K checkpoints.")
    watch_every_episodes: int = Field(
        4,
        ge=0,
        le=1000,
        description="Residual agents: of every this many training episodes one tests the agent (deterministic, "
        "deferring) and one its aligner alone; when the agent is below the aligner with confidence, the exploring "
        "episodes make the aligner's moves until it is not (0: off; else at least 3).",
    )
    watch_window: int = Field(
        20, ge=5, le=1000, description="Residual agents: the tests of each that the watch compares (the last ones)."
    )
    eval_every_steps: int = Field(10_000, ge=0, description="Evaluate every this many steps (0: never).")
    eval_episodes: int = Field(100, gt=0, description="Episodes per evaluation.")
    eval_goal: Literal["final", "current"] = Field("final", description="Evaluate at env.p_goal or the goal in effect.")
    replay_on_goal_change: Literal["keep", "clear"] = Field("keep", description="What to do with the replay buffer.")
    tensorboard: bool = Field(True, description="Write TensorBoard logs to the run folder.")
    log_steps: bool = Field(True, description="Log every step to the run's SQLite file.")
    progress_interval_s: float = Field(30.0, gt=0, description="Seconds between progress lines when not on a terminal.")
    normalization_peak_power: float | None = Field(
        None, gt=0, le=1, description="Peak efficiency for the normalised return; none = testbed.amplitude."
    )
    learner: Literal["sync", "async"] = Field(
        "sync", description="sync: updates after each step (SB3's loop); async: updates while the motors move."
    )
    updates_per_step: int | None = Field(
        None, ge=1, description="sync: gradient updates per env step; none = the algorithm's gradient_steps (1)."
    )
    actor_warmup_updates: int | None = Field(
        None,
        ge=0,
        description="Gradient updates of the critics alone before the actor's first update (off-policy), counted "
        "from this run's start; none = 200 for a residual agent or a fine-tune (--init-from), 0 otherwise.",
    )
    actor_lr_factor: float | None = Field(
        None,
        gt=0,
        le=1,
        description="The actor's learning rate over the model's (off-policy); none = 0.1 for a residual agent or a "
        "fine-tune, 1 otherwise.",
    )
    actor_anchor: float | None = Field(
        None,
        ge=0,
        lt=1,
        description="After each actor update its weights move back toward the run's starting weights by this "
        "fraction of the way (off-policy); none = 0.01 for a fine-tune (--init-from), 0 otherwise.",
    )
    min_updates_per_step: int = Field(1, ge=0, description="async: the step waits for at least this many updates.")
    max_updates_per_step: int = Field(20, ge=1, description="async: at most this many updates per step.")
    demos: str | None = Field(
        None,
        description="Demonstrations at the head of the replay buffer before the agent learns (a new run only): "
        "NAME:EPISODES of an aligner (table steps) or RUN[:STEP] (another run's transitions, not new table steps).",
    )
    prior: list[str] = Field(
        default_factory=list,
        description="Prior data kept apart, mixed into every batch: NAME:EPISODES of an aligner, RUN[:STEP] buffers.",
    )
    prior_fraction: float = Field(0.5, ge=0, lt=1, description="The share of every batch drawn from the prior data.")
    prior_size: int = Field(100_000, ge=1, description="Capacity of the prior buffer (transitions).")

    @model_validator(mode="after")
    def _watch(self) -> TrainConfig:
        if self.watch_every_episodes in (1, 2):
            raise ValueError(
                f"train.watch_every_episodes={self.watch_every_episodes}: expected 0 (off) or 3 and more (a test of "
                "the agent, one of its aligner, and an episode that explores)"
            )
        return self


#: The controllers an axis can be driven by: a KST101 stepper cube, one channel of a KIM101 piezo-inertia cube, one
#: motor of a New Focus Picomotor 8742.
ActuatorKind = Literal["kst101", "kim101", "picomotor8742"]
#: The model string each kind's controller reports, when ``model`` is not set.
ACTUATOR_MODELS: dict[str, str] = {"kst101": "KST101", "kim101": "KIM101", "picomotor8742": "8742"}
#: The kinds with four channels, one moving at a time (the axes name the controller's serial and their channel).
CHANNEL_KINDS = ("kim101", "picomotor8742")
#: The entry-point group where another package registers a kind of controller: ``name = "module:function"``, the
#: function called as ``open(axes, timeout_s, retries)`` with the axes of one controller (docs/lab.md).
ACTUATOR_ENTRY_POINT_GROUP = "fibercouple.actuators"


def plugin_actuator_kinds() -> dict[str, str]:
    """The kinds of controller that installed packages register (name → ``module:function``), beside the built-in."""
    from importlib.metadata import entry_points

    return {
        ep.name: ep.value for ep in entry_points(group=ACTUATOR_ENTRY_POINT_GROUP) if ep.name not in ACTUATOR_MODELS
    }


class ActuatorConfig(_Section):
    """One motorised axis: a KST101 stepper cube, a channel of a KIM101 piezo cube or a motor of a Picomotor 8742."""

    name: str = Field(description="Axis name; the list's names must equal testbed.axis_names, in order.")
    kind: str = Field(
        "kst101",
        description="The controller: kst101 (a stepper cube, one axis), kim101 (a piezo-inertia cube) or "
        "picomotor8742 (a Picomotor controller): four channels each, one moving at a time.",
    )
    serial: str = Field(
        description="The controller's serial number (a KST101's or KIM101's 8 digits, the last word of an 8742's "
        "*IDN?)."
    )
    channel: int | None = Field(
        None, ge=1, le=4, description="The channel (1–4) of a kim101 or picomotor8742 axis; none for a KST101."
    )
    connection: str | None = Field(
        None,
        description="How to reach it: the serial number (Windows), /dev/ttyUSBn or a pyserial URL such as "
        "socket://127.0.0.1:47101; none = the serial number. An 8742: HOST or HOST:PORT (Ethernet) or usb:N.",
    )
    model: str | None = Field(None, description="Expected model string of the controller; none = the kind's.")
    address: int | None = Field(
        None,
        ge=1,
        le=31,
        description="A picomotor8742 on a daisy chain (RS-485): its address (1–31); the controllers of one chain share "
        "the connection of the one that is cabled to the computer. None: the controller at the connection alone.",
    )

    @model_validator(mode="after")
    def _channel_of_the_kind(self) -> ActuatorConfig:
        if self.kind not in ACTUATOR_MODELS:
            plugins = plugin_actuator_kinds()
            if self.kind not in plugins:
                known = ", ".join([*ACTUATOR_MODELS, *plugins])
                raise ValueError(
                    f"lab.actuators: axis {self.name} has kind = {self.kind!r}, which no installed package provides; "
                    f"expected one of {known}"
                )
            if self.model is None:
                raise ValueError(
                    f"lab.actuators: axis {self.name} is a {self.kind} (a registered kind) and needs its model, so "
                    "that another controller at that address is refused"
                )
            return self
        if self.kind in CHANNEL_KINDS and self.channel is None:
            raise ValueError(
                f"lab.actuators: axis {self.name} is a {self.kind} and needs its channel (1–4): set channel = 1 … 4"
            )
        if self.kind == "picomotor8742" and self.connection is None:
            raise ValueError(
                f"lab.actuators: axis {self.name} is a picomotor8742 and needs its connection: HOST or HOST:PORT "
                "(Ethernet) or usb:N"
            )
        if self.kind == "kst101" and self.channel is not None:
            raise ValueError(
                f"lab.actuators: axis {self.name} has channel = {self.channel}, but a kst101 drives one axis and has "
                'no channels; remove channel or set kind = "kim101" or "picomotor8742"'
            )
        if self.address is not None and self.kind != "picomotor8742":
            raise ValueError(
                f"lab.actuators: axis {self.name} has address = {self.address}, but only a picomotor8742 is reached "
                f"through a daisy chain; remove address (a {self.kind} has its own connection)"
            )
        return self

    @property
    def expected_model(self) -> str:
        """The model string the controller must report: ``model``, or the kind's."""
        return self.model or ACTUATOR_MODELS.get(self.kind, "")


#: The meters: a Thorlabs PM100/PM160, or any SCPI instrument whose query returns a number (a DMM on a photodiode).
MeterKind = Literal["thorlabs-pm", "scpi"]
#: The settings of an scpi meter only.
_SCPI_ONLY = ("query", "setup", "scale", "offset", "valid_min", "valid_max")


class MeterConfig(_Section):
    """A meter on VISA (pyvisa-py): a Thorlabs PM100/PM160, or any SCPI instrument (a voltmeter on a photodiode)."""

    kind: MeterKind = Field(
        "thorlabs-pm", description="thorlabs-pm (MEAS:POW?, the wavelength set) or scpi (the query given here)."
    )
    resource: str = Field(description="VISA resource, e.g. USB0::0x1313::0x807B::1922851::0::INSTR.")
    serial: str = Field(description="Expected serial number (the third field of *IDN?).")
    model: str | None = Field(
        None, description="Expected model (the second field of *IDN?); none = PM160 (thorlabs-pm); needed for scpi."
    )
    query: str = Field("MEAS:VOLT:DC?", description="scpi: the query of one reading.")
    setup: list[str] = Field(
        default_factory=list, description="scpi: commands sent once after *CLS at start-up (a range, an NPLC)."
    )
    scale: float = Field(
        1.0, allow_inf_nan=False, description="scpi: a reading is scale × the instrument's number + offset."
    )
    offset: float = Field(0.0, allow_inf_nan=False, description="scpi: see scale (the photodiode's dark signal).")
    valid_min: float | None = Field(
        None, allow_inf_nan=False, description="scpi: a number below this is over range (not a reading)."
    )
    valid_max: float | None = Field(
        None, allow_inf_nan=False, description="scpi: a number above this is over range (a saturated photodiode)."
    )

    @model_validator(mode="after")
    def _settings_of_the_kind(self) -> MeterConfig:
        if self.kind == "scpi" and self.model is None:
            raise ValueError(
                f"lab: the scpi meter {self.serial} needs its model (the second field of its *IDN? reply), so that "
                "another instrument at that address is refused"
            )
        if self.kind == "scpi" and self.scale == 0:
            raise ValueError(f"lab: the scpi meter {self.serial} has scale = 0, which makes every reading the offset")
        if self.kind == "thorlabs-pm":
            # What differs from the defaults (a saved config writes every key: being present is not being set).
            fields = MeterConfig.model_fields
            set_here = [k for k in _SCPI_ONLY if getattr(self, k) != fields[k].get_default(call_default_factory=True)]
            if set_here:
                raise ValueError(
                    f"lab: the meter {self.serial} is a thorlabs-pm, which reads MEAS:POW? in watts; {set_here[0]} is "
                    'a setting of kind = "scpi"'
                )
        if self.valid_min is not None and self.valid_max is not None and self.valid_min >= self.valid_max:
            raise ValueError(
                f"lab: the meter {self.serial} has valid_min = {self.valid_min:g} ≥ valid_max = {self.valid_max:g}"
            )
        return self

    @property
    def expected_model(self) -> str:
        """The model string the meter must report: ``model``, or PM160 for a thorlabs-pm."""
        return self.model or "PM160"


class LabConfig(_Section):
    """The real optical table: devices, calibration and the laser check."""

    actuators: list[ActuatorConfig] = Field(default_factory=list)
    fiber_meter: MeterConfig | None = None
    reference_meter: MeterConfig | None = None
    wavelength_nm: float = Field(1064.0, gt=0, description="Set on both meters at start-up.")
    calibration_slope: float = Field(
        paper_data.REFERENCE_CALIBRATION_SLOPE,
        gt=0,
        description="a in P_input = a·P_ref + b (the paper's, March 2024).",
    )
    calibration_offset_w: float = Field(
        paper_data.REFERENCE_CALIBRATION_OFFSET_W, description="b in P_input = a·P_ref + b (W)."
    )
    laser_min_reference_w: float = Field(3e-4, ge=0, description="Pause below this reference power (W).")
    laser_resume_reference_w: float = Field(3.5e-4, ge=0, description="Resume at or above this (W).")
    # Every time below is finite and bounded: an infinite timeout turns a safety stop off, and sleeps beyond these
    # bounds overflow the timers they feed.
    laser_settle_s: float = Field(
        2.0, ge=0, le=3600, allow_inf_nan=False, description="Wait after the laser is back before going on (s)."
    )
    laser_poll_s: float = Field(
        1.0, gt=0, le=600, allow_inf_nan=False, description="Sleep between reference checks while paused (s)."
    )
    laser_timeout_s: float = Field(
        600.0, gt=0, le=86_400, allow_inf_nan=False, description="Give up after the laser has been off this long (s)."
    )
    sample_period_s: float = Field(
        0.002,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="Pause between in-motion readings (s); 0 reads as fast as the meter answers.",
    )
    poll_period_s: float = Field(
        0.002, gt=0, le=10, allow_inf_nan=False, description="Pause between 'still moving?' queries (s)."
    )
    settle_s: float = Field(
        0.005,
        ge=0,
        le=60,
        allow_inf_nan=False,
        description="Wait after all axes stopped before the settled reading (s).",
    )
    move_timeout_s: float = Field(
        30.0, gt=0, le=3600, allow_inf_nan=False, description="A move that takes longer is stopped (s)."
    )
    io_timeout_s: float = Field(1.0, gt=0, le=600, allow_inf_nan=False, description="Timeout of one device query (s).")
    retries: int = Field(
        3, ge=0, le=10, description="Retries of a failed device query (at most 10: a silent controller ends the run)."
    )
    retry_backoff_s: float = Field(
        0.2,
        ge=0,
        le=5,
        allow_inf_nan=False,
        description="First wait before a retry; doubles each time, up to 5 s (s).",
    )

    @model_validator(mode="after")
    def _laser_pair(self) -> LabConfig:
        # Separate suspend and resume thresholds, validated as a pair (as Bluesky's suspenders do).
        if self.laser_resume_reference_w < self.laser_min_reference_w:
            raise ValueError(
                f"lab.laser_resume_reference_w={self.laser_resume_reference_w} is below "
                f"lab.laser_min_reference_w={self.laser_min_reference_w}: the laser must be back above the pause "
                "threshold before training resumes"
            )
        return self

    @model_validator(mode="after")
    def _one_instrument_each(self) -> LabConfig:
        # One motor driven as two axes would move two mirrors' worth with one motor (and lock itself out). A KIM101
        # drives four motors: its axes share the serial number, each on its own channel, all of the one kind.
        seen: dict[tuple[str, int | None], str] = {}
        kinds: dict[str, ActuatorConfig] = {}
        for actuator in self.actuators:
            first = kinds.setdefault(actuator.serial, actuator)
            if first.kind != actuator.kind:
                raise ValueError(
                    f"lab.actuators: axes {first.name} ({first.kind}) and {actuator.name} ({actuator.kind}) name the "
                    f"same controller {actuator.serial}; one controller is of one kind"
                )
            key = (actuator.serial, actuator.channel)
            if key in seen:
                where = f"channel {actuator.channel} of " if actuator.channel is not None else ""
                raise ValueError(
                    f"lab.actuators: axes {seen[key]} and {actuator.name} both name {where}the controller "
                    f"{actuator.serial}; each axis needs its own motor (its own serial number, or channel)"
                )
            seen[key] = actuator.name
        _check_daisy_chains(self.actuators)
        names = [a.name for a in self.actuators]
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"lab.actuators: the axis name {twice[0]!r} is given twice; each axis needs its own name")
        meters = [m for m in (self.fiber_meter, self.reference_meter) if m is not None]
        if len(meters) == 2 and meters[0].serial == meters[1].serial:
            raise ValueError(
                f"lab.fiber_meter and lab.reference_meter both name the meter {meters[0].serial}; they must be two "
                "meters (one behind the fiber, one on the reference arm)"
            )
        return self


def _check_daisy_chains(actuators: list[ActuatorConfig]) -> None:
    """8742s that share a connection are a daisy chain: each needs its own address, and one controller one."""
    chains: dict[str, dict[str, ActuatorConfig]] = {}
    for actuator in actuators:
        if actuator.kind == "picomotor8742" and actuator.connection is not None:
            chains.setdefault(actuator.connection, {}).setdefault(actuator.serial, actuator)
        first = chains.get(actuator.connection or "", {}).get(actuator.serial)
        if first is not None and first.address != actuator.address:
            raise ValueError(
                f"lab.actuators: axes {first.name} and {actuator.name} are on the controller {actuator.serial} but "
                f"give it the addresses {first.address} and {actuator.address}; one controller has one address"
            )
    for connection, controllers in chains.items():
        if len(controllers) < 2:
            continue
        unaddressed = [a for a in controllers.values() if a.address is None]
        if unaddressed:
            raise ValueError(
                f"lab.actuators: the 8742s {', '.join(controllers)} share the connection {connection!r}, a daisy "
                f"chain, so each needs its address; axis {unaddressed[0].name} (controller {unaddressed[0].serial}) "
                "has none: set address = 1 … 31 (the 8742's front panel or its SA? reply)"
            )
        addresses = [a.address for a in controllers.values() if a.address is not None]
        if len(set(addresses)) != len(addresses):
            twice = sorted({a for a in addresses if addresses.count(a) > 1})[0]
            raise ValueError(
                f"lab.actuators: two 8742s on the connection {connection!r} have the address {twice}; each controller "
                "of a daisy chain needs its own"
            )


class AlignerConfig(_Section):
    """The training-free aligners of ``fibercouple align`` and ``compare`` (``fibercouple.aligners``)."""

    method: AlignerName = Field("quadratic", description="The aligner: the full-quadratic model by default.")
    width_steps: list[float] | None = Field(
        None, description="The calibrated width σ of each axis (steps); none = testbed.width_steps."
    )
    play_steps: list[float] | None = Field(
        None,
        description="The mounts' play (backlash) per axis (steps), as lab dead-zone or commission measures it: "
        "the aligner follows where the play is engaged, takes the counters minus it for the mirrors' positions and "
        "adds the play a reversal takes up to its moves; none = the counters are the positions.",
    )
    peak_power: float | None = Field(
        None,
        gt=0,
        le=1,
        description="The peak efficiency the model-based aligners expect (what commissioning measured); with it the "
        "start's reading says how far the optimum is. none = testbed.amplitude.",
    )
    in_motion_weight: float = Field(
        0.2, ge=0, le=1, description="Weight of an in-motion sample against a settled reading in the model fits."
    )
    drift_sigma: float = Field(
        0.3, gt=0, description="How far (in σ) the optimum may have moved between two episodes (the prior's width)."
    )
    memory_episodes: int = Field(30, ge=1, description="Episodes of moves the quadratic aligner identifies H from.")
    robust_delta: float = Field(0.05, gt=0, description="Huber threshold of the fits, in log-power residual.")
    hill_step_sigma: float = Field(0.4, gt=0, description="Hill climb: first step of each axis, in σ.")
    spsa_step_sigma: float = Field(0.3, gt=0, description="SPSA: perturbation size, in σ.")
    simplex_step_sigma: float = Field(0.4, gt=0, description="Nelder–Mead: size of the first simplex, in σ.")


class BenchConfig(_Section):
    """Which bench runs the env: the virtual testbed or the table."""

    kind: Literal["virtual", "lab"] = Field("virtual", description="Which bench runs the env: virtual or lab.")


class Config(_Section):
    """The whole configuration of a run."""

    seed: int = Field(0, ge=0, description="One seed drives every random source of a run.")
    env: EnvConfig = Field(default_factory=EnvConfig)
    reward: RewardConfig = Field(default_factory=RewardConfig)
    goal: GoalConfig = Field(default_factory=GoalConfig)
    testbed: TestbedConfig = Field(default_factory=TestbedConfig)
    reset: ResetConfig = Field(default_factory=ResetConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    bench: BenchConfig = Field(default_factory=BenchConfig)
    aligner: AlignerConfig = Field(default_factory=AlignerConfig)
    lab: LabConfig = Field(default_factory=LabConfig)
    agent: AgentConfig = Field(default_factory=AgentConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)

    @property
    def n_axes(self) -> int:
        """The number of mirror axes (``testbed.axis_names``)."""
        return len(self.testbed.axis_names)

    def neutral_mode(self) -> Literal["fixed", "follow"]:
        """``reset.neutral`` resolved: ``auto`` follows on the table and on a testbed that drifts or loses steps."""
        if self.reset.neutral != "auto":
            return self.reset.neutral
        return "follow" if self.bench.kind == "lab" or self.testbed.drifts() else "fixed"

    def window_steps(self) -> tuple[list[float], list[float]]:
        """The safety window as two per-axis lists (low, high)."""
        n = self.n_axes
        lo, hi = self.safety.window_min_steps, self.safety.window_max_steps
        return (lo if isinstance(lo, list) else [lo] * n, hi if isinstance(hi, list) else [hi] * n)

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        _check_consistency(self)
        return self


def _check_consistency(cfg: Config) -> None:
    """The checks that span sections; each raises ValueError naming the keys, the values and what is expected."""
    for check in (
        _check_learner,
        _check_one_value_per_axis,
        _check_testbed,
        _check_thresholds_and_goals,
        _check_lab_section,
        _check_safety_window,
        _check_moves_fit_the_guard,
    ):
        check(cfg)


def _check_learner(cfg: Config) -> None:
    # Which algorithms can learn asynchronously or from prior data is the registry's to say (check_settings).
    tr = cfg.train
    if tr.learner == "async":
        if tr.updates_per_step is not None:
            raise ValueError(
                f"train.updates_per_step={tr.updates_per_step} is for train.learner='sync'; the asynchronous learner "
                "takes train.min_updates_per_step and train.max_updates_per_step"
            )
        if tr.min_updates_per_step > tr.max_updates_per_step:
            raise ValueError(
                f"train.min_updates_per_step={tr.min_updates_per_step} exceeds train.max_updates_per_step="
                f"{tr.max_updates_per_step}"
            )


def _check_one_value_per_axis(cfg: Config) -> None:
    tb, rs, sf = cfg.testbed, cfg.reset, cfg.safety
    n = cfg.n_axes
    per_axis: dict[str, Sequence[Any] | None] = {
        "testbed.centre_steps": tb.centre_steps,
        "testbed.width_steps": tb.width_steps,
        "testbed.optimum_offset_steps": tb.optimum_offset_steps,
        "testbed.drift_steps_per_s": tb.drift_steps_per_s,
        "testbed.drift_random_walk_steps": tb.drift_random_walk_steps,
        "testbed.dead_zone_files": tb.dead_zone_files,
        "testbed.precision": tb.precision,
        "reset.neutral_steps": rs.neutral_steps,
        "aligner.width_steps": cfg.aligner.width_steps,
        "aligner.play_steps": cfg.aligner.play_steps,
    }
    for key in ("window_min_steps", "window_max_steps"):
        value = getattr(sf, key)
        if isinstance(value, list):
            per_axis[f"safety.{key}"] = value
    if isinstance(tb.step_loss_fraction, list):
        per_axis["testbed.step_loss_fraction"] = tb.step_loss_fraction
    for key, value in per_axis.items():
        if value is not None and len(value) != n:
            raise ValueError(f"{key} has {len(value)} entries, expected {n} (one per axis of testbed.axis_names)")
    if len(set(tb.axis_names)) != n:
        raise ValueError(f"testbed.axis_names={tb.axis_names}: axis names must be unique")


def _check_testbed(cfg: Config) -> None:
    tb = cfg.testbed
    if any(w <= 0 for w in tb.width_steps):
        raise ValueError(f"testbed.width_steps={tb.width_steps}: every width must be > 0 steps")
    for f in tb.step_loss_fractions(cfg.n_axes):
        if not (math.isfinite(f) and 0 <= f <= 0.5):
            raise ValueError(
                f"testbed.step_loss_fraction={tb.step_loss_fraction}: expected fractions in [0, 0.5] (0.02 loses 2 % "
                "of a move's steps on average)"
            )
    if tb.model == "beam":
        if cfg.n_axes != 4:
            raise ValueError(
                f"testbed.model='beam' steers one beam with two mirrors: it needs 4 axes (m1x, m1y, m2x, m2y), not "
                f"{cfg.n_axes}"
            )
        if tb.precision is not None:
            raise ValueError(
                "testbed.model='beam' computes the coupling from the optics: leave testbed.precision unset"
            )
        if tb.randomize is not None and tb.randomize.rho is not None:
            raise ValueError(
                "testbed.randomize.rho draws the coupling of testbed.model='gaussian'; the beam model's follows from "
                "its optics (randomise the widths, the amplitude, the noise or the offset instead)"
            )
    elif tb.beam is not None:
        raise ValueError("testbed.beam describes the optics of testbed.model='beam': set that too, or leave it out")
    elif tb.randomize is not None and (drawn := tb.randomize.optics_drawn()):
        raise ValueError(
            f"testbed.randomize.{', .'.join(drawn)} draw{'s' if len(drawn) == 1 else ''} the optics of "
            "testbed.model='beam'; the Gaussian model has none"
        )
    rnd = tb.randomize
    if rnd is not None:
        if rnd.rho is not None and cfg.n_axes != 4:
            raise ValueError(
                f"testbed.randomize.rho couples two mirrors' x and y axes: it needs 4 axes, not {cfg.n_axes}"
            )
        if rnd.rho is not None and tb.precision is not None:
            raise ValueError("testbed.randomize.rho draws the coupling: leave testbed.precision unset")
        if rnd.amplitude is not None and rnd.amplitude[0] <= cfg.env.p_goal:
            raise ValueError(
                f"testbed.randomize.amplitude={rnd.amplitude} reaches down to or below env.p_goal={cfg.env.p_goal}: "
                "some episodes could never reach the goal"
            )
        if rnd.backlash_share is not None and (
            tb.noise_factor == 0 or tb.actuator_model not in ("dead_zone", "backlash")
        ):
            raise ValueError(
                "testbed.randomize.backlash_share draws dead zones or backlash play of size testbed.noise_factor: it "
                f"needs noise_factor > 0 and actuator_model 'dead_zone' or 'backlash' (not {tb.actuator_model!r}, "
                f"noise_factor {tb.noise_factor})"
            )
        if rnd.noise_factor is not None and tb.noise_factor == 0:
            raise ValueError(
                "testbed.randomize.noise_factor needs testbed.noise_factor > 0 (the actuator model whose noise it "
                "draws); set testbed.noise_factor to the range's high end"
            )
    _check_step_sizes(tb, cfg.n_axes)
    if any(not (math.isfinite(v) and v >= 0) for v in tb.drift_random_walk_steps or []):
        raise ValueError(
            f"testbed.drift_random_walk_steps={tb.drift_random_walk_steps}: expected one σ ≥ 0 per axis (steps per √s)"
        )
    if tb.precision is not None:
        from fibercouple.optics.coupling import validate_precision

        try:
            validate_precision(tb.precision, cfg.n_axes)
        except ValueError as err:
            raise ValueError(f"testbed.precision: {err}") from None
    if tb.noise_factor > 0 and tb.dead_zone_files is None and cfg.n_axes != len(paper_data.AXIS_NAMES):
        raise ValueError(
            f"testbed.noise_factor={tb.noise_factor} on {cfg.n_axes} axes needs testbed.dead_zone_files "
            "(the paper's dead-zone figures cover its 4 axes)"
        )
    for path in tb.dead_zone_files or []:
        if not Path(path).is_file():
            raise ValueError(f"testbed.dead_zone_files: {path} does not exist")


def _check_thresholds_and_goals(cfg: Config) -> None:
    env, rs, tb = cfg.env, cfg.reset, cfg.testbed
    if not env.p_fail < env.p_min < env.p_goal:
        raise ValueError(
            f"env.p_fail={env.p_fail}, env.p_min={env.p_min}, env.p_goal={env.p_goal}: expected p_fail < p_min < p_goal"
        )
    lowest_goal = env.p_min + rs.target_margin
    goals = {"env.p_goal": env.p_goal}
    if cfg.goal.schedule != "constant":
        if cfg.goal.start is None:
            raise ValueError(f"goal.schedule={cfg.goal.schedule!r} needs goal.start (the goal at step 0)")
        if cfg.goal.start > env.p_goal:
            raise ValueError(f"goal.start={cfg.goal.start} exceeds the final goal env.p_goal={env.p_goal}")
        goals["goal.start"] = cfg.goal.start
    for key, goal in goals.items():
        if goal <= lowest_goal:
            raise ValueError(
                f"{key}={goal} must exceed env.p_min + reset.target_margin = {lowest_goal:g}: the reset draws its "
                "start power between these two"
            )
    if cfg.bench.kind == "virtual" and env.p_goal >= tb.amplitude:
        raise ValueError(
            f"env.p_goal={env.p_goal} is not below the testbed's peak efficiency testbed.amplitude={tb.amplitude}: "
            "the goal could never be reached"
        )


def _check_lab_section(cfg: Config) -> None:
    if cfg.bench.kind == "lab":
        lab = cfg.lab
        names = [a.name for a in lab.actuators]
        if names != list(cfg.testbed.axis_names):
            raise ValueError(
                f"lab.actuators are named {names}, expected {list(cfg.testbed.axis_names)} (testbed.axis_names, in "
                "order): bench.kind='lab' needs one [[lab.actuators]] entry per axis"
            )
        if lab.fiber_meter is None or lab.reference_meter is None:
            raise ValueError("bench.kind='lab' needs [lab.fiber_meter] and [lab.reference_meter]")
    if cfg.reset.method in ("random_box", "authors") and cfg.bench.kind != "virtual":
        raise ValueError(
            f"reset.method={cfg.reset.method!r} needs bench.kind='virtual' (got {cfg.bench.kind!r}): open-loop "
            "actuators cannot reach random absolute positions reliably"
        )


def _check_safety_window(cfg: Config) -> None:
    lo, hi = cfg.window_steps()
    neutral = cfg.reset.neutral_steps
    for i, name in enumerate(cfg.testbed.axis_names):
        if lo[i] >= hi[i]:
            raise ValueError(f"safety window for axis {name}: window_min_steps={lo[i]} must be < {hi[i]}")
        if not lo[i] <= neutral[i] <= hi[i]:
            raise ValueError(
                f"reset.neutral_steps[{i}]={neutral[i]} (axis {name}) is outside the safety window [{lo[i]}, {hi[i]}]"
            )


def _check_moves_fit_the_guard(cfg: Config) -> None:
    env, rs, sf = cfg.env, cfg.reset, cfg.safety
    if env.max_action_steps > sf.max_agent_step_steps:
        raise ValueError(
            f"env.max_action_steps={env.max_action_steps} exceeds safety.max_agent_step_steps="
            f"{sf.max_agent_step_steps}: raise the safety limit first if the mounts can take larger moves"
        )
    reset_moves = {
        "env.max_action_steps (reversing the last action)": env.max_action_steps,
        "reset.random_step_steps": rs.random_step_steps,
        "reset.neutral_search_step_steps": rs.neutral_search_step_steps,
        "reset.final_random_step_steps": rs.final_random_step_steps,
        "reset.hill_step_steps × reset.hill_step_scale_max": int(rs.hill_step_steps * rs.hill_step_scale_max) + 1,
    }
    for key, steps in reset_moves.items():
        if steps > sf.max_reset_step_steps:
            raise ValueError(
                f"{key}={steps} exceeds safety.max_reset_step_steps={sf.max_reset_step_steps}: "
                "every reset move must fit the guard's limit"
            )


# --------------------------------------------------------------------------------------------------------------
# Loading, overrides and saving


def _format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            allowed = _allowed_keys(e["loc"][:-1])
            lines.append(f"{loc}: unknown key (allowed here: {', '.join(allowed)})")
        elif loc and e["type"] == "value_error" and isinstance(e.get("input"), dict):
            lines.append(msg)  # a check of a whole section: its message names the key and the value
        elif loc:
            lines.append(f"{loc}={e.get('input')!r}: {msg}")
        else:
            lines.append(msg)
    return "invalid configuration:\n  " + "\n  ".join(lines)


def _allowed_keys(loc: Sequence[Any]) -> list[str]:
    model: type[BaseModel] = Config
    for part in loc:
        field = model.model_fields.get(str(part))
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return []
        model = field.annotation
    return sorted(model.model_fields)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"env.p_goal=0.9"`` → (``["env", "p_goal"]``, 0.9). The value is read as TOML, else kept as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r}: expected section.key=value, for example env.p_goal=0.9")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """A copy of the nested dict ``data`` with ``section.key=value`` overrides applied."""
    result: dict[str, Any] = _deep_copy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {text!r}: {part} is a value, not a section")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def config_from_dict(data: Mapping[str, Any], overrides: Iterable[str] = ()) -> Config:
    """Validate a nested dict (as read from TOML) with overrides; raises :class:`ConfigError`."""
    merged = apply_overrides(data, overrides)
    try:
        return Config.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(err)) from None


def load_config(
    path: str | Path | None = None, overrides: Iterable[str] = (), base: Mapping[str, Any] | None = None
) -> Config:
    """Load a TOML config (or the defaults when ``path`` is None) and apply overrides.

    :param base: sections' values under the file's (e.g. a fine-tune's agent, from the run it starts from): the
        file's keys win over them, the overrides over both.
    """
    data = read_config_file(path)
    for section, values in (base or {}).items():
        data[section] = {**values, **data.get(section, {})}
    return config_from_dict(data, overrides)


def read_config_file(path: str | Path | None) -> dict[str, Any]:
    """The TOML file's contents as data (empty for None), refused with a sentence if it is not one."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if path.is_dir():
            hint = " (a run folder? its config is config.toml inside)" if (path / "config.toml").is_file() else ""
            raise ConfigError(f"--config {path} is a folder, not a TOML file{hint}")
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
        except UnicodeDecodeError as err:
            line = path.read_bytes()[: err.start].count(b"\n") + 1
            raise ConfigError(
                f"config file {path} is not UTF-8 text: byte 0x{err.object[err.start]:02x} on line {line} (TOML files "
                "are UTF-8; save it as UTF-8)"
            ) from None
        except OSError as err:
            raise ConfigError(f"config file {path} cannot be read ({err.strerror or err})") from None
    return data


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain TOML-compatible data (unset optional values are left out)."""
    return cfg.model_dump(mode="json", exclude_none=True)


def dump_config(cfg: Config, show_unset: bool = False) -> str:
    """The configuration as TOML text.

    :param show_unset: also list the keys whose value is none (TOML has no null) as comments under their section,
        with what they do, so that every key can be found (``fibercouple config show``).
    """
    text = tomli_w.dumps(config_to_dict(cfg))
    if not show_unset:
        return text
    lines = text.splitlines()
    for name in type(cfg).model_fields:
        section = getattr(cfg, name)
        if not isinstance(section, BaseModel):
            continue
        unset = [
            f"# {key} = none" + (f": {info.description.rstrip('.')}" if info.description else "")
            for key, info in type(section).model_fields.items()
            if getattr(section, key) is None
        ]
        header = f"[{name}]"
        if unset and header in lines:
            at = lines.index(header) + 1
            lines[at:at] = unset
    return "\n".join(lines) + "\n"


def save_config(cfg: Config, path: str | Path) -> Path:
    """Write the resolved config as TOML; reading it back gives an equal config."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(dump_config(cfg))
    tmp.replace(path)
    return path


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
