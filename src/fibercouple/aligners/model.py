"""Model-based aligners: log P is a quadratic in the mirror tilts, fitted from the moves themselves.

For Gaussian modes the coupling efficiency is a Gaussian in the beam's offset and tilt at the fiber, both linear in
small mirror tilts, so in coordinates z = (x − x_ref)/σ (σ the calibrated width of each axis)

    log P = a − ½ (z − z*)ᵀ H (z − z*),

with H symmetric positive definite: the identity for separate axes, strongly coupled when two mirrors steer one
beam. Given H, every reading is one linear equation in (c, g = H z*):

    log P + ½ zᵀ H z = c + gᵀ z,

solved by weighted least squares over the episode's settled readings (weight 1) and in-motion samples (weight
``aligner.in_motion_weight``, at positions interpolated along the move), with a Huber loss against meter noise and
lost steps, and a prior on z* from the previous episode (the table's optimum moves little between episodes:
``aligner.drift_sigma``). The aligner commands the estimated optimum, clipped to a_max; where the estimate is still
uncertain along an axis it probes that axis with a full step instead.

* :class:`SeparableAligner` keeps H = I, the calibrated diagonal.
* :class:`QuadraticAligner` identifies H from all the moves of the last ``aligner.memory_episodes`` episodes: with one
  (c, g) per episode and H shared, log P = c_e + g_eᵀ z − ½ zᵀ H z is linear in every unknown. It starts from the
  calibrated diagonal (a prior that the data overrule) and projects H onto the positive-definite matrices.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.aligners.base import DARK, Aligner, MoveSeen
from fibercouple.config import Config

#: The log-power noise a fit assumes at least (relative meter noise and model error).
LOG_NOISE = 0.02
#: An axis whose optimum is known worse than this (in σ) is probed rather than trusted.
PROBE_ABOVE_SIGMA = 0.35
#: How many readings' worth of weight the prior on H (the calibrated diagonal at first) carries.
H_PRIOR_READINGS = 1.0
#: Closer than this (in σ) to the estimated optimum counts as there.
AT_OPTIMUM_SIGMA = 0.05
#: Bounds of H's eigenvalues (σ⁻² units): a fit outside them is a poorly identified one.
H_EIGEN_RANGE = (0.05, 20.0)


def _huber_weights(residuals: NDArray[np.float64], delta: float) -> NDArray[np.float64]:
    scale = np.abs(residuals) / delta
    return np.where(scale <= 1.0, 1.0, 1.0 / np.maximum(scale, 1e-12))


def _robust_fit(
    design: NDArray[np.float64],
    y: NDArray[np.float64],
    weights: NDArray[np.float64],
    prior_mean: NDArray[np.float64],
    prior_precision: NDArray[np.float64],
    delta: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted least squares with a Gaussian prior and a Huber loss (iteratively reweighted, four passes).

    :returns: the parameters and the normal matrix of the last pass (its inverse is their covariance).
    """
    current = weights.copy()
    for _ in range(4):
        normal = design.T @ (design * (current / LOG_NOISE**2)[:, None]) + prior_precision
        rhs = design.T @ (current * y / LOG_NOISE**2) + prior_precision @ prior_mean
        theta = np.asarray(np.linalg.solve(normal, rhs), dtype=np.float64)
        current = weights * _huber_weights(y - design @ theta, delta)
    return theta, normal


