"""The empirical distribution of steps to the goal of several contenders on one axis (``fibercouple compare``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: lab PCs and CI have no display
import matplotlib.pyplot as plt
import numpy as np

from fibercouple.plots.power_curves import save_figure

#: Line styles and widths that keep coincident curves apart: the wider, solid ones are drawn first, under the others.
_STYLES = ("-", "--", "-.", ":")


def plot_steps_ecdf(
    steps: Mapping[str, Sequence[float]],
    tries: int,
    path: str | Path,
    title: str = "",
    seconds: Mapping[str, Sequence[float]] | None = None,
) -> Path:
    """For each contender, the share of its ``tries`` that reached the goal within n steps, against n.

    :param steps: contender → the steps to the goal of each try that reached it (a try that did not is left out,
        so a curve ends below 1 by the share of tries that failed).
    :param seconds: contender → the seconds to the goal of the same tries, resets included: a second panel, where a
        contender that needed many resets is seen to be slow (the steps of the successful episode do not show it).
    """
    panels = [("steps to the goal (moves of the successful episode)", steps)]
    if seconds is not None:
        panels.append(("seconds to the goal (every episode and reset of the try)", seconds))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.0), dpi=120, squeeze=False)
    for ax, (label, values_of) in zip(axes[0], panels, strict=True):
        for k, name in enumerate(steps):
            v = np.sort(np.asarray(values_of.get(name, ()), dtype=float))
            style = {"ls": _STYLES[k % len(_STYLES)], "lw": max(0.9, 2.6 - 0.45 * k), "zorder": 2 + k}
            if v.size:
                line = ax.step(
                    np.concatenate([[0], v]), np.arange(v.size + 1) / tries, where="post", label=name, **style
                )
                # A marker at each curve's end, offset along the axis per contender, shows curves that coincide.
                ax.plot(v[-1], v.size / tries, marker="os^dv"[k % 5], ms=5, color=line[0].get_color(), ls="")
            else:
                ax.plot([0], [0], label=f"{name} (never)", **style)
        ax.set_xlabel(label)
        ax.set_ylabel("share of tries at the goal")
        ax.set_ylim(0, 1.02)
        reached = np.concatenate([np.asarray(v, dtype=float) for v in values_of.values()] or [np.zeros(0)])
        reached = reached[np.isfinite(reached) & (reached > 0)]
        if values_of is seconds and reached.size and reached.max() > 20 * reached.min():
            # Seconds span orders of magnitude (an aligner's few moves, an agent's dozens of resets): a log axis.
            ax.set_xscale("log")
            ax.set_xlim(left=reached.min() / 1.5)
        else:
            ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title or "steps to the goal, identical starts", fontsize=10)
    return save_figure(fig, path)
