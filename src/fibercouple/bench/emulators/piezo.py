"""A wire-level emulator of a Thorlabs KIM101 piezo-inertia controller (APT protocol) on loopback TCP: four channels.

It speaks the APT messages of a KIM101 (the protocol's PZMOT set): device info, the PZMOT parameter requests and sets
(position counter, drive parameters, enabled channels, jog parameters), the status update of all four channels,
absolute moves, jogs (PZMOT_MOVE_JOG), the protocol's stop (MOT_MOVE_STOP with the channel) and the unsolicited
MOVE_COMPLETED. As the real controller, it drives only the enabled channel (or pair): a move of a channel that is not
enabled is ignored, and enabling another channel stops a move under way. A move sent to a channel already moving is
ignored (``retarget_moves`` lets it retarget instead): only MOT_MOVE_STOP stops a move under way.

Step rates are the protocol's 1–2000 steps/s (a drive-parameter set outside it, or an acceleration outside
1–100 000 steps/s², is ignored and the old values kept). After HW_START_UPDATEMSGS it sends the four channels' status
every 100 ms, and stops after ten updates without a PZMOT_ACK_STATUSUPDATE, as the protocol says (HW_STOP_UPDATEMSGS
stops them at once). Faults as the KST101's.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fibercouple.bench.emulators.apt import (
    STATUS_CONNECTED,
    STATUS_ENABLED,
    STATUS_MOVING_BK,
    STATUS_MOVING_FW,
    STATUS_POWER_OK,
    AptServer,
    Faults,
    Received,
    info_block,
)
from fibercouple.bench.emulators.table import EmulatedTable

#: APT's channel ids of the four channels (a bit each).
CHANNEL_IDS = {1: 0x01, 2: 0x02, 3: 0x04, 4: 0x08}
#: PZMOT_SET_ENABLEDCHANNELS' codes: the channels each enables (0: none).
ENABLED_CODES: dict[int, tuple[int, ...]] = {0: (), 1: (1,), 2: (2,), 3: (3,), 4: (4,), 5: (1, 2), 6: (3, 4)}
SUB_POSITION, SUB_DRIVE, SUB_ENABLED, SUB_JOG = 0x05, 0x07, 0x2B, 0x2D
#: The protocol's ranges of a KIM101's step rate (steps/s) and step acceleration (steps/s²).
STEP_RATE_RANGE, STEP_ACCELERATION_RANGE = (1, 2000), (1, 100_000)
#: The period of the status updates after HW_START_UPDATEMSGS (s), and how many go unacknowledged before they stop.
UPDATE_PERIOD_S, UPDATES_WITHOUT_ACK = 0.1, 10
#: How far a continuous jog runs when nothing stops it (steps): the safety of the table is the driver's, not this.
CONTINUOUS_JOG_STEPS = 1_000_000


@dataclass
class KIM101Emulator(AptServer):
    """One KIM101 whose channels 1, 2, … drive the axes ``axes`` of ``table`` (up to four).

    :param serial: the serial number it reports (8 digits; 97… for a KIM101).
    :param max_voltage_v: the drive voltage it reports (the KIM101's default 112 V).
    """

    serial: str
    table: EmulatedTable
    axes: list[int]
    port: int = 0
    host: str = "127.0.0.1"
    max_voltage_v: int = 112
    faults: Faults = field(default_factory=Faults)
    received: list[Received] = field(default_factory=list)
    #: called as each client connects (the emulated table starts its fault clock at the first).
    on_connect: Callable[[], None] | None = None
    enabled: tuple[int, ...] = ()
    #: a move sent to a channel in motion retargets it (True) or is ignored (False, the default: stop it first).
    retarget_moves: bool = False

    def __post_init__(self) -> None:
        if not 1 <= len(self.axes) <= 4:
            raise ValueError(f"a KIM101 drives 1 to 4 axes, not {len(self.axes)}")
        #: when (monotonic s) a stop came: each MOT_MOVE_STOP.
        self.stop_times: list[float] = []
        #: the status updates sent unsolicited so far (after HW_START_UPDATEMSGS).
        self.updates_sent = 0
        self._unacknowledged: dict[socket.socket, int] = {}
        self._updates_lock = threading.Lock()
        self._init_server()
        self._jog = {channel: (2, 100, 100, 500, 10_000) for channel in range(1, 5)}
        self.table.move_completed_listeners.append(self._on_move_completed)

    # -- protocol ----------------------------------------------------------------------------------------------
    def _channel_of(self, channel_id: int) -> int:
        return {v: k for k, v in CHANNEL_IDS.items()}.get(channel_id, 0)

    def _axis(self, channel: int):
        return self.table.axes[self.axes[channel - 1]] if 1 <= channel <= len(self.axes) else None

    def _status(self, channel: int) -> int:
        axis = self._axis(channel)
        status = STATUS_CONNECTED | STATUS_POWER_OK
        if channel in self.enabled:
            status |= STATUS_ENABLED
        if axis is not None and axis.moving:
            status |= STATUS_MOVING_FW if axis.direction > 0 else STATUS_MOVING_BK
        return status

    def _counter(self, channel: int) -> int:
        axis = self._axis(channel)
        return 0 if axis is None else round(axis.counter)

    def _block(self, channel: int) -> bytes:
        return struct.pack("<HiiI", CHANNEL_IDS[channel], self._counter(channel), 0, self._status(channel))

    def _dispatch(self, sock: socket.socket, message_id: int, p1: int, p2: int, data: bytes) -> None:
        table = self.table
        if message_id == 0x0005:  # HW_REQ_INFO
            self._reply(sock, 0x0006, info_block(self.serial, "KIM101", 44, "Piezo Inertia Controller (emulated)", 4))
        elif message_id == 0x0011:  # HW_START_UPDATEMSGS
            self._start_updates(sock)
        elif message_id == 0x0012:  # HW_STOP_UPDATEMSGS
            with self._updates_lock:
                self._unacknowledged.pop(sock, None)
        elif message_id == 0x08E2:  # PZMOT_ACK_STATUSUPDATE: the host is still there
            with self._updates_lock:
                if sock in self._unacknowledged:
                    self._unacknowledged[sock] = 0
        elif message_id in (0x0002, 0x0223):  # disconnect, identify
            return
        elif message_id == 0x0465:  # MOT_MOVE_STOP: p1 the channel id, p2 the stop mode
            self._stop(self._channel_of(p1))
        elif message_id == 0x08D9:  # PZMOT_MOVE_JOG: p1 the channel id, p2 the direction (1 forward, 2 reverse)
            self._jog_channel(self._channel_of(p1), forward=p2 == 1)
        elif message_id == 0x08C1:  # PZMOT_REQ_PARAMS: p1 the sub-message, p2 the channel id
            with table.lock:
                table.update()
                self._reply(sock, 0x08C2, self._parameters(p1, p2))
        elif message_id == 0x08C0:  # PZMOT_SET_PARAMS
            with table.lock:
                table.update()
                self._set(data)
        elif message_id == 0x08E0:  # PZMOT_REQ_STATUSUPDATE: the four channels
            with table.lock:
                table.update()
                self._reply(sock, 0x08E1, b"".join(self._block(c) for c in range(1, 5)))
        elif message_id == 0x08D4:  # PZMOT_MOVE_ABSOLUTE
            channel_id, target = struct.unpack("<Hi", data[:6])
            self._move_channel(self._channel_of(channel_id), lambda counter: target)

    def _move_channel(self, channel: int, target_of: Callable[[float], float]) -> None:
        """Move ``channel`` to ``target_of(counter)``: the enabled channel only, and not while it moves."""
        axis = self._axis(channel)
        if axis is None or channel not in self.enabled:
            return  # the real controller drives the enabled channel only
        with self.table.lock:
            self.table.update()
            if axis.moving and not self.retarget_moves:
                return
            axis.start_move(target_of(axis.counter), self.table.now())
            finished = not axis.moving
        if finished:
            self._on_move_completed(self.axes[channel - 1])

    def _jog_channel(self, channel: int, forward: bool) -> None:
        """A jog: one step of the jog parameters' size (mode 2), or a run until stopped (mode 1, continuous)."""
        mode, step_forward, step_backward, _, _ = self._jog.get(channel, (2, 100, 100, 500, 10_000))
        steps = CONTINUOUS_JOG_STEPS if mode == 1 else (step_forward if forward else step_backward)
        self._move_channel(channel, lambda counter: counter + (steps if forward else -steps))

    def _stop(self, channel: int) -> None:
        axis = self._axis(channel)
        self.stop_times.append(time.monotonic())
        if axis is None:
            return
        with self.table.lock:
            was_moving = axis.moving
            axis.stop(self.table.now())
        if was_moving:
            self._on_move_completed(self.axes[channel - 1])

    def _start_updates(self, sock: socket.socket) -> None:
        with self._updates_lock:
            running = sock in self._unacknowledged
            self._unacknowledged[sock] = 0
        if not running:
            threading.Thread(target=self._send_updates, args=(sock,), name=f"kim101-{self.serial}-updates",
                             daemon=True).start()  # fmt: skip

    def _send_updates(self, sock: socket.socket) -> None:
        """The unsolicited status updates to ``sock`` until stopped, unacknowledged ten times, or disconnected."""
        while True:
            time.sleep(UPDATE_PERIOD_S)
            with self._updates_lock:
                count = self._unacknowledged.get(sock)
                if count is None or count >= UPDATES_WITHOUT_ACK or sock not in self._clients:
                    self._unacknowledged.pop(sock, None)
                    return
                self._unacknowledged[sock] = count + 1
            with self.table.lock:
                self.table.update()
                self._reply(sock, 0x08E1, b"".join(self._block(c) for c in range(1, 5)))
            self.updates_sent += 1

    def _parameters(self, sub: int, channel_id: int) -> bytes:
        channel = self._channel_of(channel_id)
        head = struct.pack("<HH", sub, channel_id)
        if sub == SUB_POSITION:
            return head + struct.pack("<ii", self._counter(channel), 0)
        if sub == SUB_DRIVE:
            axis = self._axis(channel)
            velocity = round(axis.velocity_steps_per_s) if axis is not None else 500
            acceleration = round(axis.acceleration_steps_per_s2) if axis is not None else 100_000
            return head + struct.pack("<HII", self.max_voltage_v, velocity, acceleration)
        if sub == SUB_ENABLED:
            code = next((c for c, chans in ENABLED_CODES.items() if chans == self.enabled), 0)
            return struct.pack("<HH", sub, code)
        if sub == SUB_JOG:
            return head + struct.pack("<HIIII", *self._jog.get(channel, (2, 100, 100, 500, 10_000)))
        return head

    def _set(self, data: bytes) -> None:
        sub, value = struct.unpack("<HH", data[:4])
        payload = data[4:]
        if sub == SUB_ENABLED:
            self.enabled = ENABLED_CODES.get(value, ())
            for channel in range(1, len(self.axes) + 1):
                axis = self._axis(channel)
                if channel not in self.enabled and axis is not None and axis.moving:
                    axis.stop(self.table.now())  # a channel that is switched off stops where it is
            return
        channel = self._channel_of(value)
        axis = self._axis(channel)
        if axis is None:
            return
        if sub == SUB_POSITION:  # a new reference: the mechanism stays, the counter is redefined
            axis.redefine_counter(struct.unpack("<ii", payload[:8])[0])
        elif sub == SUB_DRIVE:
            _, velocity, acceleration = struct.unpack("<HII", payload[:10])
            if STEP_RATE_RANGE[0] <= velocity <= STEP_RATE_RANGE[1]:
                axis.velocity_steps_per_s = float(velocity)
            if STEP_ACCELERATION_RANGE[0] <= acceleration <= STEP_ACCELERATION_RANGE[1]:
                axis.acceleration_steps_per_s2 = float(acceleration)
        elif sub == SUB_JOG:
            self._jog[channel] = struct.unpack("<HIIII", payload[:18])

    def _on_move_completed(self, axis_index: int) -> None:
        if axis_index in self.axes:
            self._push(0x08D6, self._block(self.axes.index(axis_index) + 1))
