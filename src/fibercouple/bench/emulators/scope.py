"""A wire-level emulator of an oscilloscope on a scanned cavity's transmission: Rigol, Keysight or Tektronix SCPI.

pyvisa-py reaches it as ``TCPIP::127.0.0.1::PORT::SOCKET``. It speaks the commands of
:mod:`fibercouple.bench.lab.devices.scope` for its family: arming a single acquisition, the status that says it has
stopped, the preamble and the record as an 8-bit IEEE 488.2 block. An acquisition takes the record's duration (one
free spectral range of the ramp) and captures the trace at its end, from the shared table's mirrors and lenses
(:class:`CavityScan`), quantised to the 8 bits a scope's converter gives. Faults: a trigger that never comes
(``stalled``) and dropped replies (``faults.drop_replies``).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.emulators.scpi import PM160Emulator, _header_regex
from fibercouple.bench.emulators.table import EmulatedTable
from fibercouple.optics.cavity import CavityCoupling, bowed

#: What each family answers to *IDN? (vendor, then firmware), as its instruments do.
IDENTITY = {
    "rigol": ("RIGOL TECHNOLOGIES", "00.04.04.SP4"),
    "keysight": ("KEYSIGHT TECHNOLOGIES", "02.12.2021071625"),
    "tektronix": ("TEKTRONIX", "CF:91.1CT FV:v1.2.1"),
}
#: A record's length (a Rigol DS1000Z's screen in normal mode).
RECORD_POINTS = 1200
#: The converter's code of 0 V, and volts per code: 1 V of full transmission is about 200 codes.
ZERO_CODE, VOLTS_PER_CODE = 20, 1.2 / 240


@dataclass
class CavityScan:
    """The transmission photodiode's voltage as the cavity is scanned, from the table's positions now.

    :param full_v: the signal of the whole beam in HG00 (V); ``noise_v`` the detector's σ (V).
    :param fsr_s: the ramp's time per free spectral range; ``hg00_at_s`` when HG00 resonates after the trigger.
    """

    table: EmulatedTable
    coupling: CavityCoupling
    fsr_s: float
    hg00_at_s: float
    full_v: float = 1.0
    noise_v: float = 0.002
    seed: int = 0
    #: the ramp's bow β over a record of one free spectral range (``fibercouple.optics.cavity.bowed``).
    bow: float = 0.0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def __call__(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The voltage at each time of the record (s from the trigger)."""
        with self.table.lock:
            self.table.update()
            positions = np.array([a.mechanism for a in self.table.axes])
            on = self.table.laser_on
        detuning = bowed(times_s / self.fsr_s, self.bow) - self.hg00_at_s / self.fsr_s
        volts = self.full_v * self.coupling.transmission_at(positions, detuning) if on else np.zeros(times_s.shape)
        return np.asarray(volts + self._rng.normal(0.0, self.noise_v, times_s.shape), dtype=np.float64)


def _block(payload: bytes, digits: int | None = None) -> bytes:
    """An IEEE 488.2 definite-length block: ``#``, the digits of the length, the length, the bytes."""
    length = str(len(payload)).rjust(digits or 0, "0")
    return f"#{len(length)}{length}".encode() + payload


