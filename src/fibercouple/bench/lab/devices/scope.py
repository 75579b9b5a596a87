"""An oscilloscope through pyvisa (pyvisa-py backend) on a cavity's transmission while its length is scanned.

Each reading is one triggered trace: the scope is armed for a single acquisition, polled until it has stopped, and
its record is fetched as bytes (an IEEE 488.2 block) with the preamble that turns them into volts and seconds. The
three families differ only in their commands (each vendor's programming guide):

==========  ==============================  ==============================  =====================================
family      arm                             done when                       record, scaling
==========  ==============================  ==============================  =====================================
rigol       ``:SING``                       ``:TRIG:STAT?`` is STOP         ``:WAV:DATA?``, ``:WAV:PRE?``
keysight    ``:SINGle``                     ``:OPERegister:CONDition?``     ``:WAVeform:DATA?``,
                                            has the Run bit (8) clear       ``:WAVeform:PREamble?``
tektronix   ``ACQuire:STATE RUN``           ``ACQuire:STATE?`` is 0         ``CURVe?``, ``WFMOutpre:…?``
==========  ==============================  ==============================  =====================================

At start-up the driver sets what a scope left by its last user may have changed, and reads each back: a Tektronix's
headers off (``HEADer OFF``: with them on every reply begins with its header, and ``ACQuire:STATE?`` would never read
as done), the channel, the byte format and the record (``lab.scope.record_points``: Keysight's
``:WAVeform:POINts``, a Tektronix's record length with ``DATa:STARt``/``DATa:STOP`` over all of it, a Rigol's
screen of 1200 points from ``:WAV:STAR 1`` to ``:WAV:STOP 1200``). A setting the scope refuses (``*ESR?`` and its
error queue) is a :class:`DeviceError` that names it. The record's transfer gets a timeout drawn from its size.

The reading the table uses is the mode-matching efficiency found in the trace
(:func:`fibercouple.optics.cavity.matching_from_trace`): a ratio of the trace's own peaks, so it needs no input power.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fibercouple.bench.lab.devices.base import (
    DeviceError,
    DeviceTimeoutError,
    MeterInfo,
    MissingExtraError,
    check_identity,
    check_refusals,
    identity_of,
    open_visa,
    visa_call,
)
from fibercouple.config.lab import ScopeConfig
from fibercouple.optics.cavity import matching_from_trace, trace_peaks

#: How often a scope is asked whether its acquisition has stopped (s).
STATUS_POLL_S = 0.002
#: The samples of a trace the live page is given (a scope's record is 1 200 to millions).
SNAPSHOT_POINTS = 600
#: A Rigol's screen in NORMal mode (points).
RIGOL_SCREEN_POINTS = 1200
#: The slowest transfer of a record assumed (bytes/s, a scope's USB-TMC or LAN link at its worst): a record's
#: query waits the I/O timeout and its bytes at this rate.
SLOWEST_TRANSFER_BYTES_PER_S = 50_000


@dataclass(frozen=True)
class Trace:
    """One acquisition: the time of each sample from the trigger (s) and its voltage (V)."""

    times_s: NDArray[np.float64]
    volts: NDArray[np.float64]


@dataclass(frozen=True)
class Scaling:
    """How a record's raw numbers become seconds and volts: ``t = (i − x_reference)·x_increment + x_origin``."""

    x_increment_s: float
    x_origin_s: float
    x_reference: float
    to_volts: Callable[[NDArray[np.float64]], NDArray[np.float64]]


Query = Callable[[str], str]
Send = Callable[[str], None]


