"""Power against time while ``fibercouple hold`` holds the coupling, the re-couplings marked."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fibercouple.plots.power_curves import plt, save_figure


def plot_holding(
    readings: NDArray[np.float64],
    recouplings_s: Sequence[tuple[float, float]],
    threshold: float,
    goal: float,
    path: str | Path,
    title: str = "",
) -> Path:
    """Plot every reading against time, shade each re-coupling, and draw the threshold and the goal.

    :param readings: (time_s, power) rows in time order (the bench's clock).
    :param recouplings_s: (start, end) of each re-coupling on the same clock (s).
    """
    data = np.asarray(readings, dtype=float).reshape(-1, 2)
    span = float(data[-1, 0] - data[0, 0]) if len(data) else 0.0
    scale, unit = (3600.0, "h") if span > 2 * 3600 else (60.0, "min") if span > 120 else (1.0, "s")
    t0 = float(data[0, 0]) if len(data) else 0.0
    fig, ax = plt.subplots(figsize=(8.0, 3.6), dpi=120)
    if len(data):
        ax.plot((data[:, 0] - t0) / scale, data[:, 1], lw=0.8, color="tab:blue", label="coupling efficiency")
    for k, (start, end) in enumerate(recouplings_s):
        ax.axvspan(
            (start - t0) / scale,
            max(end - t0, start - t0 + 1e-9) / scale,
            color="tab:orange",
            alpha=0.35,
            lw=0,
            label="re-coupling" if k == 0 else None,
        )
        ax.axvline((start - t0) / scale, color="tab:orange", lw=0.6, alpha=0.8)
    ax.axhline(threshold, color="tab:red", ls=":", lw=1.0, label=f"threshold {threshold:g}")
    ax.axhline(goal, color="k", ls="--", lw=1.0, label=f"re-coupling goal {goal:g}")
    ax.set_xlabel(f"time ({unit})")
    ax.set_ylabel("coupling efficiency")
    ax.set_ylim(0, 1)
    ax.legend(loc="lower left", fontsize="small", ncols=2)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
