"""What every driver of the table shares.

A controller's identity and stored settings, the identity check, and the instruments' errors: every driver imports
these from here; no driver imports another vendor's.
"""

from __future__ import annotations

from dataclasses import dataclass

from fibercouple.bench.lab.devices.errors import (
    DeviceError,
    DeviceTimeoutError,
    IdentityError,
    MissingExtraError,
    check_identity,
)

__all__ = [
    "ControllerInfo",
    "ControllerSettings",
    "DeviceError",
    "DeviceTimeoutError",
    "IdentityError",
    "MissingExtraError",
    "check_identity",
]


@dataclass(frozen=True)
class ControllerInfo:
    """A controller's identity, as it reports it."""

    serial: str
    model: str
    firmware: str


@dataclass(frozen=True)
class ControllerSettings:
    """The motion settings stored in a controller, as ``lab check`` reads them back (never changed here)."""

    max_velocity_steps_per_s: float
    acceleration_steps_per_s2: float
    backlash_steps: float
