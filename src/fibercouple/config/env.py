"""The episode and what moves in it.

The MDP (Table 1), the reward (Table 2), the goal schedule, the reset, the safety guard, the aligners' settings and
which bench runs the env.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

from pydantic import Field, model_validator

from fibercouple.optics import paper_data

if TYPE_CHECKING:
    pass
from fibercouple.config.base import _Section
from fibercouple.config.learning import AlignerName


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
    obs_trace_bins: int = Field(
        0,
        ge=0,
        le=1024,
        description="A cavity's scanned trace in the observation: one free spectral range in this many bins, each the "
        "highest sample of its stretch over the sum of the trace's peaks (HG00's bin reads its share); 0: none. Needs "
        "testbed.model = 'cavity' or [lab.scope].",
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
