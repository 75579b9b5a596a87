"""A wire-level emulator of a New Focus Picomotor 8742 controller: its ASCII command set over loopback TCP.

pylablib's ``Newport.Picomotor8742`` reaches it on its Ethernet path (``"127.0.0.1:PORT"``). It answers what that
driver sends — ``*IDN?``, ``xxTP?``, ``xxPRnn``, ``xxPAnn``, ``xxMD?``, ``xxST``, ``AB``, ``xxVA``/``xxAC`` (set and
query), ``xxQM?``, ``xxDH``, ``TB?``, ``SA?``, ``SC?``, ``SD?`` — with ``;``-separated commands on a line and an
optional ``n>`` address: this controller's (``address``) or one daisy-chained behind it on RS-485 (``chained``, which
answer through its connection, as on the table). As the user's manual says: a command ends at a carriage return or a
line feed; the replies of several queries on one line are separated by ``"; "``; a motor moves at ``VA`` steps/s,
1–2000 for a standard Picomotor (``QM?`` 3) and 1–1750 for a tiny one (2), 2000 by default; a bare ``ST`` stops
every motor; a command it does not know is ``6, COMMAND DOES NOT EXIST``, a value out of range ``7, PARAMETER OUT OF
RANGE``, and a move while a motor moves (this one included: a ``PR`` does not retarget) ``x05, MOTION IN
PROGRESS`` in its error queue (``TB?``), each with no reply and nothing done. ``*IDN?`` answers in the form of the
firmware it is given (``firmware``: v2.2's serial number bare, v1.9's behind ``SN``). Faults as the Kinesis
emulators': dropped replies, or a frozen controller (a chained one answers nothing then; the one at the connection,
nothing for the whole chain).
"""

from __future__ import annotations

import contextlib
import re
import socket
import socketserver
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fibercouple.bench.emulators.apt import Faults
from fibercouple.bench.emulators.loopback import serve, shut
from fibercouple.bench.emulators.table import EmulatedAxis, EmulatedTable

COMMAND = re.compile(r"^(?:(\d+)>)?\s*(\d*)\s*([A-Za-z*]{2,4})(\?)?\s*(\S*)$")
#: The mnemonics this emulator knows (the manual's motion, status and set-up commands that the table can use).
KNOWN = {"*IDN", "SA", "SC", "SD", "TB", "AB", "TP", "MD", "VA", "AC", "QM", "ST", "DH", "PR", "PA"}
#: ``QM?``'s codes: a tiny Picomotor and a standard one; and the highest step rate of each (steps/s).
TINY_MOTOR, STANDARD_MOTOR = 2, 3
MAX_STEP_RATE = {TINY_MOTOR: 1750, STANDARD_MOTOR: 2000}
#: The largest acceleration ``AC`` takes (steps/s²).
MAX_ACCELERATION = 200_000


