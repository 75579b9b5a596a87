"""What every driver of the table shares.

What the table asks of an axis and of a meter (:class:`Actuator`, :class:`PowerMeter`), a controller's and a meter's
identity and a controller's stored settings, the identity check, and the instruments' errors: every driver imports
these from here; no driver imports another vendor's.
"""

from __future__ import annotations

import contextlib
import socket
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from fibercouple.bench.lab.devices.errors import (
    DeviceError,
    DeviceTimeoutError,
    IdentityError,
    MissingExtraError,
    check_identity,
)

__all__ = [
    "Actuator",
    "ControllerInfo",
    "ControllerSettings",
    "DeviceError",
    "DeviceTimeoutError",
    "IdentityError",
    "MeterInfo",
    "MissingExtraError",
    "PowerMeter",
    "check_identity",
    "check_refusals",
    "error_queue",
    "identity_of",
    "open_visa",
    "refusals",
    "visa_call",
    "visa_no_delay",
]

T = TypeVar("T")


@dataclass(frozen=True)
class ControllerInfo:
    """A controller's identity, as it reports it."""

    serial: str
    model: str
    firmware: str


@dataclass(frozen=True)
class ControllerSettings:
    """The motion settings stored in a controller, as ``lab check`` reads them back (never changed here)."""

    max_velocity_steps_per_s: float
    acceleration_steps_per_s2: float
    backlash_steps: float


@dataclass(frozen=True)
class MeterInfo:
    """A meter's identity, from ``*IDN?``."""

    vendor: str
    model: str
    serial: str
    firmware: str


class Actuator(Protocol):
    """One motor axis as the table drives it (:class:`~fibercouple.bench.lab.devices.kinesis.KinesisActuator`).

    Every method raises :class:`DeviceError` naming the controller when it fails.
    """

    name: str
    label: str

    def info(self) -> ControllerInfo:
        """Serial number, model and firmware, as the controller reports them."""
        ...

    def settings(self) -> ControllerSettings:
        """The stored velocity (steps/s), acceleration (steps/s²) and backlash correction (steps)."""
        ...

    def position(self) -> int:
        """The controller's counter (steps)."""
        ...

    def move_by(self, steps: int) -> None:
        """Start a relative move and return at once."""
        ...

    def is_moving(self) -> bool:
        """Whether the axis is still moving."""
        ...

    def stop(self) -> None:
        """Stop at once, without waiting for the reply."""
        ...

    def close(self) -> None:
        """Release the connection; never raises."""
        ...


class PowerMeter(Protocol):
    """A power meter (:class:`~fibercouple.bench.lab.devices.powermeter.VisaPowerMeter`)."""

    label: str
    wavelength_nm: float

    def info(self) -> MeterInfo:
        """Vendor, model, serial number and firmware, as the meter reports them."""
        ...

    def read_w(self) -> float:
        """One reading (W); NaN and the over-range marker come back as they are."""
        ...

    def close(self) -> None:
        """Release the connection; never raises."""
        ...


def visa_call(label: str, command: str, call: Callable[[], T], visa_error: type[Exception]) -> T:
    """``call()`` of a VISA instrument: a timeout (``visa_error``) or a broken connection as the table's errors."""
    try:
        return call()
    except visa_error as err:
        abbreviation = getattr(err, "abbreviation", type(err).__name__)
        raise DeviceTimeoutError(label, f"no answer to {command!r} ({abbreviation})") from None
    except (OSError, ValueError) as err:
        raise DeviceError(label, f"{command!r} failed: {err}") from None


def open_visa(label: str, resource: str, timeout_s: float) -> Any:
    """``resource`` opened through pyvisa-py, lines ended by LF, each command sent at once; a failure names it.

    pyvisa-py loads its GPIB backend at the first open; where gpib-ctypes is installed without a GPIB library it warns
    of that, which concerns GPIB resources only, so the warning is left out (a GPIB resource still fails to open,
    with that library's own message).
    """
    import pyvisa

    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "GPIB library not found", UserWarning)
            instrument = pyvisa.ResourceManager("@py").open_resource(
                resource, read_termination="\n", write_termination="\n", timeout=int(timeout_s * 1000)
            )
        visa_no_delay(instrument)
    except Exception as err:
        raise DeviceError(label, f"cannot open {resource!r}: {err}") from None
    return instrument


def visa_no_delay(instrument: Any) -> None:
    """Send each command of a ``::SOCKET`` resource at once (NI-VISA's default; pyvisa-py leaves Nagle on).

    Two writes in a row (arm, then the first "done yet?") would otherwise wait for the instrument's delayed
    acknowledgement of the first: 40 ms or more per reading. pyvisa-py lists VI_ATTR_TCPIP_NODELAY but cannot set
    it, so its session's socket is set directly. Other resources have no such socket: nothing to do.
    """
    import pyvisa.constants

    with contextlib.suppress(Exception):
        instrument.set_visa_attribute(pyvisa.constants.VI_ATTR_TCPIP_NODELAY, pyvisa.constants.VI_TRUE)
    with contextlib.suppress(Exception):
        sock = instrument.visalib.sessions[instrument.session].interface
        if isinstance(sock, socket.socket) and sock.type == socket.SOCK_STREAM:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


#: ``*ESR?``'s error bits (IEEE 488.2): query, device, execution and command errors.
ESR_ERRORS = 0x3C


def error_queue(query: Callable[[str], str], command: str = "SYST:ERR?") -> list[str]:
    """Every entry of an instrument's error queue (``command`` until it answers 0), emptied."""
    entries: list[str] = []
    for _ in range(32):  # a queue holds a few entries; an instrument that never says 0 is not waited on forever
        answer = query(command)
        if answer.split(",")[0].strip().lstrip("+") in ("0", "-0"):
            break
        entries.append(answer)
    return entries


def refusals(label: str, query: Callable[[str], str], command: str = "SYST:ERR?") -> list[str]:
    """What an instrument refused since ``*CLS``: none while ``*ESR?`` shows no error, else its error queue."""
    answer = query("*ESR?")
    try:
        status = int(float(answer))
    except ValueError:
        raise DeviceError(label, f"*ESR? answered {answer!r}, not a status byte") from None
    if not status & ESR_ERRORS:
        return []
    return error_queue(query, command) or [f"*ESR? {status}"]


def check_refusals(label: str, query: Callable[[str], str], what: str, command: str = "SYST:ERR?") -> None:
    """Refuse an instrument that refused ``what`` (:func:`refusals`), with what its error queue says."""
    refused = refusals(label, query, command)
    if refused:
        raise DeviceError(label, f"refused {what}: {'; '.join(refused)}")


def identity_of(label: str, answer: str) -> MeterInfo:
    """Vendor, model, serial number and firmware from an ``*IDN?`` answer."""
    parts = [p.strip() for p in answer.split(",")]
    if len(parts) < 4:
        raise DeviceError(label, f"unexpected *IDN? answer {','.join(parts)!r}")
    return MeterInfo(vendor=parts[0], model=parts[1], serial=parts[2], firmware=parts[3])
