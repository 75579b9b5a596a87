"""The whole configuration of a run, and the checks that span its sections."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field, model_validator

from fibercouple.optics import paper_data

if TYPE_CHECKING:
    pass
from fibercouple.config.base import _Section
from fibercouple.config.env import (
    AlignerConfig,
    BenchConfig,
    EnvConfig,
    GoalConfig,
    ResetConfig,
    RewardConfig,
    SafetyConfig,
)
from fibercouple.config.lab import LabConfig
from fibercouple.config.learning import AgentConfig, TrainConfig
from fibercouple.config.testbed import TestbedConfig, _check_step_sizes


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


def _check_cavity(cfg: Config) -> None:
    """``testbed.model = "cavity"``: six axes, the coupling from the optics, nothing drawn per episode (yet)."""
    tb = cfg.testbed
    if tb.model != "cavity":
        raise ValueError("testbed.cavity describes the optics of testbed.model='cavity': set that too, or leave it out")
    if cfg.n_axes != 6:
        raise ValueError(
            "testbed.model='cavity' moves two lenses and two steering mirrors: it needs 6 axes (lens1, lens2, m1x, "
            f"m1y, m2x, m2y in testbed.axis_names), not {cfg.n_axes}"
        )
    if tb.precision is not None or tb.beam is not None:
        raise ValueError(
            "testbed.model='cavity' computes the coupling from the cavity's optics: leave testbed.precision and "
            "testbed.beam unset"
        )
    if tb.randomize is not None:
        raise ValueError(
            "testbed.randomize draws testbeds of the fiber models; testbed.model='cavity' has no draws yet: leave "
            "it out"
        )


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
    if tb.model == "cavity" or tb.cavity is not None:
        _check_cavity(cfg)
    elif tb.model == "beam":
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
    if cfg.env.obs_trace_bins:
        has_trace = cfg.lab.scope is not None if cfg.bench.kind == "lab" else cfg.testbed.model == "cavity"
        if not has_trace:
            where = "a [lab.scope] on the table" if cfg.bench.kind == "lab" else "testbed.model = 'cavity'"
            raise ValueError(
                f"env.obs_trace_bins={cfg.env.obs_trace_bins} observes a cavity's scanned trace, which needs {where}; "
                "set env.obs_trace_bins = 0 for a fiber"
            )
    if cfg.bench.kind == "lab":
        lab = cfg.lab
        names = [a.name for a in lab.actuators]
        if names != list(cfg.testbed.axis_names):
            raise ValueError(
                f"lab.actuators are named {names}, expected {list(cfg.testbed.axis_names)} (testbed.axis_names, in "
                "order): bench.kind='lab' needs one [[lab.actuators]] entry per axis"
            )
        if (lab.fiber_meter is None and lab.scope is None) or lab.reference_meter is None:
            raise ValueError(
                "bench.kind='lab' needs [lab.fiber_meter] (or, for a cavity, [lab.scope]) and [lab.reference_meter]"
            )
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