def _vech_design(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Columns of −½ zᵀ H z in the free entries of H (diagonal, then the upper triangle, each once)."""
    n = z.shape[1]
    columns = [-0.5 * z[:, i] ** 2 for i in range(n)]
    columns += [-z[:, i] * z[:, j] for i in range(n) for j in range(i + 1, n)]
    return np.stack(columns, axis=1)


def _from_vech(values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    h = np.diag(values[:n]).astype(np.float64)
    k = n
    for i in range(n):
        for j in range(i + 1, n):
            h[i, j] = h[j, i] = values[k]
            k += 1
    return h


def nearest_positive_definite(h: NDArray[np.float64]) -> NDArray[np.float64]:
    """``h`` symmetrised, with its eigenvalues clipped to :data:`H_EIGEN_RANGE`."""
    values, vectors = np.linalg.eigh(0.5 * (h + h.T))
    values = np.clip(values, *H_EIGEN_RANGE)
    return (vectors * values) @ vectors.T


class SeparableAligner(Aligner):
    """Per axis, log P is a parabola of the calibrated width; the optimum is fitted from the last moves."""

    name = "separable"

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        """See :class:`~fibercouple.aligners.base.Aligner`."""
        super().__init__(cfg, rng)
        self.h = np.eye(self.n_axes)
        self.reference: NDArray[np.float64] | None = None  # counters that z is measured from (steps)
        self.optimum_prior: NDArray[np.float64] | None = None  # z* of the previous episode
        self.points: list[tuple[NDArray[np.float64], float, float]] = []  # this episode: (z, log P, weight)
        self.optimum = np.zeros(self.n_axes)
        self.optimum_sd = np.full(self.n_axes, np.inf)
        self.optimum_cov = np.eye(self.n_axes)
        self.probes = 0

    # -- coordinates -------------------------------------------------------------------------------------------
    def to_z(self, counters: NDArray[np.float64]) -> NDArray[np.float64]:
        """Counters (steps) in σ units from the reference point."""
        assert self.reference is not None
        return (np.asarray(counters, dtype=np.float64) - self.reference) / self.width_steps

    # -- the episode -------------------------------------------------------------------------------------------
    def start_episode(self) -> None:
        """Keep the last episode's optimum as the prior; start this episode's data from the reset's reading."""
        if self.reference is None:
            self.reference = self.counters.copy()
        if self.points:
            self.end_episode()
        self.points = []
        self.probes = 0
        self._add(self.to_z(self.counters), self.power, 1.0)
        self._fit()

    def end_episode(self) -> None:
        """The episode's estimate becomes the next episode's prior."""
        self.optimum_prior = self.optimum.copy()

    def learn(self, move: MoveSeen) -> None:
        """Add the move's readings to the episode's data and refit."""
        self._add_move(move)
        self._fit()

    def _add_move(self, move: MoveSeen) -> None:
        positions = move.sample_positions()
        weight = self.cfg.aligner.in_motion_weight
        if weight > 0:
            for x, p in zip(positions[1:-1], move.in_motion[1:-1], strict=True):
                self._add(self.to_z(x), float(p), weight)
        self._add(self.to_z(move.counters_after), move.settled, 1.0)

    def _add(self, z: NDArray[np.float64], power: float, weight: float) -> None:
        if power > DARK:
            self.points.append((z, float(np.log(power)), weight))

    # -- the fit -----------------------------------------------------------------------------------------------
    def _fit(self) -> None:
        """(c, g) of this episode by robust weighted least squares with the prior on z*; then z* = H⁻¹ g."""
        n = self.n_axes
        z = np.array([p[0] for p in self.points]).reshape(-1, n)
        y = np.array([p[1] for p in self.points]) + 0.5 * np.einsum("ji,ik,jk->j", z, self.h, z)
        base_w = np.array([p[2] for p in self.points])
        design = np.hstack([np.ones((len(y), 1)), z])
        prior_mean = np.zeros(n + 1)
        prior_precision = np.zeros((n + 1, n + 1))
        prior_precision[0, 0] = 1e-8
        if self.optimum_prior is not None:
            s = self.cfg.aligner.drift_sigma
            prior_mean[1:] = self.h @ self.optimum_prior
            prior_precision[1:, 1:] = np.linalg.inv(s**2 * self.h @ self.h.T)
        else:
            prior_precision[1:, 1:] = 1e-6 * np.eye(n)
        theta, a = _robust_fit(design, y, base_w, prior_mean, prior_precision, self.cfg.aligner.robust_delta)
        covariance = np.linalg.inv(a)
        h_inv = np.linalg.inv(self.h)
        self.optimum = h_inv @ theta[1:]
        self.optimum_cov = h_inv @ covariance[1:, 1:] @ h_inv.T
        self.optimum_sd = np.sqrt(np.clip(np.diag(self.optimum_cov), 0.0, None))

    # -- the next move -----------------------------------------------------------------------------------------
    def propose_steps(self) -> NDArray[np.float64]:
        """Towards the estimated optimum; a full step along an axis whose optimum is still uncertain."""
        z_now = self.to_z(self.counters)
        step_z = self.optimum - z_now
        uncertain = np.flatnonzero(self.optimum_sd > PROBE_ABOVE_SIGMA)
        if not uncertain.size and np.linalg.norm(step_z) < AT_OPTIMUM_SIGMA and self.power < self.goal:
            # At the estimated optimum and still below the goal: the estimate is off where the data do not reach.
            # Step along the direction it is least sure of, so that the next readings pin it down.
            values, vectors = np.linalg.eigh(self.optimum_cov)
            self.probes += 1
            sign = 1.0 if self.probes % 2 else -1.0
            step_z = step_z + sign * max(2.0 * float(np.sqrt(max(values[-1], 0.0))), 0.15) * vectors[:, -1]
        steps = self.clip_to_a_max(step_z * self.width_steps)
        if uncertain.size:
            axis = int(uncertain[self.probes % uncertain.size])
            self.probes += 1
            # Alternate the probes' signs by episode and probe so that consecutive probes do not cancel.
            sign = 1.0 if (self.probes + self.episodes) % 2 else -1.0
            steps[axis] = sign * self.a_max
        return steps

    # -- state -------------------------------------------------------------------------------------------------
    def learned_state(self) -> dict[str, Any]:
        """The reference point, the optimum and its prior, this episode's data, and H."""
        return {
            "h": self.h.copy(),
            "reference": None if self.reference is None else self.reference.copy(),
            "optimum_prior": None if self.optimum_prior is None else self.optimum_prior.copy(),
            "optimum": self.optimum.copy(),
            "optimum_sd": self.optimum_sd.copy(),
            "optimum_cov": self.optimum_cov.copy(),
            "points": [(z.copy(), y, w) for z, y, w in self.points],
            "probes": self.probes,
        }

    def load_learned_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`learned_state`."""
        self.h = np.asarray(state["h"], dtype=np.float64)
        self.reference = None if state["reference"] is None else np.asarray(state["reference"], dtype=np.float64)
        prior = state["optimum_prior"]
        self.optimum_prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        self.optimum = np.asarray(state["optimum"], dtype=np.float64)
        self.optimum_sd = np.asarray(state["optimum_sd"], dtype=np.float64)
        self.optimum_cov = np.asarray(state["optimum_cov"], dtype=np.float64)
        self.points = [(np.asarray(z, dtype=np.float64), float(y), float(w)) for z, y, w in state["points"]]
        self.probes = int(state["probes"])


class QuadraticAligner(SeparableAligner):
    """The full quadratic: H (coupled axes) identified online from every move of the last episodes."""

    name = "quadratic"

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
        """H from the remembered episodes (and this one): one (c, g) per episode, H shared; Huber IRLS."""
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
            block[:, :n_h] = _vech_design(z)
            start = n_h + (n + 1) * e
            block[:, start] = 1.0
            block[:, start + 1 : start + 1 + n] = z
            rows.append(block)
            targets.append(np.array([p[1] for p in points]))
            base_w.append(np.array([p[2] for p in points]))
        design, y, w0 = np.vstack(rows), np.concatenate(targets), np.concatenate(base_w)
        # Prior: H near its current value (the calibrated diagonal at first), weakly; the data overrule it.
        prior_mean = np.zeros(n_params)
        current = self.h
        prior_mean[:n_h] = np.concatenate([np.diag(current), current[np.triu_indices(n, 1)]])
        prior_precision = np.full(n_params, 1e-8)
        prior_precision[:n_h] = H_PRIOR_READINGS / LOG_NOISE**2
        theta, _ = _robust_fit(design, y, w0, prior_mean, np.diag(prior_precision), self.cfg.aligner.robust_delta)
        self.h = nearest_positive_definite(_from_vech(theta[:n_h], n))

    def learned_state(self) -> dict[str, Any]:
        """The separable state plus the remembered episodes."""
        return {**super().learned_state(), "memory": [[(z.copy(), y, w) for z, y, w in e] for e in self.memory]}

    def load_learned_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`learned_state`."""
        super().load_learned_state(state)
        self.memory = [
            [(np.asarray(z, dtype=np.float64), float(y), float(w)) for z, y, w in e] for e in state["memory"]
        ]
