"""A wire-level emulator of a Thorlabs KST101 K-Cube stepper controller (APT protocol) on loopback TCP.

It speaks the messages of the APT protocol a KST101 answers (HARDWARE.md §3): device info, update-message control,
position counter, status bits and the 28-byte status update, velocity, jog, home, general-move, relative-move and
absolute-move parameters (each set, requested and answered), relative and absolute moves in their long form and in
their short form (the distance or position stored by the parameters), stop, and the unsolicited MOVE_COMPLETED and
MOVE_HOMED (short form). pylablib reaches it as ``KinesisMotor(("serial", "socket://127.0.0.1:PORT"))``, so the
real driver code runs in CI. Faults can be injected: drop the next replies, or freeze (stop answering entirely).
:class:`AptServer` is the framing every emulated Kinesis controller shares (the KIM101's too).
"""

from __future__ import annotations

import contextlib
import socket
import socketserver
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fibercouple.bench.emulators.loopback import serve, shut
from fibercouple.bench.emulators.table import EmulatedTable

HOST = 0x01
USB_DEVICE = 0x50
#: KST101 unit conversions (pylablib): velocity_internal = steps/s × 53.68, acceleration = steps/s² × 0.011001.
VELOCITY_SCALE = 53.68
ACCELERATION_SCALE = 0.011001

#: The APT protocol's status bits: 0x10 in motion forward (CW), 0x20 in motion reverse (CCW).
STATUS_MOVING_FW, STATUS_MOVING_BK = 0x10, 0x20
STATUS_CONNECTED, STATUS_SETTLED, STATUS_POWER_OK, STATUS_ENABLED = 0x100, 0x2000, 0x10000000, 0x80000000


@dataclass
class Received:
    """A message the emulator received: when (monotonic s), its id and its parameters."""

    time_s: float
    message_id: int
    data: bytes = b""


@dataclass
class Faults:
    """Faults to inject into an emulated controller: dropped replies, a frozen controller."""

    drop_replies: int = 0  # the next N replies are not sent (a lost USB packet)
    frozen: bool = False  # no reply at all, to anything (a cube that needs a power cycle)


class AptServer:
    """The APT side of an emulated Kinesis controller: loopback TCP, frames in and out, faults, what was received.

    A controller class sets ``serial``, ``host``, ``port``, ``faults``, ``received`` and ``on_connect``, calls
    :meth:`_init_server` and implements ``_dispatch``.
    """

    serial: str
    host: str
    port: int
    faults: Faults
    received: list[Received]
    on_connect: Callable[[], None] | None

    def _init_server(self) -> None:
        #: the ids of messages whose data was too short for them (ignored, as a controller does).
        self.malformed: list[int] = []
        self._server: socketserver.ThreadingTCPServer | None = None
        self._clients: list[socket.socket] = []
        self._send_lock = threading.Lock()

    # -- server ------------------------------------------------------------------------------------------------
    def start(self) -> int:
        """Listen on loopback; returns the port."""
        self._server = serve(self.host, self.port, self._serve, f"apt-{self.serial}")
        self.port = self._server.server_address[1]
        return self.port

    @property
    def url(self) -> str:
        """The pyserial URL that reaches this controller (``socket://127.0.0.1:PORT``)."""
        return f"socket://{self.host}:{self.port}"

    def close(self) -> None:
        """Stop listening and close every connection."""
        shut(self._server)
        self._server = None
        for client in list(self._clients):
            with contextlib.suppress(OSError):
                client.close()
        self._clients.clear()

    def _serve(self, sock: socket.socket) -> None:
        if self.on_connect is not None:
            self.on_connect()
        self._clients.append(sock)
        try:
            while True:
                header = _recv_exact(sock, 6)
                if header is None:
                    return
                message_id, _, dest, _ = struct.unpack("<HHBB", header)
                data = b""
                if dest & 0x80:
                    (length,) = struct.unpack("<H", header[2:4])
                    data = _recv_exact(sock, length) or b""
                    param1 = param2 = 0
                else:
                    param1, param2 = header[2], header[3]
                self.received.append(Received(time.monotonic(), message_id, data or bytes([param1, param2])))
                if self.faults.frozen:
                    continue
                try:
                    self._dispatch(sock, message_id, param1, param2, data)
                except struct.error:
                    # A data packet shorter than its message needs: a controller ignores it and keeps the link.
                    self.malformed.append(message_id)
        except OSError:
            return
        finally:
            if sock in self._clients:
                self._clients.remove(sock)

    def _dispatch(self, sock: socket.socket, message_id: int, p1: int, p2: int, data: bytes) -> None:
        raise NotImplementedError

    def _reply(self, sock: socket.socket, message_id: int, data: bytes) -> None:
        self._send(sock, struct.pack("<HHBB", message_id, len(data), HOST | 0x80, USB_DEVICE) + data)

    def _reply_short(self, sock: socket.socket, message_id: int, p1: int, p2: int) -> None:
        self._send(sock, struct.pack("<HBBBB", message_id, p1, p2, HOST, USB_DEVICE))

    def _send(self, sock: socket.socket, frame: bytes) -> None:
        if self.faults.frozen:
            return
        if self.faults.drop_replies > 0:
            self.faults.drop_replies -= 1
            return
        with self._send_lock, contextlib.suppress(OSError):
            sock.sendall(frame)

    def _push(self, message_id: int, data: bytes) -> None:
        """Send an unsolicited message (MOVE_COMPLETED) to every client."""
        for client in list(self._clients):
            self._reply(client, message_id, data)

    def received_ids(self) -> list[int]:
        """The message ids received so far, in order."""
        return [r.message_id for r in self.received]


