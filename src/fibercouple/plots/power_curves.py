"""Power against time in the until-goal test, like the paper's Figure 4c."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure


def plot_until_goal(
    rows: Sequence[tuple[int, int, float, float]],
    goal: float,
    path: str | Path,
    tries: int = 10,
    horizon_s: float | None = 30.0,
    title: str = "",
) -> Path:
    """Plot the first ``tries`` tries: efficiency against time since the try's first reset, with the goal.

    :param rows: (try, reset_number, time_s, power) as written by the until-goal protocol.
    :param horizon_s: the time axis ends here (the paper shows 30 s); None shows everything.
    """
    data = np.asarray(rows, dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    if data.size:
        for k in np.unique(data[:, 0])[:tries]:
            sel = data[data[:, 0] == k]
            ax.step(sel[:, 2], sel[:, 3], where="post", lw=1.0, alpha=0.8, label=f"try {int(k) + 1}")
    ax.axhline(goal, color="k", ls="--", lw=1.0, label=f"goal {goal:g}")
    ax.set_xlabel("time since the first reset (s)")
    ax.set_ylabel("coupling efficiency")
    ax.set_ylim(0, 1)
    if horizon_s is not None:
        ax.set_xlim(0, horizon_s)
    ax.set_title(title or f"until-goal test, first {min(tries, len(np.unique(data[:, 0])) if data.size else 0)} tries")
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def save_figure(fig: Figure, path: str | Path, fit_outside: bool = False) -> Path:
    """Lay out ``fig``, write it to ``path`` (its folder made if needed) and free it.

    :param fit_outside: grow the saved image to hold what lies outside the axes (a legend beside them).
    """
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight" if fit_outside else None)
    plt.close(fig)
    return path
