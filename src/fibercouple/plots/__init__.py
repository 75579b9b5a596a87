"""Paper-style figures of runs and evaluations (matplotlib, written to files)."""

from fibercouple.plots.power_curves import plot_until_goal
from fibercouple.plots.steps_ecdf import plot_steps_ecdf

__all__ = ["plot_steps_ecdf", "plot_until_goal"]
