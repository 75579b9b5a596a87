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

from fibercouple.bench.emulators.scpi import ESR_EXECUTION_ERROR, PM160Emulator, _header_regex
from fibercouple.bench.emulators.table import EmulatedTable
from fibercouple.optics.cavity import CavityCoupling, bowed

#: What each family answers to *IDN? (vendor, then firmware), as its instruments do.
IDENTITY = {
    "rigol": ("RIGOL TECHNOLOGIES", "00.04.04.SP4"),
    "keysight": ("KEYSIGHT TECHNOLOGIES", "02.12.2021071625"),
    "tektronix": ("TEKTRONIX", "CF:91.1CT FV:v1.2.1"),
}
#: A Rigol's screen in NORMal mode: the points ``:WAV:DATA?`` gives at most, whatever the memory depth.
SCREEN_POINTS = 1200
#: The record each family starts with, as a scope left by its last user may be: Keysight's ``:WAVeform:POINts``
#: default, a Tektronix record of 10 000 points (its DATa:STOP the same).
DEFAULT_POINTS = {"rigol": SCREEN_POINTS, "keysight": 1000, "tektronix": 10_000}
#: The longest record a family transfers here (points): a Keysight's NORMal points, a Tektronix record.
MAX_POINTS = {"rigol": SCREEN_POINTS, "keysight": 62_500, "tektronix": 1_000_000}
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


Handler = Callable[[str, bool], str | bytes | None]


def _long_header(pattern: str) -> str:
    """``WFMOutpre:XINcr`` → ``:WFMOUTPRE:XINCR``, the header a Tektronix scope puts before a reply (VERBose on)."""
    return ":" + pattern.replace("[", "").replace("]", "").upper()


def _short_header(pattern: str) -> str:
    """``WFMOutpre:XINcr`` → ``:WFMO:XIN``, the header with VERBose off: each node's short form."""
    nodes = pattern.replace("[", "").replace("]", "").split(":")
    return ":" + ":".join("".join(c for c in n if c.isupper() or c.isdigit() or c == "_") for n in nodes)


