"""Box plots of start powers per reset method, several sources side by side (the paper's Fig. 8a)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from fibercouple.plots.power_curves import save_figure


def plot_start_powers(
    groups: Mapping[str, Mapping[str, NDArray[np.float64]]],
    path: str | Path,
    title: str = "start power after a reset",
    floor: float | None = None,
    floor_label: str = "",
) -> Path:
    """One group of boxes per reset method, one box per source within it (the same colour per source).

    :param groups: method label → {source name → start powers}; every method may have its own sources.
    :param floor: a level drawn across the plot (e.g. the climb's end, P_min · 0.92), if given.
    :param floor_label: its legend entry (default: its value).
    """
    sources = list(dict.fromkeys(source for samples in groups.values() for source in samples))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    width = 0.8 / max(1, len(sources))
    fig, ax = plt.subplots(figsize=(1.2 + 1.3 * max(1, len(groups)), 4.0), dpi=120)
    for g, samples in enumerate(groups.values()):
        for s, source in enumerate(sources):
            if source not in samples:
                continue
            position = g + (s - (len(sources) - 1) / 2) * width
            box = ax.boxplot(
                samples[source],
                positions=[position],
                widths=width * 0.9,
                patch_artist=True,
                flierprops={"markersize": 2, "alpha": 0.5},
                medianprops={"color": "k"},
            )
            box["boxes"][0].set_facecolor(colours[s % len(colours)])
            box["boxes"][0].set_alpha(0.7)
    for s, source in enumerate(sources):
        ax.plot([], [], "s", color=colours[s % len(colours)], alpha=0.7, label=source)
    if floor is not None:
        ax.axhline(floor, color="0.4", ls=":", lw=1.0, label=floor_label or f"{floor:.3f}")
    ax.set_xticks(range(len(groups)), list(groups), fontsize=8)
    ax.set_xlim(-0.6, len(groups) - 0.4)
    ax.set_ylim(0, 1)
    ax.set_ylabel("coupling efficiency at the episode's start")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)
