"""Studies above the agents and the aligners.

The paper's experiments as grids of settings × seeds, run and reported (:mod:`~fibercouple.studies.spec`,
:mod:`~fibercouple.studies.runner`, :mod:`~fibercouple.studies.report`), and comparisons of contenders on identical
starts (:mod:`~fibercouple.studies.compare`).
"""

from fibercouple.studies.compare import Comparison, compare
from fibercouple.studies.report import write_report
from fibercouple.studies.runner import open_study, run_study
from fibercouple.studies.spec import StudySpec, load_study, plan_runs

__all__ = [
    "Comparison",
    "StudySpec",
    "compare",
    "load_study",
    "open_study",
    "plan_runs",
    "run_study",
    "write_report",
]
