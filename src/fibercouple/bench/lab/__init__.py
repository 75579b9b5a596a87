"""The real table: :class:`LabBench` over the instruments, the laser suspender, ``lab check``, scans and calibration.

The drivers in :mod:`fibercouple.bench.lab.devices` import pylablib and pyvisa only when a device is opened, so
importing this package needs neither; the core of :mod:`fibercouple.bench` never imports it.
"""

from fibercouple.bench.lab.bench import Actuator, LabBench, PowerMeter, open_lab_bench
from fibercouple.bench.lab.laser import LaserSuspender
from fibercouple.errors import DeviceError, DeviceTimeoutError, LaserTimeoutError, MissingExtraError

__all__ = [
    "Actuator",
    "DeviceError",
    "DeviceTimeoutError",
    "LabBench",
    "LaserSuspender",
    "LaserTimeoutError",
    "MissingExtraError",
    "PowerMeter",
    "open_lab_bench",
]
