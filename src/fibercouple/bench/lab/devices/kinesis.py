"""A Thorlabs KST101 stepper controller through pylablib's ``Thorlabs.KinesisMotor``.

Positions are raw controller microsteps: the driver is pinned to ``scale="step"`` (pylablib only warns on an unknown
stage and assumes a scale of 1; here the unit is explicit). It never homes: homing would throw away the alignment.
"""

from __future__ import annotations

import contextlib
import re
import socket
import warnings
from typing import Any

from fibercouple.bench.lab.devices.base import (
    ControllerInfo,
    ControllerSettings,
    DeviceError,
    DeviceTimeoutError,
    MissingExtraError,
    check_identity,
)
from fibercouple.bench.lab.kinds import expected_model


def _connection(connection: str) -> Any:
    # An 8-digit serial selects the FTDI (D2XX) backend; anything else goes through pyserial, whose URLs include
    # /dev/ttyUSBn and socket://host:port (the emulators).
    if re.fullmatch(r"\d{8}", connection):
        return connection
    return ("serial", connection)


def _no_delay(motor: Any) -> None:
    """Send each APT frame at once over a ``socket://`` connection (a no-op on USB).

    APT writes are small and often not answered (a move command), so Nagle's algorithm would hold the next query
    until the previous frame is acknowledged: about 40 ms per step on a TCP link.
    """
    sock = getattr(getattr(motor.instr, "instr", None), "_socket", None)
    if isinstance(sock, socket.socket):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def call_driver(thorlabs: Any, label: str, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` of a pylablib Thorlabs driver; its failures become :class:`DeviceError` of ``label``."""
    try:
        return fn(*args, **kwargs)
    except thorlabs.ThorlabsTimeoutError:
        raise DeviceTimeoutError(label, f"no answer to {what}") from None
    except thorlabs.ThorlabsError as err:
        raise DeviceError(label, f"{what} failed: {err}") from None
    except OSError as err:
        raise DeviceError(label, f"{what} failed: {err}") from None


def open_thorlabs(label: str, connection: str, timeout_s: float, driver: str) -> tuple[Any, Any]:
    """The pylablib ``Thorlabs`` module and its ``driver`` class opened on ``connection``, its timeout set."""
    try:
        from pylablib.devices import Thorlabs
    except ImportError:
        raise MissingExtraError("pylablib") from None
    try:
        with warnings.catch_warnings():
            # pylablib warns of a model it does not know and goes on; the identity check after it refuses one.
            warnings.filterwarnings("ignore", "unexpected (piezo motor|stage) model", UserWarning)
            if driver == "KinesisMotor":
                device = Thorlabs.KinesisMotor(_connection(connection), scale="step")
            else:
                device = getattr(Thorlabs, driver)(_connection(connection))
        device.instr.set_timeout(timeout_s)
        _no_delay(device)
    except Exception as err:  # pylablib raises backend-specific errors
        raise DeviceError(label, f"cannot connect through {connection!r}: {err}") from None
    return Thorlabs, device


class KinesisActuator:
    """One axis. Methods return plain values; every failure is a :class:`DeviceError` naming the controller.

    :param name: the axis name (for messages).
    :param connection: serial number, device path or pyserial URL.
    :param expected_serial: the serial number the config expects; a mismatch refuses the device.
    :param expected_model: the expected model string (KST101).
    :param timeout_s: the timeout of one query.
    """

    def __init__(
        self, name: str, connection: str, expected_serial: str, expected_model: str = "KST101", timeout_s: float = 1.0
    ) -> None:
        self.name = name
        self.label = f"actuator {name} ({expected_model} {expected_serial})"
        self._thorlabs, self._motor = open_thorlabs(self.label, connection, timeout_s, "KinesisMotor")
        try:
            info = self.info()
            check_identity(self.label, info.serial, info.model, expected_serial, expected_model)
        except Exception:
            self.close()
            raise

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        return call_driver(self._thorlabs, self.label, what, fn, *args, **kwargs)

    def info(self) -> ControllerInfo:
        """Serial number, model and firmware, as the controller reports them."""
        info = self._call("device info", self._motor.get_device_info)
        return ControllerInfo(serial=str(info.serial_no), model=str(info.model_no), firmware=str(info.fw_ver))

    def settings(self) -> ControllerSettings:
        """The stored velocity, acceleration and backlash correction, in steps (pylablib's ``scale="step"``).

        The controller keeps velocity and acceleration in internal units (×53.68 and ×0.011001 for a KST101);
        pylablib converts them to steps/s and steps/s² with the scale the driver is pinned to.
        """
        velocity = self._call("velocity parameters", self._motor.get_velocity_parameters)
        general = self._call("general move parameters", self._motor.get_gen_move_parameters)
        return ControllerSettings(
            max_velocity_steps_per_s=float(velocity.max_velocity),
            acceleration_steps_per_s2=float(velocity.acceleration),
            backlash_steps=float(general.backlash_distance),
        )

    def position(self) -> int:
        """The controller's counter (steps)."""
        return int(self._call("position query", self._motor.get_position, scale=False))

    def move_by(self, steps: int) -> None:
        """Start a relative move (returns at once)."""
        self._call(f"move by {steps}", self._motor.move_by, int(steps), scale=False)

    def is_moving(self) -> bool:
        """Whether the axis is still moving."""
        return bool(self._call("status query", self._motor.is_moving))

    def stop(self) -> None:
        """Stop at once (APT MOVE_STOP, immediate), without waiting for the reply."""
        self._call("stop", self._motor.stop, immediate=True, sync=False)

    def close(self) -> None:
        """Release the connection; never raises."""
        with contextlib.suppress(Exception):  # closing must never mask the error that led here
            self._motor.close()


def open_axes(axes: list[Any], timeout_s: float, retries: int) -> list[KinesisActuator]:
    """The one axis of a KST101 (``axes``: its ``lab.actuators`` entry)."""
    (axis,) = axes
    return [KinesisActuator(axis.name, axis.connection or axis.serial, axis.serial, expected_model(axis), timeout_s)]