def info_block(serial: str, model: str, hardware_type: int, description: str, channels: int) -> bytes:
    """HW_GET_INFO's 84 bytes: serial, model, type, firmware 3.7.0, the description, versions and channels."""
    block = struct.pack("<I", int(serial))
    block += model.encode().ljust(8, b"\x00")
    block += struct.pack("<H", hardware_type)
    block += bytes([0, 7, 3, 0])  # firmware minor, interim, major, unused → 3.7.0
    block += description.encode().ljust(48, b"\x00")
    block += b"\x00" * 12
    block += struct.pack("<HHH", 1, 0, channels)  # hardware version, mod state, channels
    return block


@dataclass
class KST101Emulator(AptServer):
    """One controller bound to axis ``axis`` of ``table``.

    :param serial: the serial number it reports (8 digits; 26… for a KST101).
    :param backlash_steps: the controller's general-move backlash setting it reports.
    """

    serial: str
    table: EmulatedTable
    axis: int
    port: int = 0
    host: str = "127.0.0.1"
    backlash_steps: int = 0
    faults: Faults = field(default_factory=Faults)
    received: list[Received] = field(default_factory=list)
    #: called as each client connects (the emulated table starts its fault clock at the first).
    on_connect: Callable[[], None] | None = None

    def __post_init__(self) -> None:
        self._init_server()
        # The stored parameters each SET_… writes and REQ_… reads back (the cube's defaults, in its internal units).
        self.jog_parameters = (2, 10_000, 0, 2_000, 20_000, 2)  # mode (2: single step), step, min vel, acc, vel, stop
        self.home_parameters = (2, 1, 0, 0)  # direction (2: reverse), limit switch (1: hard reverse), velocity, offset
        self.relative_distance_steps = 0
        self.absolute_position_steps = 0
        self.table.move_completed_listeners.append(self._on_move_completed)

    # -- protocol ----------------------------------------------------------------------------------------------
    def _axis(self):
        return self.table.axes[self.axis]

    def _status(self) -> int:
        axis = self._axis()
        status = STATUS_CONNECTED | STATUS_POWER_OK | STATUS_ENABLED
        if axis.moving:
            status |= STATUS_MOVING_FW if axis.direction > 0 else STATUS_MOVING_BK
        else:
            status |= STATUS_SETTLED
        return status

    def _position_block(self) -> bytes:
        """The 14 bytes of a channel's status: channel, position, encoder count (none: 0), status bits."""
        with self.table.lock:
            self.table.update()
            return struct.pack("<HiiI", 1, round(self._axis().counter), 0, self._status())

    def _dispatch(self, sock: socket.socket, message_id: int, p1: int, p2: int, data: bytes) -> None:
        table = self.table
        if message_id == 0x0005:  # HW_REQ_INFO
            self._reply(sock, 0x0006, self._info_block())
        elif message_id in (0x0011, 0x0012, 0x0002, 0x0223, 0x0492):  # updates on/off, disconnect, identify, ack
            return
        elif message_id == 0x0211:  # REQ_CHANENABLESTATE
            self._reply_short(sock, 0x0212, 1, 1)
        elif message_id == 0x0411:  # REQ_POSCOUNTER
            with table.lock:
                table.update()
                self._reply(sock, 0x0412, struct.pack("<Hi", 1, round(self._axis().counter)))
        elif message_id == 0x0410:  # SET_POSCOUNTER: the mechanism stays, the counter is redefined
            (_, position) = struct.unpack("<Hi", data[:6])
            with table.lock:
                self._axis().redefine_counter(position)
        elif message_id == 0x0429:  # REQ_STATUSBITS
            with table.lock:
                table.update()
                self._reply(sock, 0x042A, struct.pack("<HI", 1, self._status()))
        elif message_id == 0x0480:  # REQ_STATUSUPDATE: 28 bytes, the channel's 14 and 14 reserved
            self._reply(sock, 0x0481, self._position_block() + bytes(14))
        elif message_id == 0x0414:  # REQ_VELPARAMS
            axis = self._axis()
            acceleration = int(axis.acceleration_steps_per_s2 * ACCELERATION_SCALE)
            self._reply(
                sock, 0x0415, struct.pack("<Hiii", 1, 0, acceleration, int(axis.velocity_steps_per_s * VELOCITY_SCALE))
            )
        elif message_id == 0x0413:  # SET_VELPARAMS
            _, _, acc, vmax = struct.unpack("<Hiii", data[:14])
            axis = self._axis()
            axis.acceleration_steps_per_s2 = acc / ACCELERATION_SCALE
            axis.velocity_steps_per_s = max(1.0, vmax / VELOCITY_SCALE)
        elif message_id == 0x0417:  # REQ_JOGPARAMS
            self._reply(sock, 0x0418, struct.pack("<HHiiiiH", 1, *self.jog_parameters))
        elif message_id == 0x0416:  # SET_JOGPARAMS
            self.jog_parameters = struct.unpack("<HHiiiiH", data[:22])[1:]
        elif message_id == 0x0441:  # REQ_HOMEPARAMS
            self._reply(sock, 0x0442, struct.pack("<HHHii", 1, *self.home_parameters))
        elif message_id == 0x0440:  # SET_HOMEPARAMS
            self.home_parameters = struct.unpack("<HHHii", data[:14])[1:]
        elif message_id == 0x0446:  # REQ_MOVERELPARAMS
            self._reply(sock, 0x0447, struct.pack("<Hi", 1, self.relative_distance_steps))
        elif message_id == 0x0445:  # SET_MOVERELPARAMS
            self.relative_distance_steps = struct.unpack("<Hi", data[:6])[1]
        elif message_id == 0x0451:  # REQ_MOVEABSPARAMS
            self._reply(sock, 0x0452, struct.pack("<Hi", 1, self.absolute_position_steps))
        elif message_id == 0x0450:  # SET_MOVEABSPARAMS
            self.absolute_position_steps = struct.unpack("<Hi", data[:6])[1]
        elif message_id == 0x043B:  # REQ_GENMOVEPARAMS
            self._reply(sock, 0x043C, struct.pack("<Hi", 1, self.backlash_steps))
        elif message_id == 0x043A:  # SET_GENMOVEPARAMS
            self.backlash_steps = struct.unpack("<Hi", data[:6])[1]
        elif message_id == 0x0424:  # REQ_LIMSWITCHPARAMS
            self._reply(sock, 0x0425, struct.pack("<HHHiiH", 1, 1, 1, 0, 0, 1))
        elif message_id in (0x0448, 0x0453):  # MOVE_RELATIVE, MOVE_ABSOLUTE
            if data:  # the long form carries the distance or position
                (_, value) = struct.unpack("<Hi", data[:6])
            else:  # the short form moves by the stored relative distance, or to the stored absolute position
                value = self.relative_distance_steps if message_id == 0x0448 else self.absolute_position_steps
            with table.lock:
                table.update()
                axis = self._axis()
                target = axis.counter + value if message_id == 0x0448 else value
                axis.start_move(target, table.now())
                finished = not axis.moving
            if finished:
                self._on_move_completed(self.axis)
        elif message_id == 0x0465:  # MOVE_STOP
            with table.lock:
                self._axis().stop(table.now())
            self._reply(sock, 0x0466, self._position_block())
        elif message_id == 0x0443:  # MOVE_HOME: recorded (tests assert it never comes), answered, not performed
            self._reply_short(sock, 0x0444, 1, 0)  # MOVE_HOMED is a header-only message

    def _info_block(self) -> bytes:
        return info_block(self.serial, "KST101", 16, "APT Stepper Motor Controller (emulated)", 1)

    @property
    def stop_times(self) -> list[float]:
        """When (monotonic s) a stop came: each MOVE_STOP."""
        return [r.time_s for r in self.received if r.message_id == 0x0465]

    def _on_move_completed(self, axis_index: int) -> None:
        if axis_index == self.axis:
            self._push(0x0464, self._position_block())


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf
