"""The empirical distribution of steps to the goal of several contenders on one axis (``fibercouple compare``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np

from fibercouple.plots.power_curves import save_figure


def plot_steps_ecdf(steps: Mapping[str, Sequence[float]], tries: int, path: str | Path, title: str = "") -> Path:
    """For each contender, the share of its ``tries`` that reached the goal within n steps, against n.

    :param steps: contender → the steps to the goal of each try that reached it (a try that did not is left out,
        so a curve ends below 1 by the share of tries that failed).
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for name, values in steps.items():
        v = np.sort(np.asarray(values, dtype=float))
        if v.size:
            ax.step(np.concatenate([[0], v]), np.arange(v.size + 1) / tries, where="post", lw=1.3, label=name)
        else:
            ax.plot([0], [0], lw=1.3, label=f"{name} (never)")
    ax.set_xlabel("steps to the goal (moves of the successful episode)")
    ax.set_ylabel("share of tries at the goal")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.set_title(title or "steps to the goal, identical starts")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)