@dataclass
class ScopeEmulator(PM160Emulator):
    """One scope of ``family`` whose channel shows ``scan`` over a record of ``record_s`` seconds.

    As its programming guide says, each family has the settings a client sets and reads back (source, format,
    the record's points and the transfer range, a Tektronix's HEADer and VERBose), refuses a value out of range
    (``*ESR?`` bit 4 and an entry in its error queue: ``:SYST:ERR?``, a Tektronix's ``ALLEv?``), and answers the
    queries and commands other clients use (``:RUN``/``:STOP``, ``:DIGitize``, ``WFMOutpre?``). A Tektronix starts
    with headers on, as one does after a reset: every reply then begins with its header (``:ACQUIRE:STATE 0``).
    """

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
        self._running = False
        self.points = DEFAULT_POINTS[self.family]  # the record's points (a Rigol's screen)
        self.start_point, self.stop_point = 1, self.points  # the transfer range, 1-based and inclusive
        self.header = self.family == "tektronix"
        self.verbose = True
        self.settings: dict[str, str] = self._default_settings()
        self._codes = np.full(self.points, ZERO_CODE, dtype=np.int64)  # a flat 0 V until the first acquisition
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

    def _default_settings(self) -> dict[str, str]:
        if self.family == "rigol":
            return {"source": "CHAN1", "mode": "NORM", "format": "BYTE"}
        if self.family == "keysight":
            return {"source": "CHAN1", "format": "BYTE", "unsigned": "1", "points_mode": "NORM"}
        return {"source": "CH1", "encoding": "RIBINARY", "width": "1", "stop_after": "RUNSTOP"}

    # -- the settings ------------------------------------------------------------------------------------------
    def _setting(self, key: str, allowed: tuple[str, ...]) -> Handler:
        """A setting a client sets and reads back; a value outside ``allowed`` (their short forms) is refused."""

        def handle(arg: str, query: bool) -> str | None:
            if query:
                return self.settings[key]
            value = arg.strip().upper()
            match = next((a for a in allowed if _same(value, a)), None)
            if match is None:
                self._refuse((-224, "Illegal parameter value"), ESR_EXECUTION_ERROR)
            else:
                self.settings[key] = match
            return None

        return handle

    def _number(self, get: Callable[[], int], put: Callable[[int], None], low: int, high: Callable[[], int]) -> Handler:
        """An integer setting in [low, high()]; a value out of it is refused (−222) and the old one kept."""

        def handle(arg: str, query: bool) -> str | None:
            if query:
                return str(get())
            try:
                value = int(float(arg))
            except ValueError:
                self._refuse((-224, "Illegal parameter value"), ESR_EXECUTION_ERROR)
                return None
            if not low <= value <= high():
                self._refuse((-222, "Data out of range"), ESR_EXECUTION_ERROR)
                return None
            put(value)
            return None

        return handle

    def _set_points(self, points: int) -> None:
        self.points = points
        self._codes = np.full(points, ZERO_CODE, dtype=np.int64)

    def _set_start(self, value: int) -> None:
        self.start_point = value

    def _set_stop(self, value: int) -> None:
        self.stop_point = value

    def _switch(self, attribute: str) -> Handler:
        """HEADer or VERBose: ON/OFF or 1/0, read back as 1/0."""

        def handle(arg: str, query: bool) -> str | None:
            if query:
                return "1" if getattr(self, attribute) else "0"
            value = arg.strip().upper()
            if value not in ("ON", "OFF", "1", "0"):
                self._refuse((-224, "Illegal parameter value"), ESR_EXECUTION_ERROR)
            else:
                setattr(self, attribute, value in ("ON", "1"))
            return None

        return handle

    def _family_commands(self) -> list[tuple[re.Pattern[str], Handler]]:
        def answer(running: str, stopped: str) -> Handler:
            return lambda arg, q: stopped if self._stopped() else running

        def channels(prefix: str) -> tuple[str, ...]:
            return tuple(f"{prefix}{n}" for n in range(1, 5))

        if self.family == "rigol":
            screen = lambda: SCREEN_POINTS  # noqa: E731 - NORMal mode reads the screen
            return [
                (_header_regex(":WAVeform:SOURce"), self._setting("source", channels("CHAN"))),
                (_header_regex(":WAVeform:MODE"), self._setting("mode", ("NORM", "MAX", "RAW"))),
                (_header_regex(":WAVeform:FORMat"), self._setting("format", ("BYTE", "WORD", "ASC"))),
                (_header_regex(":WAVeform:STARt"), self._number(lambda: self.start_point, self._set_start, 1, screen)),
                (_header_regex(":WAVeform:STOP"), self._number(lambda: self.stop_point, self._set_stop, 1, screen)),
                (_header_regex(":SINGle"), self._arm),
                (_header_regex(":RUN"), self._run),
                (_header_regex(":STOP"), self._halt),
                (
                    _header_regex(":TRIGger:STATus"),
                    lambda arg, q: "RUN" if self._running else answer("WAIT", "STOP")(arg, q),
                ),
                (_header_regex(":WAVeform:PREamble"), self._ten_field_preamble),
                (_header_regex(":WAVeform:DATA"), lambda arg, q: _block(self._record(np.uint8), 9)),
            ]
        if self.family == "keysight":
            most = lambda: MAX_POINTS["keysight"]  # noqa: E731
            return [
                (_header_regex(":WAVeform:SOURce"), self._setting("source", channels("CHAN"))),
                (_header_regex(":WAVeform:FORMat"), self._setting("format", ("BYTE", "WORD", "ASC"))),
                (_header_regex(":WAVeform:UNSigned"), self._setting("unsigned", ("1", "0"))),
                (_header_regex(":WAVeform:POINts:MODE"), self._setting("points_mode", ("NORM", "MAX", "RAW"))),
                (_header_regex(":WAVeform:POINts"), self._number(lambda: self.points, self._set_points, 100, most)),
                (_header_regex(":SINGle"), self._arm),
                (_header_regex(":RUN"), self._run),
                (_header_regex(":STOP"), self._halt),
                (_header_regex(":DIGitize"), self._digitize),
                (
                    _header_regex(":OPERegister:CONDition"),
                    lambda arg, q: "+8" if self._running else answer("+8", "+0")(arg, q),
                ),
                (_header_regex(":WAVeform:PREamble"), self._ten_field_preamble),
                (_header_regex(":WAVeform:DATA"), lambda arg, q: _block(self._record(np.uint8), 8)),
            ]
        most = lambda: MAX_POINTS["tektronix"]  # noqa: E731
        record = lambda: self.points  # noqa: E731
        tek: list[tuple[str, Handler]] = [
            ("HEADer", self._switch("header")),
            ("VERBose", self._switch("verbose")),
            ("DATa:SOUrce:AVAILable", lambda arg, q: ",".join(channels("CH")) if q else None),
            ("DATa:SOUrce", self._setting("source", channels("CH"))),
            ("DATa:ENCdg", self._setting("encoding", ("RIBINARY", "RPBINARY", "ASCII"))),
            ("DATa:WIDth", self._setting("width", ("1", "2"))),
            ("DATa:STARt", self._number(lambda: self.start_point, self._set_start, 1, most)),
            ("DATa:STOP", self._number(lambda: self.stop_point, self._set_stop, 1, most)),
            ("HORizontal:RECOrdlength", self._number(record, self._set_points, 100, most)),
            ("ACQuire:STOPAfter", self._setting("stop_after", ("SEQUENCE", "RUNSTOP"))),
            ("ACQuire:STATE", lambda arg, q: ("0" if self._stopped() else "1") if q else self._tek_state(arg)),
            ("ALLEv", lambda arg, q: self._all_events() if q else None),
            ("WFMOutpre:NR_Pt", lambda arg, q: str(self._transferred()) if q else None),
            *(
                (f"WFMOutpre:{name}", lambda arg, q, f=f: f() if q else None)
                for name, f in self._tek_preamble().items()
            ),
            ("WFMOutpre", lambda arg, q: self._tek_whole_preamble() if q else None),
            ("CURVe", lambda arg, q: self._curve() if q else None),
        ]
        return [(_header_regex(pattern), self._with_header(pattern, handler)) for pattern, handler in tek]

    def _with_header(self, pattern: str, handler: Handler) -> Handler:
        """A Tektronix reply behind its header while HEADer is on (long with VERBose on, short with it off)."""

        def handle(arg: str, query: bool) -> str | bytes | None:
            reply = handler(arg, query)
            if reply is None or not (self.header and query):
                return reply
            head = (_long_header(pattern) if self.verbose else _short_header(pattern)) + " "
            return head.encode() + reply if isinstance(reply, bytes) else head + reply

        return handle

    def _tek_preamble(self) -> dict[str, Callable[[], str]]:
        return {
            "XINcr": lambda: f"{self.record_s / self.points:.6E}",
            "XZEro": lambda: f"{(self.start_point - 1) * self.record_s / self.points:.6E}",
            "PT_Off": lambda: "0",
            "YMUlt": lambda: f"{VOLTS_PER_CODE:.6E}",
            "YOFf": lambda: f"{ZERO_CODE - 128:.6E}",
            "YZEro": lambda: "0.0E+0",
        }

    def _tek_whole_preamble(self) -> str:
        # WFMOutpre? answers every field, separated by semicolons (BYT_NR, BIT_NR, ENCDG, BN_FMT, BYT_OR, WFID,
        # NR_PT, PT_FMT, XUNIT, XINCR, XZERO, PT_OFF, YUNIT, YMULT, YOFF, YZERO).
        p = {name: f() for name, f in self._tek_preamble().items()}
        wfid = f'"Ch{self.settings["source"][-1]}, DC coupling, 8-bit"'
        return ";".join(["1", "8", "BIN", "RI", "MSB", wfid, str(self._transferred()), "Y", '"s"', p["XINcr"],
                         p["XZEro"], p["PT_Off"], '"V"', p["YMUlt"], p["YOFf"], p["YZEro"]])  # fmt: skip

    def _curve(self) -> str | bytes:
        """CURVe?: the record as a binary block, or with DATa:ENCdg ASCii as comma-separated codes."""
        if self.settings["encoding"] == "ASCII":
            return ",".join(str(int(c)) for c in np.frombuffer(self._record(np.int8), dtype=np.int8))
        return _block(self._record(np.int8))

    def _all_events(self) -> str:
        if not self.errors:
            return '0,"No events to report - queue empty"'
        events, self.errors = self.errors, []
        return ",".join(f'{code},"{text}"' for code, text in events)

    def _tek_state(self, arg: str) -> None:
        value = arg.strip().upper()
        if value in ("RUN", "ON", "1"):
            self._arm()
        elif value in ("STOP", "OFF", "0"):
            self._armed_at = None
        else:
            self._refuse((-224, "Illegal parameter value"), ESR_EXECUTION_ERROR)

    # -- acquiring ---------------------------------------------------------------------------------------------
    def _arm(self, arg: str = "", query: bool = False) -> None:
        self._running = False
        self._armed_at = time.monotonic()
        return None

    def _run(self, arg: str = "", query: bool = False) -> None:
        """``:RUN``: acquire continuously until ``:STOP`` or ``:SINGle``."""
        self._armed_at = None
        self._running = True
        return None

    def _halt(self, arg: str = "", query: bool = False) -> None:
        """``:STOP``: a running scope stops with the record of its last acquisition."""
        if self._running:
            self._capture()
        self._running = False
        self._armed_at = None
        return None

    def _digitize(self, arg: str = "", query: bool = False) -> None:
        """``:DIGitize``: one acquisition, done when the command returns (Keysight's blocking acquire)."""
        self._running = False
        self._armed_at = None
        if not self.stalled:
            self._capture()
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
        times = np.arange(self.points, dtype=np.float64) * (self.record_s / self.points)
        volts = self.scan(times) if self.scan is not None else np.zeros(self.points)
        self._codes = np.clip(np.rint(volts / VOLTS_PER_CODE) + ZERO_CODE, 0, 255).astype(np.int64)
        self.acquisitions += 1

    def _range(self) -> slice:
        """The points a transfer gives: a Keysight's whole record, a Rigol's or Tektronix's start to stop."""
        if self.family == "keysight":
            return slice(0, self.points)
        start = min(self.start_point, self.points) - 1
        return slice(start, max(start + 1, min(self.stop_point, self.points)))

    def _transferred(self) -> int:
        return len(range(*self._range().indices(self.points)))

    def _record(self, dtype: type[np.integer]) -> bytes:
        codes = self._codes[self._range()]
        codes = codes if dtype is np.uint8 else codes - 128  # a signed record centres the codes on 0
        return codes.astype(dtype).tobytes()

    def _ten_field_preamble(self, arg: str, query: bool) -> str:
        # FORMAT, TYPE, POINTS, COUNT, XINC, XORIGIN, XREF, YINC, then the two families' offsets: Rigol subtracts
        # YORIGIN + YREF from a code, Keysight subtracts YREF and adds YORIGIN (volts).
        increment = self.record_s / self.points
        origin = (self._range().start or 0) * increment
        x = f"0,0,{self._transferred()},1,{increment:.6E},{origin:.6E},0"
        if self.family == "rigol":
            return f"{x},{VOLTS_PER_CODE:.6E},{ZERO_CODE - 127},127"
        return f"{x},{VOLTS_PER_CODE:.6E},0.0E+0,{ZERO_CODE}"


#: The short forms of the long keywords the settings store (SCPI reads a keyword from its short form on).
SHORT_FORMS = {"RIBINARY": "RIB", "RPBINARY": "RPB", "SEQUENCE": "SEQ", "RUNSTOP": "RUNST", "ASCII": "ASC"}


def _same(value: str, allowed: str) -> bool:
    """Whether ``value`` names ``allowed`` as SCPI reads a keyword.

    ``CHANnel1`` is CHAN1, ``NORMal`` NORM, ``RIB`` RIBINARY: its short form or more of it, or the long form of a
    short keyword.
    """
    value = value.replace("CHANNEL", "CHAN")
    short = SHORT_FORMS.get(allowed, allowed)
    if value == allowed or (allowed.startswith(value) and len(value) >= len(short)):
        return True
    return allowed.isalpha() and value.isalpha() and value.startswith(allowed)
