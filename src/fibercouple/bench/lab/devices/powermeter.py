"""A Thorlabs PM100/PM160 power meter through pyvisa (pyvisa-py backend), SCPI ``MEAS:POW?``."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any

from fibercouple.bench.lab.devices.errors import DeviceError, DeviceTimeoutError, MissingExtraError, check_identity

#: A reading at or above this is the meter's over-range marker (SCPI's 9.9e37), not a power.
OVER_RANGE_W = 1e30


def is_power(watts: float) -> bool:
    """Whether a reading is a power: a finite number below the over-range marker."""
    return math.isfinite(watts) and abs(watts) < OVER_RANGE_W


@dataclass(frozen=True)
class MeterInfo:
    """A meter's identity, from ``*IDN?``."""

    vendor: str
    model: str
    serial: str
    firmware: str


class VisaPowerMeter:
    """A power meter. Readings are float64 watts (the paper's code cast them to float16, 3 digits: SPEC §2.1).

    :param name: ``fiber`` or ``reference`` (for messages).
    :param resource: the VISA resource string.
    :param expected_serial: the serial number the config expects.
    :param wavelength_nm: set at start-up (the PM160 otherwise keeps whatever was set on the device).
    """

    def __init__(
        self,
        name: str,
        resource: str,
        expected_serial: str,
        expected_model: str = "PM160",
        wavelength_nm: float = 1064.0,
        timeout_s: float = 1.0,
    ) -> None:
        try:
            import pyvisa
        except ImportError:
            raise MissingExtraError("pyvisa and pyvisa-py") from None
        self.name = name
        self.label = f"{name} meter ({expected_model} {expected_serial})"
        self._visa_error = pyvisa.errors.VisaIOError
        try:
            self._rm = pyvisa.ResourceManager("@py")
            self._inst: Any = self._rm.open_resource(
                resource, read_termination="\n", write_termination="\n", timeout=int(timeout_s * 1000)
            )
        except Exception as err:
            raise DeviceError(self.label, f"cannot open {resource!r}: {err}") from None
        try:
            info = self.info()
            check_identity(self.label, info.serial, info.model, expected_serial, expected_model)
            self._query("*CLS", write_only=True)
            self._query(f"SENS:CORR:WAV {wavelength_nm:g}", write_only=True)
            self.wavelength_nm = float(self._query("SENS:CORR:WAV?"))
        except Exception:
            self.close()
            raise

    def _query(self, command: str, write_only: bool = False) -> str:
        try:
            if write_only:
                self._inst.write(command)
                return ""
            return str(self._inst.query(command)).strip()
        except self._visa_error as err:
            raise DeviceTimeoutError(self.label, f"no answer to {command!r} ({err.abbreviation})") from None
        except (OSError, ValueError) as err:
            raise DeviceError(self.label, f"{command!r} failed: {err}") from None

    def info(self) -> MeterInfo:
        """Vendor, model, serial number and firmware, from ``*IDN?``."""
        parts = [p.strip() for p in self._query("*IDN?").split(",")]
        if len(parts) < 4:
            raise DeviceError(self.label, f"unexpected *IDN? answer {','.join(parts)!r}")
        return MeterInfo(vendor=parts[0], model=parts[1], serial=parts[2], firmware=parts[3])

    def read_w(self) -> float:
        """One reading (W); NaN or over-range come back as they are, for the caller to judge."""
        text = self._query("MEAS:POW?")
        try:
            return float(text)
        except ValueError:
            raise DeviceError(self.label, f"MEAS:POW? answered {text!r}, not a number") from None

    def close(self) -> None:
        """Release the connection; never raises."""
        with contextlib.suppress(Exception):  # closing must never mask the error that led here
            self._inst.close()
