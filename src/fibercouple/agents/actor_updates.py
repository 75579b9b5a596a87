"""How the actor learns from the critics: held back at first, then slower than them, and held near its start.

Stable-Baselines3 updates actor and critics together, at one learning rate, from the first update. For an agent
that starts from something good — a residual agent, whose zero action is its aligner's move, or a fine-tune of a
pre-trained agent — that throws away what it had: with critics that have seen a few transitions, Adam moves every
weight of the actor by about the learning rate per update whatever the gradient's size, and a few dozen updates of a
zero-initialised last layer are enough to saturate its output. Three settings, each a habit of the fine-tuning
literature (critic warm-up before the actor moves; a lower actor learning rate; a pull toward the starting
weights, L2-SP, Li et al. 2018, as TD3+BC and Cal-QL keep a policy near its data's):

* ``train.actor_warmup_updates``: the actor's optimiser steps are skipped for that many updates from the run's
  start (the critics learn alone);
* ``train.actor_lr_factor``: then the actor's learning rate is the model's times this factor;
* ``train.actor_anchor``: after each actor update its weights move back toward the run's starting weights by this
  fraction of the way (θ ← θ − α (θ − θ₀)).

They act on the actor's optimiser only (:class:`ActorUpdates` wraps its ``step``), so every algorithm with an actor
of its own (SAC, TQC, CrossQ, TD3, DDPG) takes them unchanged, in the synchronous and the asynchronous learner.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm

from fibercouple.agents.kind import agent_kind
from fibercouple.config import Config

#: ``train.actor_anchor`` of a fine-tune (benchmarks/lab_steps.py, 3 seeds on each of three tables, 1000 steps): on
#: the shipped agent every deployment test stayed within 3 points of the start (within 2 with 0, ending the harsh
#: table at 96 % against 98 %); on an agent trained on a new table every episode it ended the harsh table at 100 %
#: against 98 %, and where that agent's aligner state came along, 0 let one seed fall from 93 % to 83 % on the
#: coupled table. No setting wins everywhere; the anchor is the safer one.
FINE_TUNE_ANCHOR = 0.01


@dataclass(frozen=True)
class ActorSettings:
    """The resolved ``train.actor_*`` settings (see the module docstring)."""

    warmup_updates: int
    lr_factor: float
    anchor: float

    @classmethod
    def of(cls, cfg: Config, fine_tune: bool = False) -> ActorSettings:
        """The settings of ``cfg``; where unset, the defaults of a residual agent or a fine-tune, else SB3's own.

        :param fine_tune: the run starts from another run's weights (``--init-from``).
        """
        tr = cfg.train
        careful = agent_kind(cfg).careful or fine_tune
        return cls(
            warmup_updates=tr.actor_warmup_updates if tr.actor_warmup_updates is not None else (200 if careful else 0),
            lr_factor=tr.actor_lr_factor if tr.actor_lr_factor is not None else (0.1 if careful else 1.0),
            anchor=tr.actor_anchor if tr.actor_anchor is not None else (FINE_TUNE_ANCHOR if fine_tune else 0.0),
        )

    @property
    def plain(self) -> bool:
        """Nothing to change: SB3's own updates."""
        return self.warmup_updates == 0 and self.lr_factor == 1.0 and self.anchor == 0.0


class ActorUpdates:
    """The actor's optimiser steps of ``model``, held back, slowed and anchored (see the module docstring).

    :param model: the algorithm (its ``actor.optimizer`` is wrapped).
    :param settings: what to do.
    :param from_update: the model's update count at which the actor may learn (its own counter, saved with it).
    :param anchor_weights: θ₀, the actor's weights at the run's start (by parameter name).
    """

    def __init__(
        self,
        model: BaseAlgorithm,
        settings: ActorSettings,
        from_update: int,
        anchor_weights: dict[str, torch.Tensor] | None = None,
    ) -> None:
        """See the class docstring."""
        self.model, self.settings, self.from_update = model, settings, int(from_update)
        actor = getattr(model, "actor", None)
        optimizer = getattr(actor, "optimizer", None)
        if actor is None or optimizer is None:
            raise TypeError(f"{type(model).__name__} has no actor optimiser of its own")
        self._named = dict(actor.named_parameters())
        self.anchor_weights = anchor_weights if anchor_weights is not None else self.current_weights()
        step = optimizer.step

        def actor_step(*args: Any, **kwargs: Any) -> Any:
            if self.held:
                return None
            if self.settings.lr_factor != 1.0:  # SB3 set the model's rate before this update: scale it
                rate = float(model.lr_schedule(model._current_progress_remaining)) * self.settings.lr_factor
                for group in optimizer.param_groups:
                    group["lr"] = rate
            result = step(*args, **kwargs)
            if self.settings.anchor > 0:
                self._pull_back()
            return result

        optimizer.step = actor_step

    @property
    def held(self) -> bool:
        """The actor does not learn yet."""
        return int(getattr(self.model, "_n_updates", 0)) < self.from_update

    def current_weights(self) -> dict[str, torch.Tensor]:
        """A copy of the actor's weights now."""
        return {name: p.detach().clone() for name, p in self._named.items()}

    def _pull_back(self) -> None:
        with torch.no_grad():
            for name, p in self._named.items():
                anchor = self.anchor_weights.get(name)
                if anchor is not None:
                    p.sub_(self.settings.anchor * (p - anchor.to(p.device)))
