"""A wire-level emulator of a Thorlabs PM100/PM160 power meter (SCPI over a loopback TCP socket).

pyvisa-py reaches it as ``TCPIP::127.0.0.1::PORT::SOCKET``. Headers are matched as SCPI does: short or long forms
(``MEAS`` / ``MEASure``), any case, optional nodes. An unknown header goes to the error queue (``SYST:ERR?``),
sets bit 5 of ``*ESR?`` and gets no reply, so a query times out as on the instrument. A wavelength outside the
sensor's range (an S120C's 400–1100 nm) is refused as the meter does: −222 "Data out of range" in the error queue,
bit 4 of ``*ESR?``, the old wavelength kept. Besides what the table's driver sends it answers the queries a client
of the meter's own command set asks (``SYST:VERS?``, ``SENS:POW:UNIT?``, the wavelength's ``MINimum``/``MAXimum``).
Faults: the laser off, an over-range reading (≈ 9.9e37), NaN, and dropped replies.
"""

from __future__ import annotations

import math
import re
import socket
import socketserver
from collections.abc import Callable
from dataclasses import dataclass, field

from fibercouple.bench.emulators.loopback import serve, shut

OVER_RANGE_READING = 9.9e37
#: SCPI's error codes: an argument out of the instrument's range, an argument it cannot read.
DATA_OUT_OF_RANGE, ILLEGAL_PARAMETER = (-222, "Data out of range"), (-224, "Illegal parameter value")
#: ``*ESR?``'s bits: an execution error (a refused value), a command error (an unknown header).
ESR_EXECUTION_ERROR, ESR_COMMAND_ERROR = 0x10, 0x20


def _limit(argument: str) -> str | None:
    """``MIN``/``MINimum`` → "MIN", ``MAX``/``MAXimum`` → "MAX", anything else None (SCPI's numeric keywords)."""
    word = argument.strip().upper()
    if word in ("MIN", "MINIMUM"):
        return "MIN"
    if word in ("MAX", "MAXIMUM"):
        return "MAX"
    return None


def _mnemonic(long_form: str) -> str:
    """``MEASure`` → a regex matching MEAS or MEASURE, in any case."""
    short = "".join(c for c in long_form if c.isupper() or c.isdigit() or c in "*?_")
    rest = long_form[len(short) :]
    return re.escape(short) + (f"(?:{re.escape(rest)})?" if rest else "")


def _header_regex(pattern: str) -> re.Pattern[str]:
    """``[SENSe:]CORRection:WAVelength`` → a case-insensitive regex; ``[...]`` are optional nodes."""
    out = "^:?"
    for optional, node in re.findall(r"(\[)?:?([A-Za-z*][A-Za-z0-9_]*)\]?", pattern):
        piece = _mnemonic(node)
        out += f"(?::?{piece})?" if optional else f":?{piece}"
    return re.compile(out + r"(\?)?$", re.IGNORECASE)


@dataclass
class MeterFaults:
    """Faults to inject into an emulated meter: NaN, over-range, dropped replies."""

    over_range: bool = False
    nan: bool = False
    drop_replies: int = 0


