"""How strongly each pair of axes is coupled, in the project's one convention: the correlation, with its sign.

The correlation is that of the Gaussian model's covariance (the inverse of the precision matrix Λ, scaled to a unit
diagonal). ``testbed show``, ``calibrate`` and the commissioning report all give it so, with the valley of the
landscape in words.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


def correlation_of(precision: ArrayLike) -> NDArray[np.float64]:
    """The correlation matrix of a Gaussian model of precision ``precision`` (σ units): how each pair is coupled."""
    cov = np.linalg.inv(np.asarray(precision, dtype=np.float64))
    d = np.sqrt(np.diag(cov))
    return np.asarray(cov / np.outer(d, d))


#: A correlation smaller than this is not worth a sentence.
WORDS_ABOVE = 0.05


def coupling_words(correlation: ArrayLike, axis_names: Sequence[str], sd: ArrayLike | None = None) -> list[str]:
    """Each coupled pair of axes in words, in the project's one convention (the correlation, with its sign).

    The correlation is that of the Gaussian's covariance (the inverse of the precision matrix Λ, scaled to a unit
    diagonal): positive, the power stays up when both axes move the same way, so the valley of the landscape runs
    along their sum; negative, along their difference. A precision entry Λᵢⱼ has the opposite sign.

    :param sd: the correlation's standard errors, given beside each value (``+0.60 ± 0.01``).
    """
    c = np.asarray(correlation, dtype=np.float64)
    spread = None if sd is None else np.asarray(sd, dtype=np.float64)
    words = []
    for i in range(len(axis_names)):
        for j in range(i + 1, len(axis_names)):
            if abs(c[i, j]) >= WORDS_ABOVE:
                a, b = axis_names[i], axis_names[j]
                along = f"{a} + {b}" if c[i, j] > 0 else f"{a} − {b}"
                error = "" if spread is None or not np.isfinite(spread[i, j]) else f" ± {spread[i, j]:.3f}"
                value = f"{c[i, j]:+.3f}{error}" if error else f"{c[i, j]:+.2f}"
                words.append(f"{a} and {b} correlated {value}: the valley runs along {along}")
    return words


@dataclass(frozen=True)
class EquivalentGaussian:
    """The paper's Gaussian model that matches a coupling's curvature at its optimum (see :mod:`.coupling`).

    :param centre_steps: the optimum (steps). :param width_steps: σ per axis, as a 1-D scan through it shows it.
    :param precision: Λ in σ units (unit diagonal): the coupling of the axes.
    :param amplitude: the efficiency at the optimum.
    """

    centre_steps: NDArray[np.float64]
    width_steps: NDArray[np.float64]
    precision: NDArray[np.float64]
    amplitude: float

    @property
    def correlation(self) -> NDArray[np.float64]:
        """The correlation matrix of the equivalent Gaussian (the inverse of Λ, rescaled to a unit diagonal)."""
        return correlation_of(self.precision)


def curvature_gaussian(
    efficiency: Callable[[NDArray[np.float64]], float], centre: NDArray[np.float64], steps: NDArray[np.float64]
) -> EquivalentGaussian:
    """The Gaussian with the curvature of ``−ln η`` at ``centre`` (central differences of size ``steps``)."""
    n = len(centre)
    peak = float(efficiency(centre))

    def f(delta: NDArray[np.float64]) -> float:
        return -float(np.log(max(float(efficiency(centre + delta)), 1e-300)))

    hessian = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            ei, ej = np.eye(n)[i] * steps[i], np.eye(n)[j] * steps[j]
            value = (f(ei + ej) - f(ei - ej) - f(ej - ei) + f(-ei - ej)) / (4 * steps[i] * steps[j])
            hessian[i, j] = hessian[j, i] = value
    width = 1.0 / np.sqrt(np.diag(hessian))
    return EquivalentGaussian(centre, width, hessian * np.outer(width, width), peak)
