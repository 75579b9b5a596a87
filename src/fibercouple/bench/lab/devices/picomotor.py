"""A New Focus (Newport) Picomotor 8742 controller through pylablib's ``Newport.Picomotor8742``: four axes.

The 8742 speaks an ASCII command set over USB or Ethernet (``xxPRnn``, ``xxMD?``, ``xxTP?``, ``xxST``). Its axes
take their turns here (:mod:`~fibercouple.bench.lab.devices.turns`): one motor moves at a time, which the controller
always accepts. A Picomotor has no encoder and no limit switch: the counter counts the steps sent, and the safety
window is its only bound; a step's size differs by direction (±20 % and more) and drifts with load and temperature.

``connection`` is ``HOST`` or ``HOST:PORT`` (Ethernet; port 23 by default) or ``usb:N`` (the N-th 8742 on USB).
8742s daisy-chained on RS-485 share the connection of the one cabled to the computer: each is reached by its
``address`` (pylablib's ``multiaddr`` mode, every command prefixed ``n>``); they share one link and its lock, and
each takes its own turns (two controllers of a chain move side by side).
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

from fibercouple.bench.lab.devices.base import ControllerInfo, ControllerSettings, DeviceError, MissingExtraError
from fibercouple.bench.lab.devices.turns import ChannelAxis, TurnTakingController
from fibercouple.bench.lab.kinds import expected_model

#: How long a reply that missed its timeout is waited for before it is dropped (s).
LATE_REPLY_S = 0.05


def parse_identity(reply: str) -> ControllerInfo:
    """``*IDN?``'s reply as serial number, model and firmware.

    The manuals show two forms: firmware 2.x ends in the bare serial number ("New_Focus 8742 v2.2 08/01/13 13991"),
    firmware 1.x puts ``SN`` before it ("New_Focus 8742 v1.9 05/23/12 SN10001"); both give the number alone.
    """
    words = reply.split()
    if len(words) < 3:
        raise ValueError(f"{reply!r} is not an 8742 identity (maker, model, firmware version, …, serial number)")
    return ControllerInfo(serial=serial_number(words[-1]), model=words[1], firmware=words[2].removeprefix("v"))


def serial_number(text: str) -> str:
    """An 8742's serial number without the ``SN`` that firmware 1.x puts before it ("SN10001" → "10001")."""
    return text[2:] if text[:2].upper() == "SN" and text[2:].isdigit() else text


def _connection(connection: str) -> tuple[Any, str]:
    """The connection and backend that pylablib takes for ``connection`` (``usb:N`` or an Ethernet address)."""
    if connection.lower().startswith("usb:"):
        index = connection[4:]
        if not index.isdigit():
            raise ValueError(f"connection {connection!r}: usb:N needs the controller's index N (0 for the first)")
        return int(index), "pyusb"
    return connection, "network"


class PicomotorLink:
    """One connection to an 8742 (and the controllers daisy-chained behind it), shared and closed by its last user.

    :param connection: ``HOST``, ``HOST:PORT`` or ``usb:N``.
    :param chained: whether controllers are reached by address (pylablib's ``multiaddr``; no scan, which could
        renumber them).
    :param timeout_s: the timeout of one query.
    """

    def __init__(self, connection: str, chained: bool, timeout_s: float, label: str) -> None:
        try:
            from pylablib.devices import Newport
        except ImportError:
            raise MissingExtraError("pylablib") from None
        self.newport = Newport
        self.lock = threading.RLock()  # one connection: a query and its reply are never split by another's
        self._users = 0
        try:
            conn, backend = _connection(connection)
            self.device = Newport.Picomotor8742(conn, backend=backend, timeout=timeout_s, multiaddr=chained, scan=False)
        except Exception as err:  # pylablib raises backend-specific errors
            raise DeviceError(label, f"cannot connect through {connection!r}: {err}") from None

    def use(self) -> None:
        """One more controller uses the link."""
        self._users += 1

    def release(self) -> None:
        """A controller is done with the link; the last one closes it (never raises)."""
        self._users -= 1
        if self._users <= 0:
            with contextlib.suppress(Exception):  # closing must never mask the error that led here
                self.device.close()


