"""The curvature of the coupling peak, measured around the optimum: what 1-D scans cannot see.

Near its peak a Gaussian-mode coupling is ``log η = c + gᵀz − ½ zᵀHz`` exactly, in σ units ``z = (x − x₀)/w`` of
the scanned widths ``w``. Probing a few dozen points around ``x₀`` — ±δ along each axis and ±δ/√2 along both
diagonals of each pair — and fitting that quadratic by least squares gives H (the coupling between the axes), the
optimum ``z* = H⁻¹g`` and the peak ``exp(c + ½ gᵀz*)``. In the testbed's terms (efficiency ``A·exp(−½ uᵀΛu)``,
``u = (x − μ)/σ``, Λ with a unit diagonal): ``σᵢ = wᵢ/√Hᵢᵢ`` and ``Λᵢⱼ = Hᵢⱼ/√(HᵢᵢHⱼⱼ)``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fibercouple.errors import FiberCoupleError

#: Draws of the fit's parameters from their covariance, for the spread of Λ and of the correlation.
UNCERTAINTY_DRAWS = 400
#: How far the probes go from the optimum (σ): far enough that the curvature stands above the meter's noise, close
#: enough that the efficiency stays high (e^{−δ²/2} ≈ 0.88 along an axis).
PROBE_RADIUS_SIGMA = 0.5


class CurvatureError(FiberCoupleError):
    """The probes do not describe a peak (the fit is not a maximum): the table moved, or the light is not there."""


def probe_points(n_axes: int, radius_sigma: float = PROBE_RADIUS_SIGMA) -> NDArray[np.float64]:
    """The probes (σ units, relative to the centre): the centre, ±δ on every axis, ±δ/√2 on both diagonals of pairs.

    The centre comes first, in the middle and last, so that a drift during the probes shows in the fit's residuals.
    """
    axes = [s * radius_sigma * np.eye(n_axes)[i] for i in range(n_axes) for s in (1.0, -1.0)]
    pairs = []
    for i, j in itertools.combinations(range(n_axes), 2):
        for si, sj in ((1, 1), (-1, -1), (1, -1), (-1, 1)):
            point = np.zeros(n_axes)
            point[i], point[j] = si * radius_sigma / np.sqrt(2), sj * radius_sigma / np.sqrt(2)
            pairs.append(point)
    centre = [np.zeros(n_axes)]
    half = len(pairs) // 2
    return np.array(centre + axes + pairs[:half] + centre + pairs[half:] + centre)


@dataclass(frozen=True)
class CurvatureFit:
    """log η fitted around a point: the curvature H (σ⁻², in the scanned widths), the optimum and the peak."""

    curvature: NDArray[np.float64]  # H
    optimum_sigma: NDArray[np.float64]  # z*, relative to the probes' centre
    peak: float
    residual_rms: float  # of log η
    #: The standard errors of Λ's entries and of the correlation's, from the fit's covariance (NaN: too few probes).
    precision_sd: NDArray[np.float64] | None = None
    correlation_sd: NDArray[np.float64] | None = None
    #: Directions flatter than the probes resolve, their curvature taken at its standard error (see ``_resolved``).
    unresolved: int = 0

    @property
    def precision(self) -> NDArray[np.float64]:
        """Λ with a unit diagonal: the correlation-like coupling between the axes."""
        d = np.sqrt(np.diag(self.curvature))
        return np.asarray(self.curvature / np.outer(d, d), dtype=np.float64)

    def widths_steps(self, scanned_widths_steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """The widths σ that the curvature gives, in steps (a check of the scans': they should agree)."""
        return np.asarray(scanned_widths_steps / np.sqrt(np.diag(self.curvature)), dtype=np.float64)


def fit_curvature(points_sigma: NDArray[np.float64], efficiencies: NDArray[np.float64]) -> CurvatureFit:
    """Fit ``log η = c + gᵀz − ½ zᵀHz`` to the probes (σ units) and their efficiencies.

    :raises CurvatureError: a reading is dark, or the fitted H is not positive definite (no peak there).
    """
    z = np.asarray(points_sigma, dtype=np.float64)
    eta = np.asarray(efficiencies, dtype=np.float64)
    n = z.shape[1]
    if np.any(~np.isfinite(eta)) or np.any(eta <= 0):
        raise CurvatureError("a probe around the optimum read no light: the beam is not on the fiber there")
    pairs = list(itertools.combinations(range(n), 2))
    columns = [np.ones(len(z))] + [z[:, i] for i in range(n)]
    columns += [-0.5 * z[:, i] ** 2 for i in range(n)] + [-z[:, i] * z[:, j] for i, j in pairs]
    design = np.stack(columns, axis=1)
    y = np.log(eta)
    solution, *_ = np.linalg.lstsq(design, y, rcond=None)
    theta = np.asarray(solution, dtype=np.float64)
    c, g = float(theta[0]), theta[1 : 1 + n]
    residual = y - design @ theta
    covariance = _covariance(design, residual)
    h, unresolved = _resolved(_curvature_of(theta, n, pairs), covariance, n, pairs)
    optimum = np.linalg.solve(h, g).astype(np.float64)
    precision_sd, correlation_sd = _spread(covariance, theta, n, pairs)
    return CurvatureFit(
        h, optimum, float(np.exp(c + 0.5 * g @ optimum)), float(np.sqrt(np.mean(residual**2))), precision_sd,
        correlation_sd, unresolved,
    )  # fmt: skip


def _covariance(design: NDArray[np.float64], residual: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The fit's parameter covariance σ² (XᵀX)⁻¹, σ² from the residuals; None without a degree of freedom left."""
    dof = len(residual) - design.shape[1]
    if dof < 1:
        return None
    return np.asarray(float(residual @ residual) / dof * np.linalg.pinv(design.T @ design), dtype=np.float64)


def _resolved(
    h: NDArray[np.float64], covariance: NDArray[np.float64] | None, n: int, pairs: list[tuple[int, int]]
) -> tuple[NDArray[np.float64], int]:
    """H as the probes resolve it, and how many of its directions they cannot tell from flat.

    Along a valley of strongly coupled axes (a cavity's two lenses) the curvature can lie below what the meter's
    noise lets the probes see, and the fit may put it a little below zero. A direction whose curvature is within two
    standard errors of zero is taken at one standard error (as curved as the probes could have missed); one clearly
    below zero is no peak, and refused.
    """
    values, vectors = np.linalg.eigh(h)
    if np.all(values > 0):
        return h, 0
    kept = values.copy()
    for k in np.flatnonzero(values <= 0):
        v = vectors[:, k]
        # vᵀHv is linear in the fit's parameters: −½z² columns carry Hᵢᵢ, −zᵢzⱼ ones Hᵢⱼ (counted twice in vᵀHv).
        gradient = np.zeros(1 + 2 * n + len(pairs))
        gradient[1 + n : 1 + 2 * n] = v**2
        for m, (i, j) in enumerate(pairs):
            gradient[1 + 2 * n + m] = 2 * v[i] * v[j]
        error = 0.0 if covariance is None else math.sqrt(max(float(gradient @ covariance @ gradient), 0.0))
        if error <= 0 or values[k] < -2 * error:
            raise CurvatureError(
                "the probes around the optimum do not show a peak (the fitted curvature is not positive definite): "
                "the table may have moved during the probes; run the couple stage again"
            )
        kept[k] = error
    return np.asarray(vectors @ np.diag(kept) @ vectors.T, dtype=np.float64), int(np.sum(values <= 0))


def _curvature_of(theta: NDArray[np.float64], n: int, pairs: list[tuple[int, int]]) -> NDArray[np.float64]:
    h = np.diag(theta[1 + n : 1 + 2 * n]).astype(np.float64)
    for k, (i, j) in enumerate(pairs):
        h[i, j] = h[j, i] = theta[1 + 2 * n + k]
    return h


def _spread(
    covariance: NDArray[np.float64] | None, theta: NDArray[np.float64], n: int, pairs: list[tuple[int, int]]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The standard errors of Λ and of the correlation, by drawing the fit's parameters from their covariance.

    Each draw's Λ and correlation are computed, and their spread is taken (a draw without a peak is left out).
    """
    nan = np.full((n, n), np.nan)
    if covariance is None:
        return nan, nan
    rng = np.random.default_rng(0)  # the report's figures are reproducible
    draws = rng.multivariate_normal(theta, covariance, size=UNCERTAINTY_DRAWS, method="eigh")
    lams, corrs = [], []
    for draw in draws:
        h = _curvature_of(draw, n, pairs)
        if np.any(np.linalg.eigvalsh(h) <= 0):
            continue  # a draw without a peak has no Λ
        d = np.sqrt(np.diag(h))
        lams.append(h / np.outer(d, d))
        cov = np.linalg.inv(h)
        s = np.sqrt(np.diag(cov))
        corrs.append(cov / np.outer(s, s))
    if len(lams) < UNCERTAINTY_DRAWS // 2:
        return nan, nan
    return np.std(lams, axis=0), np.std(corrs, axis=0)