@dataclass
class Picomotor8742Emulator:
    """One 8742 whose motors 1, 2, … drive the axes ``axes`` of ``table`` (up to four).

    :param serial: the serial number it reports (the last word of ``*IDN?``).
    """

    serial: str
    table: EmulatedTable
    axes: list[int]
    port: int = 0
    host: str = "127.0.0.1"
    faults: Faults = field(default_factory=Faults)
    received: list[str] = field(default_factory=list)
    #: called as each client connects (the emulated table starts its fault clock at the first).
    on_connect: Callable[[], None] | None = None
    #: its RS-485 address, and the controllers daisy-chained behind it (they have no connection of their own).
    address: int = 1
    chained: list[Picomotor8742Emulator] = field(default_factory=list)
    #: the controller whose connection it answers through, when it is chained behind one.
    link: Picomotor8742Emulator | None = None
    #: the firmware whose ``*IDN?`` form it answers in: ``v2.2 08/01/13`` (serial bare) or ``v1.9 …`` (``SN`` + serial).
    firmware: str = "v2.2 08/01/13"
    #: the motors' kind (``QM?``): STANDARD_MOTOR or TINY_MOTOR.
    motor_type: int = STANDARD_MOTOR

    def __post_init__(self) -> None:
        if not 1 <= len(self.axes) <= 4:
            raise ValueError(f"an 8742 drives 1 to 4 axes, not {len(self.axes)}")
        self.errors: list[tuple[int, str]] = []
        #: when (monotonic s) a stop came: each ST or AB.
        self.stop_times: list[float] = []
        self._acceleration = {motor: 100_000 for motor in range(1, 5)}
        self._server: socketserver.ThreadingTCPServer | None = None

    # -- server ------------------------------------------------------------------------------------------------
    def start(self) -> int:
        """Listen on loopback; returns the port."""
        self._server = serve(self.host, self.port, self._serve, f"8742-{self.serial}")
        self.port = self._server.server_address[1]
        return self.port

    @property
    def url(self) -> str:
        """The address pylablib reaches it at (``127.0.0.1:PORT``, its Ethernet path; a chained one, its link's)."""
        return self.link.url if self.link is not None else f"{self.host}:{self.port}"

    def close(self) -> None:
        """Stop listening and cut every connection."""
        shut(self._server)
        self._server = None

    def _serve(self, sock: socket.socket) -> None:
        if self.on_connect is not None:
            self.on_connect()
        pending = b""
        while True:
            try:
                chunk = sock.recv(4096)
            except OSError:
                return
            if not chunk:
                return
            pending += chunk
            # A command line ends at a carriage return or a line feed (CR LF ends one line and an empty one).
            *lines, pending = re.split(rb"[\r\n]", pending)
            for raw in lines:
                line = raw.decode(errors="replace").strip()
                if not line:
                    continue
                self.received.append(line)
                if self.faults.frozen:
                    continue
                replies = [r for c in line.split(";") if (r := self.handle(c.strip())) is not None]
                if replies:
                    self._send(sock, "; ".join(replies) + "\r\n")

    def _send(self, sock: socket.socket, text: str) -> None:
        if self.faults.frozen:
            return
        if self.faults.drop_replies > 0:
            self.faults.drop_replies -= 1
            return
        with contextlib.suppress(OSError):
            sock.sendall(text.encode())

    # -- protocol ----------------------------------------------------------------------------------------------
    def _axis(self, motor: int) -> EmulatedAxis | None:
        return self.table.axes[self.axes[motor - 1]] if 1 <= motor <= len(self.axes) else None

    def _error(self, code: int, message: str) -> None:
        self.errors.append((code, message))

    def handle(self, command: str) -> str | None:
        """One command; its reply (None for a command that replies nothing)."""
        match = COMMAND.match(command)
        if match is None:
            self._error(6, "COMMAND DOES NOT EXIST")
            return None
        address, motor_text, mnemonic, query, argument = match.groups()
        unit = self._unit(int(address)) if address else self
        if unit is None:
            return None  # no controller of the chain has that address
        if unit is not self and (unit.faults.frozen or unit.faults.drop_replies > 0):
            unit.faults.drop_replies = max(0, unit.faults.drop_replies - 1)
            return None
        prefix = f"{address}>" if address else ""
        mnemonic = mnemonic.upper()
        motor = int(motor_text) if motor_text else 0
        if mnemonic not in KNOWN:
            unit._error(6, "COMMAND DOES NOT EXIST")
            return None
        if mnemonic in ("ST", "AB"):
            unit.stop_times.append(time.monotonic())
        with self.table.lock:
            self.table.update()
            reply = unit._command(mnemonic, motor, bool(query), argument)
        return None if reply is None else prefix + reply

    def _unit(self, address: int) -> Picomotor8742Emulator | None:
        """The controller of the chain at ``address``: this one, or one behind it."""
        return next((u for u in (self, *self.chained) if u.address == address), None)

    def _command(self, mnemonic: str, motor: int, query: bool, argument: str) -> str | None:
        table = self.table
        if mnemonic == "*IDN" and query:
            serial = f"SN{self.serial}" if self.firmware.startswith("v1.") else self.serial
            return f"New_Focus 8742 {self.firmware} {serial}"
        if mnemonic == "SA" and query:
            return str(self.address)
        if mnemonic == "SC" and query:  # the chain's addresses as a bit mask (bit n: address n)
            return str(sum(1 << u.address for u in (self, *self.chained)))
        if mnemonic == "SD" and query:
            return "1"  # no scan under way
        if mnemonic == "TB" and query:
            code, message = self.errors.pop(0) if self.errors else (0, "NO ERROR DETECTED")
            return f"{code}, {message}"
        if mnemonic == "AB" or (mnemonic == "ST" and motor == 0):  # an abort, or a stop of every motor
            for index in self.axes:
                if table.axes[index].moving:
                    table.axes[index].stop(table.now())
            return None
        axis = self._axis(motor)
        if axis is None:
            self._error(motor * 100 + 8 if 1 <= motor <= 4 else 6, "MOTOR NOT CONNECTED")
            return None
        if mnemonic == "TP" and query:
            return str(round(axis.counter))
        if mnemonic == "MD" and query:
            return "0" if axis.moving else "1"
        if mnemonic == "VA":
            if query:
                return str(round(axis.velocity_steps_per_s))
            value = self._integer(argument, 1, MAX_STEP_RATE[self.motor_type])
            if value is not None:
                axis.velocity_steps_per_s = float(value)
            return None
        if mnemonic == "AC":
            if query:
                return str(self._acceleration[motor])
            value = self._integer(argument, 1, MAX_ACCELERATION)
            if value is not None:
                self._acceleration[motor] = value
            return None
        if mnemonic == "QM" and query:
            return str(self.motor_type)
        if mnemonic == "ST":
            axis.stop(table.now())
            return None
        if mnemonic == "DH":
            axis.redefine_counter(int(argument or 0))
            return None
        if mnemonic in ("PR", "PA"):
            if any(table.axes[i].moving for i in self.axes):  # one motor at a time, and no retargeting
                self._error(motor * 100 + 5, "MOTION IN PROGRESS")
                return None
            value = self._integer(argument, -(2**31), 2**31 - 1)
            if value is None:
                return None
            target = axis.counter + value if mnemonic == "PR" else value
            axis.start_move(target, table.now())
            return None
        self._error(6, "COMMAND DOES NOT EXIST")
        return None

    def _integer(self, argument: str, low: int, high: int) -> int | None:
        """``argument`` as an integer in [low, high]; else ``7, PARAMETER OUT OF RANGE`` and None."""
        try:
            value = int(argument)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            self._error(7, "PARAMETER OUT OF RANGE")
            return None
        return value
