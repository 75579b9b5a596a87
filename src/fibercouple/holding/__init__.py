"""Holding the coupling for hours: watch the power, re-couple with an agent or an aligner when it drops.

This is ``fibercouple hold``, the paper's outlook ("keep the fiber coupled and re-couple when the power drops"),
above the agents and the aligners: either can re-couple.
"""

from fibercouple.holding.session import HoldSettings, HoldSummary, hold_coupling

__all__ = ["HoldSettings", "HoldSummary", "hold_coupling"]