def _numbers(text: str, count: int, what: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{what} answered {text!r}, not {count} numbers") from None
    if len(values) < count:
        raise ValueError(f"{what} answered {text!r}, not {count} numbers")
    return values


def _rigol_scaling(query: Query) -> Scaling:
    # FORMAT, TYPE, POINTS, COUNT, XINC, XORIGIN, XREF, YINC, YORIGIN, YREF: volts = (byte − yorigin − yref)·yinc.
    p = _numbers(query(":WAV:PRE?"), 10, ":WAV:PRE?")
    return Scaling(p[4], p[5], p[6], lambda raw: (raw - p[8] - p[9]) * p[7])


def _keysight_scaling(query: Query) -> Scaling:
    # The same ten fields; volts = (byte − yreference)·yincrement + yorigin.
    p = _numbers(query(":WAVeform:PREamble?"), 10, ":WAVeform:PREamble?")
    return Scaling(p[4], p[5], p[6], lambda raw: (raw - p[9]) * p[7] + p[8])


def _tektronix_scaling(query: Query) -> Scaling:
    x_increment, x_zero, point_offset, y_mult, y_offset, y_zero = (
        _numbers(query(f"WFMOutpre:{field}?"), 1, f"WFMOutpre:{field}?")[0]
        for field in ("XINcr", "XZEro", "PT_Off", "YMUlt", "YOFf", "YZEro")
    )
    return Scaling(x_increment, x_zero, point_offset, lambda raw: (raw - y_offset) * y_mult + y_zero)


def _integer_answer(query: Query, command: str) -> int:
    answer = query(command)
    try:
        return int(float(answer))
    except ValueError:
        raise ValueError(f"{command} answered {answer!r}, not a number of points") from None


def _rigol_record(query: Query, send: Send, points: int) -> int:
    # NORMal mode reads the screen: the whole of it is points 1 to 1200, whatever was left there.
    send(":WAV:STAR 1")
    send(f":WAV:STOP {RIGOL_SCREEN_POINTS}")
    start, stop = _integer_answer(query, ":WAV:STAR?"), _integer_answer(query, ":WAV:STOP?")
    if (start, stop) != (1, RIGOL_SCREEN_POINTS):
        raise ValueError(f"the transfer range reads {start} to {stop}, not the screen's 1 to {RIGOL_SCREEN_POINTS}")
    return RIGOL_SCREEN_POINTS


def _keysight_record(query: Query, send: Send, points: int) -> int:
    # In NORMal points mode the scope decimates the whole record to the points asked for (or the nearest it has).
    send(f":WAVeform:POINts {points}")
    return _integer_answer(query, ":WAVeform:POINts?")


def _tektronix_record(query: Query, send: Send, points: int) -> int:
    # The record length the scope took (it rounds to the lengths it has), then a transfer of all of it.
    send(f"HORizontal:RECOrdlength {points}")
    record = _integer_answer(query, "HORizontal:RECOrdlength?")
    send("DATa:STARt 1")
    send(f"DATa:STOP {record}")
    start, stop = _integer_answer(query, "DATa:STARt?"), _integer_answer(query, "DATa:STOP?")
    if start != 1 or stop < record:
        raise ValueError(f"the transfer range reads {start} to {stop}, not 1 to the record's {record}")
    return record


@dataclass(frozen=True)
class ScopeCommands:
    """One family's commands; ``{ch}`` is the channel's number."""

    opening: tuple[str, ...]  # sent first: a Tektronix's headers off (then read back)
    setup: tuple[str, ...]
    record: Callable[[Query, Send, int], int]  # sets the record and transfer range; returns the points of a trace
    record_setting: str  # what the record's commands set, for a refusal ({points}: lab.scope.record_points)
    errors: str  # the query that reads the error queue, an entry at a time
    arm: tuple[str, ...]
    status: str
    done: Callable[[str], bool]
    data: str
    datatype: str  # struct's code of one sample: B unsigned, b signed
    scaling: Callable[[Query], Scaling]


FAMILIES: dict[str, ScopeCommands] = {
    "rigol": ScopeCommands(
        opening=(),
        setup=(":WAV:SOUR CHAN{ch}", ":WAV:MODE NORM", ":WAV:FORM BYTE"),
        record=_rigol_record,
        record_setting=f"the transfer range of the screen (:WAV:STAR 1, :WAV:STOP {RIGOL_SCREEN_POINTS})",
        errors=":SYST:ERR?",
        arm=(":SING",),
        status=":TRIG:STAT?",
        done=lambda answer: answer.strip().upper() == "STOP",
        data=":WAV:DATA?",
        datatype="B",
        scaling=_rigol_scaling,
    ),
    "keysight": ScopeCommands(
        opening=(),
        record=_keysight_record,
        record_setting="lab.scope.record_points = {points} (:WAVeform:POINts)",
        errors=":SYSTem:ERRor?",
        setup=(
            ":WAVeform:SOURce CHANnel{ch}",
            ":WAVeform:FORMat BYTE",
            ":WAVeform:UNSigned 1",
            ":WAVeform:POINts:MODE NORMal",
        ),
        arm=(":SINGle",),
        status=":OPERegister:CONDition?",
        done=lambda answer: int(float(answer)) & 8 == 0,
        data=":WAVeform:DATA?",
        datatype="B",
        scaling=_keysight_scaling,
    ),
    "tektronix": ScopeCommands(
        opening=("HEADer OFF", "VERBose ON"),
        setup=("DATa:SOUrce CH{ch}", "DATa:ENCdg RIBinary", "DATa:WIDth 1", "ACQuire:STOPAfter SEQuence"),
        record=_tektronix_record,
        record_setting="lab.scope.record_points = {points} (HORizontal:RECOrdlength, DATa:STARt, DATa:STOP)",
        errors="ALLEv?",
        arm=("ACQuire:STATE RUN",),
        status="ACQuire:STATE?",
        done=lambda answer: answer.strip() in ("0", "OFF", "STOP"),
        data="CURVe?",
        datatype="b",
        scaling=_tektronix_scaling,
    ),
}


class VisaScope:
    """The scope on the cavity's transmission, read as the table reads a meter (the ``PowerMeter`` protocol).

    ``read_w`` returns the mode-matching efficiency of one fresh trace (a share, not watts); ``last_trace`` keeps
    that trace for reports and the live page. ``gives_efficiency`` tells the table not to divide by an input power.
    """

    gives_efficiency = True
    kind = "scope"

    def __init__(self, cfg: ScopeConfig, wavelength_nm: float = 1064.0, timeout_s: float = 1.0) -> None:
        try:
            import pyvisa
        except ImportError:
            raise MissingExtraError("pyvisa and pyvisa-py") from None
        self.cfg = cfg
        self.commands = FAMILIES[cfg.family]
        self.label = f"scope ({cfg.expected_model} {cfg.serial})"
        self.wavelength_nm = wavelength_nm  # what the config says: a scope is not told
        self.reading_query = f"a trace of channel {cfg.channel} ({self.commands.data})"
        self.last_trace: Trace | None = None
        self.points = 0  # the points of a trace, as the scope reads them back at start-up
        self._timeout_s = timeout_s
        self._visa_error = pyvisa.errors.VisaIOError
        self._inst: Any = open_visa(self.label, cfg.resource, timeout_s)
        try:
            info = self.info()
            check_identity(self.label, info.serial, info.model, cfg.serial, cfg.expected_model)
            self._send("*CLS")
            self._open_headers_off()
            setup = [command.format(ch=cfg.channel) for command in self.commands.setup]
            for command in setup:
                self._send(command)
            check_refusals(self.label, self._query, f"its set-up ({'; '.join(setup)})", self.commands.errors)
            record = self.commands.record
            self.points = self._io("the record", lambda: record(self._query, self._send, cfg.record_points))
            record_setting = self.commands.record_setting.format(points=cfg.record_points)
            check_refusals(self.label, self._query, record_setting, self.commands.errors)
        except Exception:
            self.close()
            raise

    def _open_headers_off(self) -> None:
        """A Tektronix's headers off, read back: with them on no reply would parse."""
        for command in self.commands.opening:
            self._send(command)
        if self.commands.opening:
            answer = self._query("HEADer?")
            if answer.strip().upper() not in ("0", "OFF"):
                raise DeviceError(self.label, f"HEADer OFF was not taken: HEADer? answers {answer!r}")

    @property
    def transfer_timeout_s(self) -> float:
        """How long a record's query may take: the I/O timeout and its bytes over the slowest link assumed."""
        return self._timeout_s + max(self.points, 1) / SLOWEST_TRANSFER_BYTES_PER_S

    def _send(self, command: str) -> None:
        self._io(command, lambda: self._inst.write(command))

    def _query(self, command: str) -> str:
        return str(self._io(command, lambda: self._inst.query(command))).strip()

    def _io(self, command: str, call: Callable[[], Any]) -> Any:
        return visa_call(self.label, command, call, self._visa_error)

    def info(self) -> MeterInfo:
        """Vendor, model, serial number and firmware, from ``*IDN?``."""
        return identity_of(self.label, self._query("*IDN?"))

    def acquire(self) -> Trace:
        """Arm a single acquisition, wait until it has stopped (``acquire_timeout_s``), fetch it in volts."""
        for command in self.commands.arm:
            self._send(command)
        deadline = time.monotonic() + self.cfg.acquire_timeout_s
        while True:
            answer = self._query(self.commands.status)
            try:
                done = self.commands.done(answer)
            except ValueError:
                raise DeviceError(self.label, f"{self.commands.status} answered {answer!r}") from None
            if done:
                break
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(
                    self.label,
                    f"no trace within lab.scope.acquire_timeout_s={self.cfg.acquire_timeout_s:g} s: is the cavity's "
                    "ramp running and the trigger set on it?",
                )
            time.sleep(STATUS_POLL_S)
        scaling = self._io("the preamble", lambda: self.commands.scaling(self._query))
        raw = self._io(self.commands.data, self._fetch_record)
        samples = np.asarray(raw, dtype=np.float64)
        if samples.size < 3:
            raise DeviceError(self.label, f"{self.commands.data} gave {samples.size} samples, not a trace")
        index = np.arange(samples.size, dtype=np.float64)
        trace = Trace(
            (index - scaling.x_reference) * scaling.x_increment_s + scaling.x_origin_s, scaling.to_volts(samples)
        )
        self.last_trace = trace
        return trace

    def _fetch_record(self) -> Any:
        """The record's bytes (an IEEE block), under a timeout that its size needs."""
        shorter = self._inst.timeout
        self._inst.timeout = int(self.transfer_timeout_s * 1000)
        try:
            return self._inst.query_binary_values(
                self.commands.data, datatype=self.commands.datatype, container=np.array, header_fmt="ieee"
            )
        finally:
            self._inst.timeout = shorter

    def matching(self, trace: Trace) -> float:
        """The mode-matching efficiency in ``trace``: HG00's peak over every mode's (0 when HG00 shows none)."""
        detuning = self.cfg.detuning_fsr(trace.times_s)
        return matching_from_trace(
            detuning, trace.volts, self.cfg.finesse, self.cfg.floor_v, tolerance_fsr=self.cfg.hg00_tolerance_fsr
        )

    def snapshot(self, points: int = SNAPSHOT_POINTS) -> dict[str, Any] | None:
        """The last trace for the live page, or None before the first.

        Its detuning (FSR) and volts in at most ``points`` samples, each the highest of its stretch (so that no peak
        is lost), the peaks the reading found and its mode-matching.
        """
        trace = self.last_trace
        if trace is None:
            return None
        detuning = self.cfg.detuning_fsr(trace.times_s)
        peaks, heights = trace_peaks(detuning, trace.volts, self.cfg.finesse, self.cfg.floor_v)
        stretch = max(1, -(-len(detuning) // points))
        shown = len(detuning) // stretch * stretch
        return {
            "detuning_fsr": [round(float(d), 5) for d in detuning[:shown:stretch]],
            "volts": [round(float(v), 5) for v in trace.volts[:shown].reshape(-1, stretch).max(axis=1)],
            "peaks": [[round(float(detuning[k]), 5), round(float(h), 5)] for k, h in zip(peaks, heights, strict=True)],
            "matching": self.matching(trace),
        }

    def read_w(self) -> float:
        """The mode-matching efficiency of a fresh trace (the table's reading; not watts)."""
        return self.matching(self.acquire())

    def close(self) -> None:
        """Release the connection; never raises."""
        with contextlib.suppress(Exception):  # closing must never mask the error that led here
            self._inst.close()
