"""One error family for every instrument; each error names the device."""

from __future__ import annotations


class DeviceError(RuntimeError):
    """An instrument failed or does not match the configuration.

    :param device: what failed, with its serial number (e.g. ``"actuator m1x (KST101 26004585)"``).
    """

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device


class DeviceTimeoutError(DeviceError):
    """An instrument did not answer in time."""


class MissingExtraError(ImportError):
    """A driver library is not installed."""

    def __init__(self, package: str) -> None:
        super().__init__(
            f"the lab drivers need {package}: install them with pip install 'fibercouple[lab]' "
            "(pylablib, pyvisa, pyvisa-py, pyserial)"
        )


def check_identity(label: str, serial: str, model: str, expected_serial: str, expected_model: str) -> None:
    """Refuse a device whose serial number or model differs from the configuration."""
    if serial != expected_serial:
        raise DeviceError(label, f"serial number is {serial}, the config expects {expected_serial}")
    if not model.startswith(expected_model):
        raise DeviceError(label, f"model is {model!r}, the config expects {expected_model!r}")
