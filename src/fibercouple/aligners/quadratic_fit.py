"""The arithmetic of the model-based aligners.

A robust weighted least-squares fit with priors, the half-vectorised curvature, the nearest positive-definite
matrix, and the directions a new table is probed along.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The log-power noise a fit assumes at least (relative meter noise and model error).
LOG_NOISE = 0.02
#: Bounds of H's eigenvalues (σ⁻² units): a fit outside them is a poorly identified one.
H_EIGEN_RANGE = (0.05, 20.0)

#: The rows of a 4×4 Hadamard matrix: every axis at full stroke, pairwise orthogonal, each pair's sum and difference.
_HADAMARD_4 = np.array([[1, 1, 1, 1], [1, -1, 1, -1], [1, 1, -1, -1], [1, -1, -1, 1]], dtype=np.float64)


def huber_weights(residuals: NDArray[np.float64], delta: float) -> NDArray[np.float64]:
    """Huber's weights of ``residuals`` at ``delta``: 1 within it, ``delta``/|r| beyond (an outlier counts less)."""
    scale = np.abs(residuals) / delta
    return np.where(scale <= 1.0, 1.0, 1.0 / np.maximum(scale, 1e-12))


def robust_fit(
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
        current = weights * huber_weights(y - design @ theta, delta)
    return theta, normal


def vech_design(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Columns of −½ zᵀ H z in the free entries of H (diagonal, then the upper triangle, each once)."""
    n = z.shape[1]
    columns = [-0.5 * z[:, i] ** 2 for i in range(n)]
    columns += [-z[:, i] * z[:, j] for i in range(n) for j in range(i + 1, n)]
    return np.stack(columns, axis=1)


def vech(h: NDArray[np.float64]) -> NDArray[np.float64]:
    """A symmetric matrix as a vector: its diagonal, then the upper triangle row by row."""
    n = h.shape[0]
    return np.concatenate([np.diag(h), h[np.triu_indices(n, 1)]])


def from_vech(values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The ``n``×``n`` symmetric matrix of :func:`vech`'s vector."""
    h = np.diag(values[:n]).astype(np.float64)
    k = n
    for i in range(n):
        for j in range(i + 1, n):
            h[i, j] = h[j, i] = values[k]
            k += 1
    return h


def h_jacobian(optimum: NDArray[np.float64]) -> NDArray[np.float64]:
    """∂(H z*)/∂vech(H) at ``optimum``: how an error of H moves g = H z* (columns in the order of :func:`vech`)."""
    n = optimum.size
    columns = []
    for i in range(n):
        column = np.zeros(n)
        column[i] = optimum[i]
        columns.append(column)
    for i in range(n):
        for j in range(i + 1, n):
            column = np.zeros(n)
            column[i], column[j] = optimum[j], optimum[i]
            columns.append(column)
    return np.stack(columns, axis=1)


def ordered(i: int, j: int) -> tuple[int, int]:
    """The pair with the smaller index first (an upper-triangle entry)."""
    return (i, j) if i < j else (j, i)


def nearest_positive_definite(h: NDArray[np.float64]) -> NDArray[np.float64]:
    """``h`` symmetrised, with its eigenvalues clipped to :data:`H_EIGEN_RANGE`."""
    values, vectors = np.linalg.eigh(0.5 * (h + h.T))
    values = np.clip(values, *H_EIGEN_RANGE)
    return (vectors * values) @ vectors.T


def matrix_root(h: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """H^½ and H^-½ of a positive-definite H."""
    values, vectors = np.linalg.eigh(h)
    root = np.sqrt(np.clip(values, H_EIGEN_RANGE[0], None))
    return (vectors * root) @ vectors.T, (vectors / root) @ vectors.T


def probe_directions(n_axes: int, width_steps: NDArray[np.float64]) -> NDArray[np.float64]:
    """Candidate probe directions in σ units, one per row: the axes, and every axis at once (Hadamard rows).

    A row of ±1 in steps moves every axis by the same stroke, so within a_max it goes √n times as far as one axis
    alone, and the sums and differences of pairs of axes are what separate two coupled mirrors.
    """
    axes = np.eye(n_axes) / width_steps
    if n_axes == 4:
        return np.vstack([axes, _HADAMARD_4 / width_steps])
    signs = np.where((np.arange(n_axes)[None, :] * np.arange(1, n_axes + 1)[:, None]) % 2, -1.0, 1.0)
    return np.vstack([axes, signs / width_steps])


def check_array(name: str, value: Any, shape: tuple[int, ...]) -> None:
    """Refuse ``value`` (a loaded state's array) unless it is finite and of ``shape``."""
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} of shape {array.shape}: expected finite figures of shape {shape}")


def best_probe(
    whitened_cov: NDArray[np.float64],
    root: NDArray[np.float64],
    inverse_root: NDArray[np.float64],
    directions: NDArray[np.float64],
    a_max: float,
    width_steps: NDArray[np.float64],
) -> tuple[NDArray[np.float64], float]:
    """The probe direction (σ units, unit length in the metric of H) whose slice tells the most, and its sd.

    Among the eigenvectors of the optimum's uncertainty ``whitened_cov`` (in the metric of H, whose square root and
    its inverse are ``root`` and ``inverse_root``) and the axes and diagonals (``directions``, σ units, one a row),
    the one whose uncertainty times the squared length a move can go along it (within ``a_max`` steps, up to that
    uncertainty) is largest.
    """
    _, vectors = np.linalg.eigh(whitened_cov)
    unit = root @ directions.T
    unit = unit / np.linalg.norm(unit, axis=0)
    candidates = np.hstack([vectors, unit])  # whitened unit vectors
    best, best_score, best_sd = candidates[:, -1], -1.0, 0.0
    for w in candidates.T:
        sd = float(np.sqrt(max(w @ whitened_cov @ w, 0.0)))
        along = inverse_root @ w  # σ units
        reach = a_max / max(float(np.max(np.abs(along * width_steps))), 1e-12)
        score = sd**2 * min(reach, sd) ** 2
        if score > best_score * (1.0 + 1e-9):
            best, best_score, best_sd = w, score, sd
    return inverse_root @ best, best_sd


#: Two moves are opposite below this cosine; three sum to nothing below this share of their lengths.
DITHER_COSINE = -0.7
DITHER_SUM_SHARE = 0.25


def dither_period(moves: list[NDArray[np.float64]]) -> int:
    """2 when each of the last three ``moves`` undoes the one before, 3 when the three sum to nothing, else 0."""
    norms = [float(np.linalg.norm(m)) for m in moves]
    if len(moves) < 3 or min(norms) == 0:
        return 0
    cos = [float(moves[i] @ moves[i + 1] / (norms[i] * norms[i + 1])) for i in range(2)]
    if max(cos) < DITHER_COSINE:
        return 2
    return 3 if float(np.linalg.norm(sum(moves))) < DITHER_SUM_SHARE * sum(norms) else 0


def plane_of(name: str) -> str | None:
    """The plane an axis moves the beam in: ``x`` or ``y`` (a mirror's tilt), ``z`` (a lens along the beam)."""
    lowered = name.lower()
    if lowered.startswith("lens"):
        return "z"
    return lowered[-1] if len(lowered) > 1 and lowered[-1] in "xy" else None
