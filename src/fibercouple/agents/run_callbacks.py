"""The callbacks of a training run, built with everything they need, and their state in a checkpoint."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from fibercouple.agents.actor_updates import ActorSettings, ActorUpdates
from fibercouple.agents.callbacks import (
    CheckpointCallback,
    EpisodeLogCallback,
    EvaluationCallback,
    GoalScheduleCallback,
    LearnerStatsCallback,
    ProgressCallback,
    StopRequest,
    StopRequestCallback,
)
from fibercouple.agents.checkpoint import (
    RunCheckpointer,
)
from fibercouple.agents.kind import is_residual
from fibercouple.agents.registry import (
    AlgorithmSpec,
)
from fibercouple.agents.residual import (
    policy_in_training,
)
from fibercouple.agents.runlog import RunLog
from fibercouple.agents.start import StartProgress
from fibercouple.agents.training_envs import TrainingEnvs
from fibercouple.agents.watch import WatchCallback
from fibercouple.config import Config
from fibercouple.env.goals import make_goal_schedule
from fibercouple.store.run_dir import RunDir


class RunCallbacks:
    """The callbacks of a run, by job, built with everything they need; :attr:`all` is what ``learn`` gets."""

    def __init__(
        self,
        cfg: Config,
        spec: AlgorithmSpec,
        model: BaseAlgorithm,
        envs: TrainingEnvs,
        run: RunDir,
        log: RunLog,
        stop: StopRequest,
    ) -> None:
        tr = cfg.train
        self.run = run
        self.start = StartProgress()
        #: the model's update count at which the actor starts learning, and its weights at the run's start (set when
        #: the start is complete: :meth:`guide_actor`).
        self.actor_from_update: int | None = None
        self.actor_anchor: dict[str, Any] | None = None
        self.actor_updates: ActorUpdates | None = None
        #: the run started from another run's weights (``--init-from``): a fine-tune.
        self.fine_tune = False
        self.episodes = EpisodeLogCallback(
            log.steplog, envs.unwrapped.max_return, tuple(envs.unwrapped.guard.axis_names), tr.log_steps
        )
        self.goals = GoalScheduleCallback(make_goal_schedule(cfg), log, tr.replay_on_goal_change == "clear")
        self.evaluation = (
            None
            if envs.eval is None
            else EvaluationCallback(
                envs.eval,
                self.goals,
                log,
                tr.eval_every_steps,
                tr.eval_episodes,
                tr.eval_goal,
                lambda model: policy_in_training(model, envs.train_single),
            )
        )
        self.checkpointer = RunCheckpointer(
            run.checkpoints_dir,
            model,
            envs.train,
            envs.eval,
            tr.keep_checkpoints,
            self.state_dict,
            lambda step, name: log.event("checkpoint", name, step, show=False),
        )
        self.watch = None
        if is_residual(cfg) and tr.watch_every_episodes and isinstance(model, OffPolicyAlgorithm):
            self.watch = WatchCallback(
                model,
                tr.watch_every_episodes,
                tr.watch_window,
                (cfg.agent.residual_defer, cfg.agent.residual_defer_margin),
                log.event,
                lambda status: setattr(log.reporter, "watch_status", status),
            )
        jobs = [
            self.episodes,
            *([] if self.watch is None else [self.watch]),
            self.goals,
            LearnerStatsCallback(log.reporter),
            ProgressCallback(log.reporter, self.episodes, self.goals),
            CheckpointCallback(self.checkpointer, tr.checkpoint_every_steps, snapshot=spec.off_policy),
            StopRequestCallback(stop, self.checkpointer, spec.off_policy),
        ]
        self.log_interval = spec.log_interval
        self.all = CallbackList(jobs + ([] if self.evaluation is None else [self.evaluation]))

    def started(self) -> None:
        """The start is complete: the agent's episodes are numbered after its, and a clear keeps the demonstrations."""
        self.episodes.episode = self.start.episodes
        self.goals.keep_first = self.start.keep_first

    def guide_actor(self, cfg: Config, model: BaseAlgorithm) -> None:
        """The actor's updates from here as ``train.actor_*`` say (:mod:`~fibercouple.agents.actor_updates`).

        The update count it waits for and its starting weights are taken when the start is complete, and kept in
        every checkpoint from then on, so that a resumed run goes on with the same ones.
        """
        settings = ActorSettings.of(cfg, self.fine_tune)
        if settings.plain:
            return
        if self.actor_from_update is None:
            self.actor_from_update = int(getattr(model, "_n_updates", 0)) + settings.warmup_updates
        self.actor_updates = ActorUpdates(model, settings, self.actor_from_update, self.actor_anchor)
        self.actor_anchor = self.actor_updates.anchor_weights

    def state_dict(self) -> dict[str, Any]:
        """Every callback's state, for a checkpoint."""
        return {
            "episodes": self.episodes.state_dict(),
            "goals": self.goals.state_dict(),
            "evaluation": None if self.evaluation is None else self.evaluation.state_dict(),
            "start": self.start.state_dict(),
            "actor_from_update": self.actor_from_update,
            "actor_anchor": self.actor_anchor,
            "fine_tune": self.fine_tune,
            "watch": None if self.watch is None else self.watch.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's :meth:`state_dict`."""
        if "control" in state:  # checkpoints of version 0.1.0 kept the goal and evaluation state together
            state = {"episodes": state["episodes"], "goals": state["control"], "evaluation": state["control"]}
        self.episodes.load_state_dict(state["episodes"])
        self.goals.load_state_dict(state["goals"])
        self.start = StartProgress.from_state(state.get("start"))
        self.actor_from_update = state.get("actor_from_update")
        self.actor_anchor = state.get("actor_anchor")
        self.fine_tune = bool(state.get("fine_tune", False))
        if self.evaluation is not None and state["evaluation"] is not None:
            self.evaluation.load_state_dict(state["evaluation"])
        if self.watch is not None and state.get("watch") is not None:
            self.watch.load_state_dict(state["watch"])
