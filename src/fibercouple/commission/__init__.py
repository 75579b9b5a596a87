"""Commissioning a new table, stage by stage, into one folder (``fibercouple commission``).

The stages (:data:`STAGES`): check, first light, scans, play, couple, testbed, agent (optional), deploy, report.
Each writes what it measured into the folder and records that it finished (:mod:`~fibercouple.commission.folder`),
so a command that stopped continues at the stage — and, for scans and play, the axis — it stopped on.
"""

from fibercouple.commission.context import CommissionError, CommissionOptions, NotConfirmedError
from fibercouple.commission.folder import STAGE_TITLES, STAGES, CommissionFolder
from fibercouple.commission.run import commission, plan_stages

__all__ = [
    "STAGES",
    "STAGE_TITLES",
    "CommissionError",
    "CommissionFolder",
    "CommissionOptions",
    "NotConfirmedError",
    "commission",
    "plan_stages",
]