@dataclass
class PM160Emulator:
    """One meter whose reading comes from ``read_power_w`` (the shared table's fiber or reference power)."""

    serial: str
    read_power_w: Callable[[], float]
    model: str = "PM160"
    port: int = 0
    host: str = "127.0.0.1"
    faults: MeterFaults = field(default_factory=MeterFaults)
    received: list[str] = field(default_factory=list)
    #: called as each client connects (the emulated table starts its fault clock at the first).
    on_connect: Callable[[], None] | None = None
    #: the wavelengths the sensor is calibrated for (nm): an S120C's.
    sensor_range_nm: tuple[float, float] = (400.0, 1100.0)

    def __post_init__(self) -> None:
        self.wavelength_nm = 1064.0
        self.power_unit = "W"
        self.average_count = 1
        self.auto_range = True
        self.errors: list[tuple[int, str]] = []
        self.esr = 0
        self._server: socketserver.ThreadingTCPServer | None = None
        self._commands: list[tuple[re.Pattern[str], Callable[[str, bool], str | bytes | None]]] = [
            (_header_regex("*IDN"), lambda arg, q: f"Thorlabs,{self.model},{self.serial},1.5.0"),
            (_header_regex("*CLS"), self._clear),
            (_header_regex("*ESR"), self._read_esr),
            (_header_regex("*RST"), lambda arg, q: None),
            (_header_regex("SYSTem:ERRor[:NEXT]"), self._next_error),
            (_header_regex("SYSTem:VERSion"), lambda arg, q: "1999.0" if q else None),
            (_header_regex("[SENSe:]POWer[:DC]:UNIT"), self._unit),
            (_header_regex("SYSTem:SENSor:IDN"), lambda arg, q: f"S120C,{self.serial}-S,0,1,18,289"),
            (_header_regex("MEASure[:SCALar][:POWer]"), self._measure),
            (_header_regex("READ"), self._measure),
            (_header_regex("FETCh"), self._measure),
            (_header_regex("INITiate[:IMMediate]"), lambda arg, q: None),
            (_header_regex("CONFigure[:SCALar][:POWer]"), lambda arg, q: "POW" if q else None),
            (_header_regex("[SENSe:]CORRection:WAVelength"), self._wavelength),
            (_header_regex("[SENSe:]AVERage[:COUNt]"), self._average),
            (_header_regex("[SENSe:]POWer[:DC]:RANGe:AUTO"), self._auto_range),
            (_header_regex("[SENSe:]POWer[:DC]:RANGe[:UPPer]"), lambda arg, q: "1.000000E-02" if q else None),
        ]

    # -- server ------------------------------------------------------------------------------------------------
    def start(self) -> int:
        """Listen on loopback; returns the port."""
        self._server = serve(self.host, self.port, self._serve, f"scpi-{self.serial}")
        self.port = self._server.server_address[1]
        return self.port

    def _serve(self, sock: socket.socket) -> None:
        """Answer one connection: lines of ``;``-separated commands, one reply line per query."""
        if self.on_connect is not None:
            self.on_connect()
        with sock.makefile("rb") as rfile, sock.makefile("wb") as wfile:
            for raw in rfile:
                line = raw.decode(errors="replace").strip()
                for command in filter(None, (c.strip() for c in line.split(";"))):
                    reply = self.handle(command)
                    if reply is not None and self.faults.drop_replies > 0:
                        self.faults.drop_replies -= 1
                    elif reply is not None:
                        try:
                            wfile.write((reply.encode() if isinstance(reply, str) else reply) + b"\n")
                            wfile.flush()
                        except OSError:
                            return

    @property
    def resource(self) -> str:
        """The VISA resource string that reaches this meter."""
        return f"TCPIP::{self.host}::{self.port}::SOCKET"

    def close(self) -> None:
        """Stop listening and close every connection."""
        shut(self._server)
        self._server = None

    # -- SCPI --------------------------------------------------------------------------------------------------
    def handle(self, command: str) -> str | bytes | None:
        """The reply to one command (None: no reply; bytes: a binary block)."""
        self.received.append(command)
        header, _, argument = command.partition(" ")
        for regex, action in self._commands:
            match = regex.match(header)
            if match:
                return action(argument.strip(), match.group(1) == "?")
        self._refuse((-113, "Undefined header"), ESR_COMMAND_ERROR)
        return None

    def _clear(self, arg: str, query: bool) -> None:
        self.errors.clear()
        self.esr = 0

    def _read_esr(self, arg: str, query: bool) -> str:
        value, self.esr = self.esr, 0
        return str(value)

    def _next_error(self, arg: str, query: bool) -> str:
        code, text = self.errors.pop(0) if self.errors else (0, "No error")
        return f'{code},"{text}"'

    def _measure(self, arg: str, query: bool) -> str | None:
        if not query:
            return None
        if self.faults.over_range:
            return f"{OVER_RANGE_READING:.6E}"
        if self.faults.nan:
            return "NAN"
        value = self.read_power_w()
        if math.isnan(value):
            return "NAN"
        if self.power_unit == "DBM":  # dBm of 1 mW; no light is the meter's floor, not −inf
            return f"{10 * math.log10(max(value, 1e-12) / 1e-3):.6E}"
        return f"{value:.9E}"

    def _refuse(self, error: tuple[int, str], esr_bit: int) -> None:
        self.errors.append(error)
        self.esr |= esr_bit

    def _wavelength(self, arg: str, query: bool) -> str | None:
        low, high = self.sensor_range_nm
        limit = _limit(arg)
        if query:
            value = {"MIN": low, "MAX": high}.get(limit or "", self.wavelength_nm)
            return f"{value:.6E}"
        if limit is not None:
            self.wavelength_nm = low if limit == "MIN" else high
            return None
        try:
            value = float(arg.strip().upper().removesuffix("NM"))
        except ValueError:
            self._refuse(ILLEGAL_PARAMETER, ESR_COMMAND_ERROR)
            return None
        if not (math.isfinite(value) and low <= value <= high):
            self._refuse(DATA_OUT_OF_RANGE, ESR_EXECUTION_ERROR)  # the meter keeps the wavelength it had
            return None
        self.wavelength_nm = value
        return None

    def _unit(self, arg: str, query: bool) -> str | None:
        if query:
            return self.power_unit
        if arg.strip().upper() in ("W", "DBM"):
            self.power_unit = "W" if arg.strip().upper() == "W" else "DBM"
        else:
            self._refuse(ILLEGAL_PARAMETER, ESR_COMMAND_ERROR)
        return None

    def _average(self, arg: str, query: bool) -> str | None:
        if query:
            return str(self.average_count)
        self.average_count = max(1, int(float(arg)))
        return None

    def _auto_range(self, arg: str, query: bool) -> str | None:
        if query:
            return "1" if self.auto_range else "0"
        self.auto_range = arg.upper() in ("ON", "1")
        return None


@dataclass
class DMMEmulator(PM160Emulator):
    """A digital multimeter reading a photodiode's voltage (``MEAS:VOLT:DC?``): power × ``volts_per_w``.

    Above ``saturation_v`` (the photodiode's or the range's limit) it answers the SCPI over-range value, as a DMM does.
    """

    model: str = "34461A"
    volts_per_w: float = 1000.0
    saturation_v: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.nplc = 1.0
        self._commands = [
            (_header_regex("*IDN"), lambda arg, q: f"Keysight Technologies,{self.model},{self.serial},A.02.14"),
            *[c for c in self._commands if c[0].pattern != _header_regex("*IDN").pattern],
            (_header_regex("MEASure:VOLTage[:DC]"), self._measure_volts),
            (_header_regex("CONFigure:VOLTage[:DC]"), lambda arg, q: None),
            (_header_regex("[SENSe:]VOLTage[:DC]:NPLC"), self._nplc),
        ]

    def _measure_volts(self, arg: str, query: bool) -> str | None:
        reading = self._measure(arg, query)
        if reading is None or self.faults.over_range or self.faults.nan:
            return reading
        volts = float(reading) * self.volts_per_w
        return f"{OVER_RANGE_READING:.8E}" if volts > self.saturation_v else f"{volts:.8E}"

    def _nplc(self, arg: str, query: bool) -> str | None:
        if query:
            return f"{self.nplc:.6E}"
        self.nplc = float(arg)
        return None
