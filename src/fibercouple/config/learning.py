"""The learning algorithm, its networks and hyperparameters, and the training around it."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field, model_validator

if TYPE_CHECKING:
    pass
from fibercouple.config.base import _Section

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
