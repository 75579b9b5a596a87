"""Power against time in the until-goal test, like the paper's Figure 4c."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

#: The time axis of the paper's Figure 4c (s).
PAPER_HORIZON_S = 30.0


def time_axis_end(data: np.ndarray, tries: int) -> float | None:
    """Where the time axis ends to show every one of the first ``tries`` tries to its end (s); None without data."""
    if not data.size:
        return None
    plotted = data[np.isin(data[:, 0], np.unique(data[:, 0])[:tries])]
    return float(max(plotted[:, 2].max(), 1.0)) * 1.02


def plot_until_goal(
    rows: Sequence[tuple[int, int, float, float]],
    goal: float,
    path: str | Path,
    tries: int = 10,
    horizon_s: float | None = None,
    title: str = "",
) -> Path:
    """Plot the first ``tries`` tries: efficiency against time since the try's first reset, with the goal.

    :param rows: (try, reset_number, time_s, power) as written by the until-goal protocol.
    :param horizon_s: the time axis ends here; None (the default) shows every plotted try to its end, with the
        paper's 30 s (its Figure 4c) marked.
    """
    data = np.asarray(rows, dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    if data.size:
        for k in np.unique(data[:, 0])[:tries]:
            sel = data[data[:, 0] == k]
            ax.step(sel[:, 2], sel[:, 3], where="post", lw=1.0, alpha=0.8, label=f"try {int(k) + 1}")
    ax.axhline(goal, color="k", ls="--", lw=1.0, label=f"goal {goal:g}")
    end = time_axis_end(data, tries) if horizon_s is None else horizon_s
    if horizon_s is None and end is not None and end > PAPER_HORIZON_S:
        ax.axvline(PAPER_HORIZON_S, color="0.5", ls=":", lw=1.0, label="the paper's 30 s")
    ax.set_xlabel("time since the first reset (s)")
    ax.set_ylabel("coupling efficiency")
    ax.set_ylim(0, 1)
    ax.set_xlim(0, end)
    ax.set_title(title or f"until-goal test, first {min(tries, len(np.unique(data[:, 0])) if data.size else 0)} tries")
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def save_figure(fig: Figure, path: str | Path, fit_outside: bool = False) -> Path:
    """Lay out ``fig``, write it to ``path`` (its folder made if needed) and free it.

    :param fit_outside: grow the saved image to hold what lies outside the axes (a legend beside them).
    """
    if fig.get_layout_engine() is None:  # a figure made with a layout of its own (constrained) keeps it
        fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight" if fit_outside else None)
    plt.close(fig)
    return path
