"""Figures of a study, like the paper's: learning curves with bands, and bars at chosen steps."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fibercouple.plots.power_curves import save_figure

_YLABEL = "normalised return (ep_rew_mean / R_max)"


def plot_learning_curves(stats: Mapping[str, pd.DataFrame], path: str | Path, title: str = "") -> Path:
    """One panel per group: the mean over its runs with the ± 2σ band, every group's mean faint behind it.

    :param stats: group → the paper's aggregate (columns ``step``, ``mean``, ``lower``, ``upper``).
    """
    groups = [g for g, s in stats.items() if len(s)]
    n = max(1, len(groups))
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), dpi=120, sharex=True, sharey=True)
    flat = np.atleast_1d(axes).ravel()
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, group in enumerate(groups):
        ax = flat[k]
        for other in groups:  # the others, for comparison
            if other != group:
                s = stats[other]
                ax.plot(s["step"], s["mean"], color="0.75", lw=0.8)
        s = stats[group]
        colour = colours[k % len(colours)]
        ax.fill_between(s["step"], s["lower"], s["upper"], color=colour, alpha=0.25, lw=0)
        ax.plot(s["step"], s["mean"], color=colour, lw=1.5, marker="o" if len(s) < 3 else None)  # a point shows
        ax.set_title(group, fontsize=9)
        ax.grid(alpha=0.3)
        if len(s) < 2:  # one log point is no curve: say so rather than show a lone dot as a result
            ax.text(
                0.5,
                0.5,
                "too short for a curve:\none log point",
                transform=ax.transAxes,
                ha="center",
                va="center",
                fontsize=8,
                color="0.4",
            )
    for ax in flat[len(groups) :]:
        ax.set_visible(False)
    for ax in flat[: len(groups)]:
        ax.set_xlabel("training steps")
    flat[0].set_ylabel(_YLABEL, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def plot_bars(
    values: Mapping[str, Sequence[tuple[float, float, float]]], marks: Sequence[int], path: str | Path, title: str = ""
) -> Path:
    """Grouped bars: for each step of ``marks``, one bar per group at its value, with its interval as error bars.

    :param values: group → one (value, low, high) per mark (NaN where no run got that far).
    """
    groups = list(values)
    fig, ax = plt.subplots(figsize=(max(4.0, 0.3 * len(marks) * len(groups) + 1.5), 3.6), dpi=120)
    width = 0.8 / max(1, len(groups))
    x = np.arange(len(marks))
    for k, group in enumerate(groups):
        v = np.array(values[group], dtype=float).reshape(-1, 3)
        err = np.vstack([v[:, 0] - v[:, 1], v[:, 2] - v[:, 0]])
        ax.bar(x + (k - (len(groups) - 1) / 2) * width, v[:, 0], width, yerr=np.nan_to_num(err), label=group, capsize=2)
    ax.set_xticks(x, [f"{m:,}".replace(",", " ") for m in marks])
    ax.set_xlabel("training steps")
    ax.set_ylabel(_YLABEL, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path, fit_outside=True)
