"""The full-quadratic aligner: the separable one's fit within each episode, and H identified across the last ones."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.aligners.model import H_LEARNED_SD_FLOOR, H_PRIOR_READINGS, SeparableAligner
from fibercouple.aligners.quadratic_fit import (
    LOG_NOISE,
    check_array,
    from_vech,
    nearest_positive_definite,
    robust_fit,
    vech,
    vech_design,
)
from fibercouple.config import Config


class QuadraticAligner(SeparableAligner):
    """The full quadratic: H (coupled axes) fitted within each episode and identified across the last episodes."""

    name = "quadratic"
    fits_curvature = True

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        """See :class:`~fibercouple.aligners.base.Aligner`."""
        super().__init__(cfg, rng)
        self.memory: list[list[tuple[NDArray[np.float64], float, float]]] = []  # earlier episodes' points

    def end_episode(self) -> None:
        """Remember the episode's moves, identify H from all remembered ones, keep the optimum as the prior."""
        self.memory.append(self.points)
        self.memory = self.memory[-self.cfg.aligner.memory_episodes :]
        self.identify()
        super().end_episode()

    def identify(self) -> None:
        """H from the remembered episodes: one (c, g) per episode, H shared; Huber IRLS; its uncertainty kept."""
        # Settled readings only: their positions are the counters, while an in-motion sample's position is a guess
        # that the dead zone biases, and a biased position biases the curvature.
        episodes = [[p for p in e if p[2] >= 1.0] for e in self.memory]
        episodes = [e for e in episodes if len(e) >= 3]
        if not episodes:
            return
        n = self.n_axes
        n_h = n * (n + 1) // 2
        rows, targets, base_w = [], [], []
        n_params = n_h + (n + 1) * len(episodes)
        for e, points in enumerate(episodes):
            z = np.array([p[0] for p in points]).reshape(-1, n)
            block = np.zeros((len(points), n_params))
            block[:, :n_h] = vech_design(z)
            start = n_h + (n + 1) * e
            block[:, start] = 1.0
            block[:, start + 1 : start + 1 + n] = z
            rows.append(block)
            targets.append(np.array([p[1] for p in points]))
            base_w.append(np.array([p[2] for p in points]))
        design, y, w0 = np.vstack(rows), np.concatenate(targets), np.concatenate(base_w)
        # Prior: H near its current value (the calibrated diagonal at first), weakly; the data overrule it.
        prior_mean = np.zeros(n_params)
        prior_mean[:n_h] = vech(self.h)
        prior_precision = np.diag(np.full(n_params, 1e-8))
        prior_precision[:n_h, :n_h] = np.eye(n_h) * H_PRIOR_READINGS / LOG_NOISE**2 + self.plane_tie
        theta, normal = robust_fit(design, y, w0, prior_mean, prior_precision, self.cfg.aligner.robust_delta)
        self.h = nearest_positive_definite(from_vech(theta[:n_h], n))
        variance = np.diag(np.linalg.inv(normal))[:n_h]
        self.h_var = np.clip(variance, H_LEARNED_SD_FLOOR**2, self.unknown_h_var)

    def learned_state(self) -> dict[str, Any]:
        """The separable state plus the remembered episodes."""
        return {**super().learned_state(), "memory": [[(z.copy(), y, w) for z, y, w in e] for e in self.memory]}

    def check_state(self) -> None:
        """See :meth:`SeparableAligner.check_state`; the remembered episodes' points too."""
        super().check_state()
        for episode in self.memory:
            for z, y, _ in episode:
                check_array("a remembered point", z, (self.n_axes,))
                if not np.isfinite(y):
                    raise ValueError(f"a remembered point's log-power {y!r}: expected a finite number")

    def load_learned_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`learned_state`."""
        super().load_learned_state(state)
        self.memory = [
            [(np.asarray(z, dtype=np.float64), float(y), float(w)) for z, y, w in e] for e in state["memory"]
        ]
