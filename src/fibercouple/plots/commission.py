"""The figures of a commissioning report: the scans with their fits, the play, the coupling matrix, the align trace."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fibercouple.optics.correlation import correlation_of
from fibercouple.plots.power_curves import plt, save_figure


def plot_scans(
    scans: Mapping[str, tuple[ArrayLike, ArrayLike, float, float]], path: str | Path
) -> Path:  # fmt: skip
    """One panel per axis: the scan's power (normalised to its peak) and the Gaussian fitted to it.

    :param scans: axis → (positions in steps, powers in W, fitted centre, fitted width in steps).
    """
    names = list(scans)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 2.8), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        x, p, centre, width = scans[name]
        x, p = np.asarray(x, dtype=float), np.asarray(p, dtype=float)
        low, high = float(p.min()), float(p.max())
        y = (p - low) / max(high - low, 1e-30)
        fine = np.linspace(x.min(), x.max(), 400)
        ax.plot((x - centre) / 1e3, y, "o", ms=3, label="scan")
        ax.plot((fine - centre) / 1e3, np.exp(-((fine - centre) ** 2) / (2 * width**2)), "-", label="fit")
        ax.set_title(f"{name}: σ {width:.0f} steps", fontsize=9)
        ax.set_xlabel("steps from the centre (×1000)")
    axes[0][0].set_ylabel("power (normalised)")
    axes[0][0].legend(fontsize=7)
    return save_figure(fig, path)


def plot_play(zones: Mapping[str, Sequence[float]], path: str | Path) -> Path:
    """A histogram of each axis' play (steps), as the testbed samples it."""
    names = list(zones)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 2.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        values = np.asarray(zones[name], dtype=float)
        ax.hist(values, bins=min(20, max(3, values.size // 2)))
        ax.set_title(f"{name}: median {np.median(values):.0f} steps", fontsize=9)
        ax.set_xlabel("play (steps)")
    axes[0][0].set_ylabel("measurements")
    return save_figure(fig, path)


def plot_coupling(precision: ArrayLike, names: Sequence[str], path: str | Path) -> Path:
    """The correlation of each pair of axes (from the precision matrix Λ), with its values.

    The project's sign, as ``testbed show`` and ``calibrate`` print it: positive, the valley runs along the sum.
    """
    matrix = correlation_of(precision)
    fig, ax = plt.subplots(figsize=(3.6, 3.2))
    image = ax.imshow(matrix, cmap="RdBu_r", vmin=-1, vmax=1)
    for (i, j), value in np.ndenumerate(matrix):
        ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(names)), names)
    ax.set_title("correlation of the axes (+: valley along the sum)", fontsize=9)
    fig.colorbar(image, ax=ax, shrink=0.8)
    return save_figure(fig, path)


def plot_align_trace(times_s: ArrayLike, powers: ArrayLike, resets: ArrayLike, goal: float, path: str | Path) -> Path:
    """The couple stage's aligner: power after each move and reset against the table's time, the goal drawn."""
    t, p, r = np.asarray(times_s, float), np.asarray(powers, float), np.asarray(resets, bool)
    fig, ax = plt.subplots(figsize=(5.0, 2.8))
    ax.plot(t - t.min(initial=0.0), p, "-o", ms=3, label="power")
    if r.any():
        ax.plot((t - t.min())[r], p[r], "s", ms=5, label="reset")
    ax.axhline(goal, ls="--", lw=1, color="k", label="goal")
    ax.set_xlabel("table time (s)")
    ax.set_ylabel("efficiency")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def plot_cavity_traces(traces: Mapping[str, tuple[ArrayLike, ArrayLike, ArrayLike, float]], path: str | Path) -> Path:
    """A cavity's scanned transmission before and after: each trace against its detuning, its modes' peaks marked.

    :param traces: label → (detuning from HG00's resonance in FSR, volts, the peaks' samples, the mode-matching).
    """
    fig, ax = plt.subplots(figsize=(6.0, 3.0))
    for label, (detuning, volts, peaks, matching) in traces.items():
        d, v, k = np.asarray(detuning, float), np.asarray(volts, float), np.asarray(peaks, int)
        (line,) = ax.plot(d, v, lw=1, label=f"{label}: HG00 {matching:.1%}")
        ax.plot(d[k], v[k], "v", ms=4, color=line.get_color())
    ax.set_xlabel("detuning from HG00 (free spectral ranges)")
    ax.set_ylabel("transmission (V)")
    ax.legend(fontsize=7)
    return save_figure(fig, path)
