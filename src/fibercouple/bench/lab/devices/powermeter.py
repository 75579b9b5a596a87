"""A meter through pyvisa (pyvisa-py backend): a Thorlabs PM100/PM160 (``MEAS:POW?``) or any SCPI instrument.

An ``scpi`` meter is whatever answers ``*IDN?`` and a query with a number: a DMM reading a photodiode
(``MEAS:VOLT:DC?``), a meter of another maker. Its reading is ``scale × number + offset``; a number outside
``[valid_min, valid_max]`` is over range (a saturated photodiode), which the table treats like a meter's over-range
marker. Its unit need not be watts: the efficiency is fiber over ``a × reference + b``, so the pick-off calibration
maps the reference's unit to the fiber's.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

from fibercouple.bench.lab.devices.base import (
    DeviceError,
    MeterInfo,
    MissingExtraError,
    check_identity,
    check_refusals,
    error_queue,
    identity_of,
    open_visa,
    visa_call,
)

#: A reading at or above this is the meter's over-range marker (SCPI's 9.9e37), not a power.
OVER_RANGE_W = 1e30
#: How far the wavelength read back may differ from the one set (nm): the meter rounds to its own resolution.
WAVELENGTH_TOLERANCE_NM = 0.5


def is_power(watts: float) -> bool:
    """Whether a reading is a power: a finite number below the over-range marker."""
    return math.isfinite(watts) and abs(watts) < OVER_RANGE_W


class VisaPowerMeter:
    """A power meter. Readings are float64 watts (the paper's code cast them to float16, 3 digits: SPEC §2.1).

    :param name: ``fiber`` or ``reference`` (for messages).
    :param resource: the VISA resource string.
    :param expected_serial: the serial number the config expects.
    :param wavelength_nm: set at start-up (the PM160 otherwise keeps whatever was set on the device); an scpi meter
        has none to set.
    :param kind: ``thorlabs-pm`` or ``scpi``; the rest are an scpi meter's (see the module).
    """

    def __init__(
        self,
        name: str,
        resource: str,
        expected_serial: str,
        expected_model: str = "PM160",
        wavelength_nm: float = 1064.0,
        timeout_s: float = 1.0,
        kind: str = "thorlabs-pm",
        query: str = "MEAS:VOLT:DC?",
        setup: tuple[str, ...] = (),
        scale: float = 1.0,
        offset: float = 0.0,
        valid_range: tuple[float | None, float | None] = (None, None),
    ) -> None:
        try:
            import pyvisa
        except ImportError:
            raise MissingExtraError("pyvisa and pyvisa-py") from None
        self.name = name
        self.label = f"{name} meter ({expected_model} {expected_serial})"
        self.kind = kind
        self.reading_query = "MEAS:POW?" if kind == "thorlabs-pm" else query
        self._scale, self._offset = scale, offset
        self._valid_min, self._valid_max = valid_range
        self._visa_error = pyvisa.errors.VisaIOError
        self._inst: Any = open_visa(self.label, resource, timeout_s)
        try:
            info = self.info()
            check_identity(self.label, info.serial, info.model, expected_serial, expected_model)
            self._query("*CLS", write_only=True)
            if kind == "thorlabs-pm":
                self._set_checked("SENS:POW:UNIT W", "SENS:POW:UNIT?", "W", "the power unit W")
                self.wavelength_nm = self._set_wavelength(wavelength_nm)
            else:
                for command in setup:
                    self._query(command, write_only=True)
                if setup:
                    check_refusals(self.label, self._query, f"its set-up ({'; '.join(setup)})")
                self.wavelength_nm = wavelength_nm  # what the config says; an scpi meter is not told
        except Exception:
            self.close()
            raise

    def _query(self, command: str, write_only: bool = False) -> str:
        if write_only:
            visa_call(self.label, command, lambda: self._inst.write(command), self._visa_error)
            return ""
        return str(visa_call(self.label, command, lambda: self._inst.query(command), self._visa_error)).strip()

    def _errors(self) -> list[str]:
        """Every entry of the error queue, emptied."""
        return error_queue(self._query)

    def _set_checked(self, command: str, query: str, expected: str, what: str) -> None:
        """Send ``command``, then read ``query`` back and the error queue: a refusal is a :class:`DeviceError`."""
        self._query(command, write_only=True)
        answer, errors = self._query(query), self._errors()
        if answer.strip().upper() != expected or errors:
            said = f" (it answered {'; '.join(errors)})" if errors else ""
            raise DeviceError(self.label, f"refused {what}: {query} reads {answer!r}{said}")

    def _set_wavelength(self, wavelength_nm: float) -> float:
        """Set the sensor's wavelength correction and read it back; a refusal names the sensor's range.

        A meter keeps its old correction when it refuses a wavelength (SCPI −222): measuring at it would give
        wrong watts without a word, so nothing is measured.
        """
        self._query(f"SENS:CORR:WAV {wavelength_nm:g}", write_only=True)
        answer, errors = self._query("SENS:CORR:WAV?"), self._errors()
        try:
            got = float(answer)
        except ValueError:
            raise DeviceError(self.label, f"SENS:CORR:WAV? answered {answer!r}, not a wavelength") from None
        if errors or not abs(got - wavelength_nm) <= WAVELENGTH_TOLERANCE_NM:
            low, high = self._query("SENS:CORR:WAV? MIN"), self._query("SENS:CORR:WAV? MAX")
            self._errors()
            said = f"; it answered {'; '.join(errors)}" if errors else ""
            raise DeviceError(
                self.label,
                f"refused lab.wavelength_nm = {wavelength_nm:g} nm: its sensor is calibrated for "
                f"{_nm(low)}–{_nm(high)} nm and still corrects for {got:g} nm{said}; set lab.wavelength_nm to the "
                "laser's wavelength within that range, or use a sensor made for it (nothing was measured)",
            )
        return got

    def info(self) -> MeterInfo:
        """Vendor, model, serial number and firmware, from ``*IDN?``."""
        return identity_of(self.label, self._query("*IDN?"))

    def read_w(self) -> float:
        """One reading (W, or an scpi meter's unit); NaN or over range come back as such, for the caller to judge."""
        text = self._query(self.reading_query)
        try:
            number = float(text)
        except ValueError:
            raise DeviceError(self.label, f"{self.reading_query} answered {text!r}, not a number") from None
        if self.kind == "thorlabs-pm" or not is_power(number):
            return number
        if (self._valid_min is not None and number < self._valid_min) or (
            self._valid_max is not None and number > self._valid_max
        ):
            return math.inf  # outside the range where the instrument reads true: over range, not a reading
        return self._scale * number + self._offset

    def close(self) -> None:
        """Release the connection; never raises."""
        with contextlib.suppress(Exception):  # closing must never mask the error that led here
            self._inst.close()


def _nm(answer: str) -> str:
    """A wavelength answer ("4.000000E+02") as "400"; an answer that is not a number as it came."""
    try:
        return f"{float(answer):g}"
    except ValueError:
        return repr(answer)