@dataclass
class ScopeEmulator(PM160Emulator):
    """One scope of ``family`` whose channel shows ``scan`` over a record of ``record_s`` seconds."""

    read_power_w: Callable[[], float] = field(default=lambda: math.nan)  # a scope has no power reading
    family: str = "rigol"
    scan: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
    record_s: float = 0.01
    time_scale: float = 1.0
    #: the trigger never comes: every acquisition stays armed.
    stalled: bool = False
    acquisitions: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        self._armed_at: float | None = None
        self._codes = np.zeros(RECORD_POINTS, dtype=np.int64)
        vendor, firmware = IDENTITY[self.family]
        kept = ("*CLS", "*ESR", "*RST")
        common = [c for c in self._commands if any(c[0].pattern == _header_regex(k).pattern for k in kept)]
        self._commands = [
            (_header_regex("*IDN"), lambda arg, q: f"{vendor},{self.model},{self.serial},{firmware}"),
            (_header_regex("*OPC"), lambda arg, q: "1" if q else None),
            (_header_regex("[:SYSTem]:ERRor[:NEXT]"), self._next_error),
            *common,
            *self._family_commands(),
        ]

    def _family_commands(self) -> list[tuple[re.Pattern[str], Callable[[str, bool], str | bytes | None]]]:
        def ignore(arg: str, query: bool) -> None:
            return None

        def answer(running: str, stopped: str) -> Callable[[str, bool], str]:
            return lambda arg, q: stopped if self._stopped() else running

        if self.family == "rigol":
            return [
                *((_header_regex(h), ignore) for h in (":WAVeform:SOURce", ":WAVeform:MODE", ":WAVeform:FORMat")),
                (_header_regex(":SINGle"), self._arm),
                (_header_regex(":TRIGger:STATus"), answer("WAIT", "STOP")),
                (_header_regex(":WAVeform:PREamble"), self._ten_field_preamble),
                (_header_regex(":WAVeform:DATA"), lambda arg, q: _block(self._record(np.uint8), 9)),
            ]
        if self.family == "keysight":
            setup = (":WAVeform:SOURce", ":WAVeform:FORMat", ":WAVeform:UNSigned", ":WAVeform:POINts:MODE")
            return [
                *((_header_regex(h), ignore) for h in setup),
                (_header_regex(":SINGle"), self._arm),
                (_header_regex(":OPERegister:CONDition"), answer("+8", "+0")),
                (_header_regex(":WAVeform:PREamble"), self._ten_field_preamble),
                (_header_regex(":WAVeform:DATA"), lambda arg, q: _block(self._record(np.uint8), 8)),
            ]
        tek = {
            "WFMOutpre:XINcr": lambda: f"{self.record_s / RECORD_POINTS:.6E}",
            "WFMOutpre:XZEro": lambda: "0.0E+0",
            "WFMOutpre:PT_Off": lambda: "0",
            "WFMOutpre:YMUlt": lambda: f"{VOLTS_PER_CODE:.6E}",
            "WFMOutpre:YOFf": lambda: f"{ZERO_CODE - 128:.6E}",
            "WFMOutpre:YZEro": lambda: "0.0E+0",
        }
        return [
            *((_header_regex(h), ignore) for h in ("DATa:SOUrce", "DATa:ENCdg", "DATa:WIDth", "ACQuire:STOPAfter")),
            (_header_regex("ACQuire:STATE"), lambda arg, q: ("0" if self._stopped() else "1") if q else self._arm()),
            *((_header_regex(h), lambda arg, q, f=f: f()) for h, f in tek.items()),
            (_header_regex("CURVe"), lambda arg, q: _block(self._record(np.int8))),
        ]

    # -- acquiring ---------------------------------------------------------------------------------------------
    def _arm(self, arg: str = "", query: bool = False) -> None:
        self._armed_at = time.monotonic()
        return None

    def _stopped(self) -> bool:
        """Whether the armed acquisition has ended (a record's time after arming); it is captured then."""
        if self._armed_at is None:
            return True
        if self.stalled or time.monotonic() - self._armed_at < self.record_s / self.time_scale:
            return False
        self._armed_at = None
        self._capture()
        return True

    def _capture(self) -> None:
        times = np.arange(RECORD_POINTS, dtype=np.float64) * (self.record_s / RECORD_POINTS)
        volts = self.scan(times) if self.scan is not None else np.zeros(RECORD_POINTS)
        self._codes = np.clip(np.rint(volts / VOLTS_PER_CODE) + ZERO_CODE, 0, 255).astype(np.int64)
        self.acquisitions += 1

    def _record(self, dtype: type[np.integer]) -> bytes:
        codes = self._codes if dtype is np.uint8 else self._codes - 128  # a signed record centres the codes on 0
        return codes.astype(dtype).tobytes()

    def _ten_field_preamble(self, arg: str, query: bool) -> str:
        # FORMAT, TYPE, POINTS, COUNT, XINC, XORIGIN, XREF, YINC, then the two families' offsets: Rigol subtracts
        # YORIGIN + YREF from a code, Keysight subtracts YREF and adds YORIGIN (volts).
        x = f"0,0,{RECORD_POINTS},1,{self.record_s / RECORD_POINTS:.6E},0.0E+0,0"
        if self.family == "rigol":
            return f"{x},{VOLTS_PER_CODE:.6E},{ZERO_CODE - 127},127"
        return f"{x},{VOLTS_PER_CODE:.6E},0.0E+0,{ZERO_CODE}"
