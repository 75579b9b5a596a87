"""Coupling models: mirror positions (motor steps) → coupling efficiency (0 to 1).

The paper's virtual testbed is a product of one Gaussian per axis (appendix C). That model is separable: each axis
can be optimised alone. On a real table two mirrors steer one beam, so a tilt of mirror 1 can be compensated by
mirror 2 and the axes couple. The generalisation here is a Gaussian with a precision matrix Λ in σ-normalised
coordinates, ``η = A·exp(-½ zᵀΛz)`` with ``z = (x − μ − offset)/σ``. Λ has a unit diagonal, so every 1-D scan
through the optimum still shows the width σ_i: a scan cannot reveal the coupling, which is why the paper's
testbed missed it. Λ = I is the paper's model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Coupling(Protocol):
    """What a bench needs of a coupling model: the efficiency of positions, the optimum, the number of axes."""

    @property
    def amplitude(self) -> float:
        """The efficiency scale (the peak of the Gaussian model)."""
        ...

    @property
    def width_steps(self) -> NDArray[np.float64]:
        """σ per axis (steps), as a 1-D scan through the optimum shows it."""
        ...

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        ...

    def efficiency(self, positions_steps: ArrayLike, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """Efficiency at ``positions_steps`` (shape ``(..., n_axes)``); ``offset_steps`` shifts the optimum."""
        ...

    def optimum_steps(self, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """Positions of the peak (steps)."""
        ...


@dataclass(frozen=True)
class GaussianCoupling:
    """Coupling efficiency as a (possibly cross-coupled) Gaussian of the mirror positions.

    :param amplitude: peak efficiency (0 to 1); the paper uses 0.92, the best it had measured.
    :param centre_steps: the optimum per axis, in motor steps.
    :param width_steps: the Gaussian σ per axis, in motor steps (as a 1-D scan through the optimum shows it).
    :param precision: the precision matrix Λ in σ-normalised coordinates, symmetric positive definite with a unit
        diagonal; ``None`` means the identity (the paper's separable model).
    """

    amplitude: float
    centre_steps: NDArray[np.float64]
    width_steps: NDArray[np.float64]
    precision: NDArray[np.float64] | None = None
    _inv_width: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre_steps, dtype=np.float64).reshape(-1)
        width = np.asarray(self.width_steps, dtype=np.float64).reshape(-1)
        if not 0.0 < self.amplitude <= 1.0:
            raise ValueError(f"amplitude={self.amplitude!r}: expected an efficiency in (0, 1]")
        if centre.shape != width.shape:
            raise ValueError(f"centre_steps has {centre.size} axes but width_steps has {width.size}")
        if np.any(~np.isfinite(width)) or np.any(width <= 0):
            raise ValueError(f"width_steps={width.tolist()}: every width must be a positive number of steps")
        object.__setattr__(self, "centre_steps", centre)
        object.__setattr__(self, "width_steps", width)
        object.__setattr__(self, "_inv_width", 1.0 / width)
        if self.precision is not None:
            lam = validate_precision(self.precision, centre.size)
            # The identity is the separable model; take the faster path for it.
            object.__setattr__(self, "precision", None if np.array_equal(lam, np.eye(centre.size)) else lam)

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        return int(self.centre_steps.size)

    def efficiency(self, positions_steps: ArrayLike, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """Efficiency at ``positions_steps`` (shape ``(..., n_axes)``), vectorised over the leading dimensions.

        :param offset_steps: a shift of the optimum (misalignment, drift), added to the centres.
        """
        x = np.asarray(positions_steps, dtype=np.float64)
        centre = self.centre_steps if offset_steps is None else self.centre_steps + np.asarray(offset_steps, float)
        z = (x - centre) * self._inv_width
        if self.precision is None:
            q = np.einsum("...i,...i->...", z, z)
        else:
            q = np.einsum("...i,ij,...j->...", z, self.precision, z)
        return self.amplitude * np.exp(-0.5 * q)

    def optimum_steps(self, offset_steps: ArrayLike | None = None) -> NDArray[np.float64]:
        """Positions of the peak (steps)."""
        return self.centre_steps if offset_steps is None else self.centre_steps + np.asarray(offset_steps)


def validate_precision(precision: ArrayLike, n_axes: int) -> NDArray[np.float64]:
    """Check that ``precision`` is a valid Λ for ``n_axes`` axes and return it as an array."""
    lam = np.asarray(precision, dtype=np.float64)
    if lam.shape != (n_axes, n_axes):
        raise ValueError(f"precision has shape {lam.shape}, expected ({n_axes}, {n_axes}) for {n_axes} axes")
    if not np.allclose(lam, lam.T, atol=1e-12):
        raise ValueError("precision must be symmetric")
    if not np.allclose(np.diag(lam), 1.0, atol=1e-12):
        raise ValueError(
            f"precision diagonal is {np.diag(lam).tolist()}, expected all 1 (σ already holds each axis' width)"
        )
    if np.linalg.eigvalsh(lam).min() <= 0:
        raise ValueError("precision must be positive definite (all eigenvalues > 0)")
    return lam


def two_mirror_precision(correlation: float) -> NDArray[np.float64]:
    """Λ for two mirrors steering one beam: the x axes of both mirrors couple, and so do the y axes.

    Axis order is the paper's, (m1x, m1y, m2x, m2y). ``correlation`` in (-1, 1) is the off-diagonal entry of the
    covariance in σ units; tilting mirror 1 by +1σ is compensated by mirror 2 moving by ``correlation``·σ.
    """
    if not -1.0 < correlation < 1.0:
        raise ValueError(f"correlation={correlation!r}: expected a value in (-1, 1)")
    cov = np.eye(4)
    cov[0, 2] = cov[2, 0] = correlation
    cov[1, 3] = cov[3, 1] = correlation
    lam = np.linalg.inv(cov)
    # Rescale so the diagonal is 1: a 1-D scan then shows σ_i exactly.
    d = np.sqrt(np.diag(lam))
    return lam / np.outer(d, d)


def shifted_offsets(
    width_steps: ArrayLike, k: int, rng: np.random.Generator, axes: Sequence[int] | None = None
) -> NDArray[np.float64]:
    """Offsets for the shifted-means test: ``k`` of the optimum's coordinates moved by ±σ_i (random sign).

    The paper (appendix C) leaves the axes and signs unspecified; here ``k`` distinct axes are drawn uniformly
    (or taken from ``axes``) and each sign is drawn with probability ½.
    """
    width = np.asarray(width_steps, dtype=np.float64)
    if not 0 <= k <= width.size:
        raise ValueError(f"k={k}: expected 0 to {width.size} shifted axes")
    chosen = np.asarray(axes if axes is not None else rng.choice(width.size, size=k, replace=False), dtype=int)
    offset = np.zeros_like(width)
    offset[chosen] = rng.choice([-1.0, 1.0], size=chosen.size) * width[chosen]
    return offset
