"""Thin drivers over pylablib (Thorlabs Kinesis KST101) and pyvisa (Thorlabs PM100/PM160).

They need the ``lab`` extra: ``pip install 'fibercouple[lab]'``.
"""

from fibercouple.bench.lab.devices.errors import DeviceError, DeviceTimeoutError, MissingExtraError

__all__ = ["DeviceError", "DeviceTimeoutError", "MissingExtraError"]
