"""The coupling landscape of a testbed: 2-D slices of the efficiency over each pair of axes through the optimum."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fibercouple.optics.coupling import Coupling, GaussianCoupling
from fibercouple.plots.power_curves import plt, save_figure

#: How far each slice reaches from the optimum, in the axis' 1-D width σ.
SPAN_SIGMA = 3.0


def plot_landscape(
    coupling: Coupling,
    axis_names: Sequence[str],
    path: str | Path,
    separable: GaussianCoupling | None = None,
    title: str = "",
    points: int = 121,
) -> Path:
    """One panel per pair of axes: the efficiency (colour) with the others at the optimum.

    :param separable: a Gaussian model to draw as contour lines over it (the paper's separable fit, say), at the
        same efficiencies as the landscape's own contours (0.2, 0.5 and 0.8 of the peak).
    """
    centre = coupling.optimum_steps()
    width = np.asarray(coupling.width_steps, dtype=float)
    peak = float(coupling.efficiency(centre))
    pairs = list(itertools.combinations(range(coupling.n_axes), 2))
    cols = min(3, len(pairs))
    rows = -(-len(pairs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.5 * rows), dpi=110, squeeze=False, layout="constrained")
    levels = [0.2 * peak, 0.5 * peak, 0.8 * peak]
    image = None
    for ax, (i, j) in zip(axes.ravel(), pairs, strict=False):
        u = np.linspace(-SPAN_SIGMA, SPAN_SIGMA, points)
        grid = _slice(centre, width, i, j, u)
        values = coupling.efficiency(grid)
        extent = (-SPAN_SIGMA, SPAN_SIGMA, -SPAN_SIGMA, SPAN_SIGMA)
        image = ax.imshow(values.T, origin="lower", extent=extent, vmin=0.0, vmax=max(peak, 1e-9), cmap="viridis")
        ax.contour(u, u, values.T, levels=levels, colors="white", linewidths=0.8)
        if separable is not None:
            fitted = separable.efficiency(_slice(separable.optimum_steps(), width, i, j, u))
            ax.contour(u, u, fitted.T, levels=levels, colors="tab:red", linewidths=0.8, linestyles="--")
        ax.set_xlabel(f"{axis_names[i]} from the optimum (σ; σ = {width[i]:.0f} steps)", fontsize=8)
        ax.set_ylabel(f"{axis_names[j]} from the optimum (σ; σ = {width[j]:.0f} steps)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(pairs) :]:
        ax.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.8, label="coupling efficiency")
    note = "white: this testbed's contours at 0.2, 0.5, 0.8 of its peak"
    if separable is not None:
        note += "; red dashed: the separable fit's"
    fig.suptitle(f"{title}\n{note}" if title else note, fontsize=9)
    return save_figure(fig, path, fit_outside=True)


def _slice(
    centre: NDArray[np.float64], width: NDArray[np.float64], i: int, j: int, u: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Positions (points, points, axes): axes ``i`` and ``j`` over ``u``·σ around ``centre``, the others at it."""
    grid = np.broadcast_to(centre, (u.size, u.size, centre.size)).copy()
    grid[:, :, i] += u[:, None] * width[i]
    grid[:, :, j] += u[None, :] * width[j]
    return grid
