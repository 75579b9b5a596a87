"""The instruments' errors (from :mod:`fibercouple.errors`) and the identity check every driver runs."""

from __future__ import annotations

from fibercouple.errors import DeviceError, DeviceTimeoutError, IdentityError, MissingExtraError

__all__ = ["DeviceError", "DeviceTimeoutError", "IdentityError", "MissingExtraError", "check_identity"]


def check_identity(label: str, serial: str, model: str, expected_serial: str, expected_model: str) -> None:
    """Refuse a device whose serial number or model differs from the configuration."""
    if serial != expected_serial:
        raise IdentityError(label, f"serial number is {serial}, the config expects {expected_serial}")
    if not model.startswith(expected_model):
        raise IdentityError(label, f"model is {model!r}, the config expects {expected_model!r}")