class PicomotorController(TurnTakingController):
    """One 8742, shared by the axes on its four channels.

    :param link: its connection (its own, or the chain's).
    :param expected_serial: the serial number the config expects (the last word of ``*IDN?``).
    :param expected_model: the expected model (8742).
    :param address: its address on a daisy chain (None: the controller at the connection, alone).
    """

    def __init__(
        self, link: PicomotorLink, expected_serial: str, expected_model: str = "8742", address: int | None = None
    ) -> None:
        super().__init__(f"controller {expected_model} {expected_serial}")
        expected_serial = serial_number(expected_serial)  # a config may copy the SN10001 of a 1.x identity
        self.serial = expected_serial
        self.address = address
        self._link = link
        self._lock = link.lock
        self._newport = link.newport
        self._device = link.device
        self._addr = {} if address is None else {"addr": address}
        link.use()
        self._confirm_identity(expected_serial, expected_model)

    def _call(self, label: str, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs, **self._addr)
        except (self._newport.NewportError, OSError, ValueError) as err:  # a timeout is a NewportBackendError
            self._drop_late_reply()
            raise DeviceError(label, f"{what} failed: {err}") from None

    def _drop_late_reply(self) -> None:
        """After a failed query, drop a reply that comes late: the next query would read it as its own.

        The 8742's replies carry no name of their query: a ``MD?`` answer ("1") arriving after its timeout would be
        read by the retry's ``TP?`` as a position of 1 (the safety guard then refuses the move, but the run ends).
        """
        time.sleep(LATE_REPLY_S)
        with contextlib.suppress(Exception):
            self._device.instr.flush_read()

    def _device_info(self, label: str) -> ControllerInfo:
        reply = self._call(label, "identity query", self._device.get_id)
        try:
            return parse_identity(str(reply))
        except ValueError as err:
            raise DeviceError(label, str(err)) from None

    def _device_settings(self, label: str, channel: int) -> ControllerSettings:
        # A Picomotor has no backlash correction; VA is its step rate, AC its acceleration.
        velocity, acceleration = self._call(
            label, "velocity parameters", self._device.get_velocity_parameters, axis=channel
        )
        return ControllerSettings(
            max_velocity_steps_per_s=float(velocity),
            acceleration_steps_per_s2=float(acceleration),
            backlash_steps=0.0,
        )

    def _device_position(self, label: str, channel: int) -> int:
        return int(self._call(label, "position query", self._device.get_position, axis=channel))

    def _device_move_by(self, label: str, channel: int, steps: int) -> None:
        self._call(label, f"move by {steps}", self._device.move_by, channel, int(steps))

    def _device_is_moving(self, label: str, channel: int) -> bool:
        return bool(self._call(label, "status query", self._device.is_moving, axis=channel))

    def _device_stop(self, label: str, channel: int) -> None:
        self._call(label, "stop", self._device.stop, axis=channel)

    def _device_close(self) -> None:
        self._link.release()


def open_axes(axes: list[Any], timeout_s: float, retries: int) -> list[ChannelAxis]:
    """The axes of one 8742, or of the 8742s of one daisy chain (``axes``: their ``lab.actuators`` entries).

    Each controller's identity is confirmed at its address; a mismatch closes the link and is refused.
    """
    by_serial: dict[str, list[Any]] = {}
    for axis in axes:
        by_serial.setdefault(axis.serial, []).append(axis)
    first = axes[0]
    chained = any(a.address is not None for a in axes)
    link = PicomotorLink(first.connection, chained, timeout_s, f"controller {expected_model(first)} {first.serial}")
    link.use()  # held while the controllers open, so that a refused one does not close it under the others
    opened: list[ChannelAxis] = []
    try:
        for serial, own in by_serial.items():
            controller = PicomotorController(link, serial, expected_model(own[0]), own[0].address)
            opened += [controller.axis(a.name, int(a.channel)) for a in own]
    except Exception:
        for axis in opened:
            axis.close()
        raise
    finally:
        link.release()
    return opened
