"""Power against time while ``fibercouple hold`` holds the coupling, the re-couplings marked."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fibercouple.plots.power_curves import plt, save_figure


def power_axis(power: NDArray[np.float64], threshold: float, goal: float) -> tuple[float, float]:
    """The power axis: the readings (but the lowest 1 %), the threshold and the goal, with a margin; within [0, 1].

    A hold keeps the power in a narrow band (0.85–0.93, say): a 0–1 axis would flatten it.
    """
    values = np.asarray(power, dtype=float)
    values = values[np.isfinite(values)]
    low = min(threshold, float(np.percentile(values, 1))) if values.size else threshold
    high = max(goal, float(values.max())) if values.size else goal
    margin = 0.1 * max(high - low, 0.02)
    return max(0.0, low - margin), min(1.0, high + margin)


def plot_holding(
    readings: NDArray[np.float64],
    recouplings_s: Sequence[tuple[float, float]],
    threshold: float,
    goal: float,
    path: str | Path,
    title: str = "",
) -> Path:
    """Plot every reading against time, mark each re-coupling, and draw the threshold and the goal.

    :param readings: (time_s, power) rows in time order (the bench's clock).
    :param recouplings_s: (start, end) of each re-coupling on the same clock (s).
    """
    data = np.asarray(readings, dtype=float).reshape(-1, 2)
    span = float(data[-1, 0] - data[0, 0]) if len(data) else 0.0
    scale, unit = (3600.0, "h") if span > 2 * 3600 else (60.0, "min") if span > 120 else (1.0, "s")
    t0 = float(data[0, 0]) if len(data) else 0.0
    fig, ax = plt.subplots(figsize=(8.0, 3.6), dpi=120)
    low, high = power_axis(data[:, 1], threshold, goal)
    if len(data):
        ax.plot((data[:, 0] - t0) / scale, data[:, 1], lw=0.8, color="tab:blue", label="coupling efficiency")
    if recouplings_s:
        # A tick at the foot of the plot per re-coupling: a hundred shaded bands would hide the power.
        starts = np.array([(start - t0) / scale for start, _ in recouplings_s])
        ax.plot(starts, np.full(starts.size, low), ls="", marker="|", ms=10, color="tab:orange", label="re-coupling")
    ax.axhline(threshold, color="tab:red", ls=":", lw=1.0, label=f"threshold {threshold:g}")
    ax.axhline(goal, color="k", ls="--", lw=1.0, label=f"re-coupling goal {goal:g}")
    ax.set_xlabel(f"time ({unit})")
    ax.set_ylabel("coupling efficiency")
    ax.set_ylim(low, high)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize="small", ncols=4, frameon=False)
    if title:
        ax.set_title(title)
    return save_figure(fig, path, fit_outside=True)
