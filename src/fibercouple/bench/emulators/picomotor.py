"""A wire-level emulator of a New Focus Picomotor 8742 controller: its ASCII command set over loopback TCP.

pylablib's ``Newport.Picomotor8742`` reaches it on its Ethernet path (``"127.0.0.1:PORT"``). It answers what that
driver sends — ``*IDN?``, ``xxTP?``, ``xxPRnn``, ``xxPAnn``, ``xxMD?``, ``xxST``, ``AB``, ``xxVA``/``xxAC`` (set and
query), ``xxQM?``, ``xxDH``, ``TB?``, ``SA?``, ``SC?``, ``SD?`` — with ``;``-separated commands on a line and an
optional ``n>`` address: this controller's (``address``) or one daisy-chained behind it on RS-485 (``chained``, which
answer through its connection, as on the table). A motor moves at ``VA`` steps/s; a command the 8742 does not know,
or a move while another of its motors moves, is an error in its queue (``TB?``) and gets no reply. Faults as the
Kinesis emulators': dropped replies, or a frozen controller (a chained one answers nothing then; the one at the
connection, nothing for the whole chain).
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
        with sock.makefile("rb") as rfile:
            for raw in rfile:
                line = raw.decode(errors="replace").strip()
                self.received.append(line)
                if self.faults.frozen or not line:
                    continue
                replies = [r for c in line.split(";") if (r := self.handle(c.strip())) is not None]
                if replies:
                    self._send(sock, ";".join(replies) + "\r\n")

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
            return f"New_Focus 8742 v2.2 08/01/13 {self.serial}"
        if mnemonic == "SA" and query:
            return str(self.address)
        if mnemonic == "SC" and query:  # the chain's addresses as a bit mask (bit n: address n)
            return str(sum(1 << u.address for u in (self, *self.chained)))
        if mnemonic == "SD" and query:
            return "1"  # no scan under way
        if mnemonic == "TB" and query:
            code, message = self.errors.pop(0) if self.errors else (0, "NO ERROR DETECTED")
            return f"{code}, {message}"
        if mnemonic == "AB":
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
            axis.velocity_steps_per_s = max(1.0, float(argument))
            return None
        if mnemonic == "AC":
            if query:
                return str(self._acceleration[motor])
            self._acceleration[motor] = int(argument)
            return None
        if mnemonic == "QM" and query:
            return "2"  # a standard Picomotor
        if mnemonic == "ST":
            axis.stop(table.now())
            return None
        if mnemonic == "DH":
            axis.redefine_counter(int(argument or 0))
            return None
        if mnemonic in ("PR", "PA"):
            if any(table.axes[i].moving for i in self.axes if table.axes[i] is not axis):
                self._error(motor * 100 + 5, "MOTION IN PROGRESS")  # one motor at a time
                return None
            target = axis.counter + int(argument) if mnemonic == "PR" else int(argument)
            axis.start_move(target, table.now())
            return None
        self._error(6, "COMMAND DOES NOT EXIST")
        return None
