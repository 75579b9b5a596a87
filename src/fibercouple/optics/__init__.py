"""The physics of the virtual testbed, pure numpy: coupling, actuator imprecision, calibration."""

from fibercouple.optics.actuators import (
    ActuatorModel,
    BacklashActuators,
    DeadZoneActuators,
    DeadZoneDistribution,
    IdealActuators,
    StepLoss,
    load_dead_zone_csv,
    make_actuators,
    paper_dead_zones,
)
from fibercouple.optics.calibration import AxisFit, Scan, fit_scan, fit_scan_file, load_scan_csv
from fibercouple.optics.coupling import GaussianCoupling, shifted_offsets, two_mirror_precision, validate_precision

__all__ = [
    "ActuatorModel",
    "AxisFit",
    "BacklashActuators",
    "DeadZoneActuators",
    "DeadZoneDistribution",
    "GaussianCoupling",
    "IdealActuators",
    "Scan",
    "StepLoss",
    "fit_scan",
    "fit_scan_file",
    "load_dead_zone_csv",
    "load_scan_csv",
    "make_actuators",
    "paper_dead_zones",
    "shifted_offsets",
    "two_mirror_precision",
    "validate_precision",
]
