"""A Thorlabs KIM101 piezo-inertia controller through pylablib's ``Thorlabs.KinesisPiezoMotor``: four channels.

A KIM101 drives one channel at a time (enabling a channel disables the others): its axes take their turns
(:mod:`~fibercouple.bench.lab.devices.turns`). Positions are the controller's step counter. A piezo-inertia axis has
no encoder and no limit switch: the counter counts the steps sent, not where the mount is, and the safety window
(``safety.window_*``) is its only bound. Steps forward and backward differ in size, and with the load: that is the
table's imprecision the agents learn.

Two messages of the APT protocol are sent here rather than through pylablib: HW_STOP_UPDATEMSGS at open (the driver
polls, so the controller sends no unsolicited status updates and no PZMOT_ACK_STATUSUPDATE keep-alive is owed), and
MOT_MOVE_STOP with the channel to stop a move (pylablib stops a piezo channel by an absolute move to where it stands,
which a controller need not honour while the channel moves).
"""

from __future__ import annotations

import contextlib
from typing import Any

from fibercouple.bench.lab.devices.base import ControllerInfo, ControllerSettings, DeviceError
from fibercouple.bench.lab.devices.kinesis import call_driver, open_thorlabs  # the same vendor's APT link
from fibercouple.bench.lab.devices.turns import ChannelAxis, TurnTakingController
from fibercouple.bench.lab.kinds import expected_model

#: APT's channel ids of a KIM101's four channels (a bit each), and its messages sent here.
CHANNEL_IDS = {1: 0x01, 2: 0x02, 3: 0x04, 4: 0x08}
HW_STOP_UPDATEMSGS, MOT_MOVE_STOP, STOP_IMMEDIATE = 0x0012, 0x0465, 0x01


class KimController(TurnTakingController):
    """One KIM101, shared by the axes on its channels.

    :param connection: serial number, device path or pyserial URL.
    :param expected_serial: the serial number the config expects; a mismatch refuses the device.
    :param expected_model: the expected model string (KIM101).
    :param timeout_s: the timeout of one query.
    :param query_retries: how often a query inside a move is asked again after a lost reply (``lab.retries``).
    """

    def __init__(
        self,
        connection: str,
        expected_serial: str,
        expected_model: str = "KIM101",
        timeout_s: float = 1.0,
        query_retries: int = 2,
    ) -> None:
        super().__init__(f"controller {expected_model} {expected_serial}")
        self.serial = expected_serial
        self._query_retries = query_retries
        self._enabled: int | None = None  # the channel this process enabled last (None: not known)
        self._thorlabs, self._device = open_thorlabs(self.label, connection, timeout_s, "KinesisPiezoMotor")
        try:
            self._call(self.label, "stop of the status updates", self._device.send_comm, HW_STOP_UPDATEMSGS)
        except DeviceError:
            self._device_close()
            raise
        self._confirm_identity(expected_serial, expected_model)

    def _call(self, label: str, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        return call_driver(self._thorlabs, label, what, fn, *args, **kwargs)

    def _device_info(self, label: str) -> ControllerInfo:
        info = self._call(label, "device info", self._device.get_device_info)
        return ControllerInfo(serial=str(info.serial_no), model=str(info.model_no), firmware=str(info.fw_ver))

    def _device_settings(self, label: str, channel: int) -> ControllerSettings:
        # A piezo-inertia drive has no backlash correction.
        drive = self._call(label, "drive parameters", self._device.get_drive_parameters, channel=channel)
        return ControllerSettings(
            max_velocity_steps_per_s=float(drive.velocity),
            acceleration_steps_per_s2=float(drive.acceleration),
            backlash_steps=0.0,
        )

    def _device_position(self, label: str, channel: int) -> int:
        return int(self._call(label, "position query", self._device.get_position, channel=channel))

    def _device_move_by(self, label: str, channel: int, steps: int) -> None:
        # The channel is enabled here (which disables the others): pylablib's own auto-enable fails on a controller
        # with no channel enabled, and asks which one is enabled before every move. The table's lock makes this
        # process the only one that drives the controller, so the channel it enabled last is still the enabled one.
        # A move is a write, never repeated; the queries before it are (a lost reply there costs no step).
        if self._enabled != channel:
            self._enabled = None  # unknown until the controller has confirmed it
            enabled = self._asked(label, f"enable channel {channel}", self._device.enable_channels, channel)
            if enabled is None or channel not in enabled:
                raise DeviceError(label, f"the controller did not enable channel {channel} (it reports {enabled})")
            self._enabled = channel
        start = int(self._asked(label, "position query", self._device.get_position, channel=channel))
        self._call(
            label, f"move by {steps}", self._device.move_to, start + int(steps), auto_enable=False, channel=channel
        )

    def _asked(self, label: str, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        """A query (or a set that reads back) inside a move, asked again after a lost reply."""
        for attempt in range(self._query_retries + 1):
            try:
                return self._call(label, what, fn, *args, **kwargs)
            except DeviceError:
                if attempt == self._query_retries:
                    raise
        raise AssertionError("unreachable")

    def _may_move(self, channel: int) -> bool:
        # Only the enabled channel can move: the others need no stop (each would cost two queries).
        return self._enabled in (channel, None)

    def _device_is_moving(self, label: str, channel: int) -> bool:
        return bool(self._call(label, "status query", self._device.is_moving, channel=channel))

    def _device_stop(self, label: str, channel: int) -> None:
        # The protocol's stop (param1 the channel, param2 the stop mode), not pylablib's move to where it stands.
        self._call(label, "stop", self._device.send_comm, MOT_MOVE_STOP, CHANNEL_IDS[channel], STOP_IMMEDIATE)

    def _device_close(self) -> None:
        with contextlib.suppress(Exception):  # closing must never mask the error that led here
            self._device.close()


def open_axes(axes: list[Any], timeout_s: float, retries: int) -> list[ChannelAxis]:
    """The axes of one KIM101 (``axes``: its ``lab.actuators`` entries, each with its channel)."""
    first = axes[0]
    controller = KimController(
        first.connection or first.serial, first.serial, expected_model(first), timeout_s, retries
    )
    return [controller.axis(a.name, int(a.channel)) for a in axes]
