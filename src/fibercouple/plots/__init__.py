"""Paper-style figures of runs and evaluations (matplotlib, written to files)."""

from fibercouple.plots.power_curves import plot_until_goal

__all__ = ["plot_until_goal"]
