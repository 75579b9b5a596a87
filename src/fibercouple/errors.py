"""One family for every error fibercouple raises on purpose, each a sentence a person can act on.

```
FiberCoupleError
├── ConfigError             a setting or an override is invalid (also a ValueError)
│   └── MissingExtraError   a driver library of an optional extra is not installed (also an ImportError)
├── DataFileError           a calibration or measurement file is missing or cannot be read (also a ValueError)
├── InUseError              another process holds the run folder or the table
├── LockFileError           the lock file of a run folder or an instrument cannot be made
├── BenchError              the bench could not do what was asked; nothing unsafe happened
│   ├── DeviceError         an instrument failed or does not match the configuration
│   │   └── DeviceTimeoutError
│   ├── SafetyError         the safety guard acted
│   │   ├── SafetyLimitError    a move was refused: it would leave the window or exceed the step limit
│   │   └── EmergencyStopError  the guard was stopped
│   ├── LaserTimeoutError   the laser stayed off longer than allowed
│   ├── ResetError          the reset procedure found no light
│   └── BenchClosedError    the bench was used after close()
└── RunError                a run folder or checkpoint cannot be used
    ├── RunDirError
    ├── CheckpointError
    └── RunAbortedError     training stopped on a bench error; the message says how to continue
```

:mod:`fibercouple.locks` raises :class:`InUseError` and :class:`LockFileError`. The command line catches
:class:`FiberCoupleError` once and prints its message as one line, and an ``OSError`` of the file system (a path
that cannot be made, a full disk) as a sentence that names the path. Anything else — a ``ValueError`` or
``TypeError`` from a programming mistake — keeps its traceback. This module imports nothing from
the package, so every layer may raise these errors; the layers re-export the ones they own.
"""

from __future__ import annotations


class FiberCoupleError(Exception):
    """The base of every error that fibercouple raises on purpose; its message is meant for the user."""


class ConfigError(FiberCoupleError, ValueError):
    """A setting is invalid; the message names the key, the value and what is allowed."""


class MissingExtraError(ConfigError, ImportError):
    """A driver library of the ``lab`` extra is not installed."""

    def __init__(self, package: str) -> None:
        """Name the missing ``package`` and the pip extra that installs it."""
        super().__init__(
            f"the lab drivers need {package}: install them with pip install 'fibercouple[lab]' "
            "(pylablib, pyvisa, pyvisa-py, pyserial)"
        )


class DataFileError(FiberCoupleError, ValueError):
    """A calibration or measurement file is missing or does not hold what its format needs.

    The message names the file and what is wrong.
    """


class InUseError(FiberCoupleError):
    """Another process holds the run folder or the instrument; the message names its PID and command."""


class LockFileError(FiberCoupleError):
    """The lock file of a run folder or an instrument cannot be made (a folder that does not exist, no permission)."""


# -- the bench ------------------------------------------------------------------------------------------------
class BenchError(FiberCoupleError):
    """The bench (the table or the testbed) could not do what was asked."""


class DeviceError(BenchError):
    """An instrument failed or does not match the configuration.

    :param device: what failed, with its serial number (e.g. ``"actuator m1x (KST101 26004585)"``).
    """

    def __init__(self, device: str, message: str) -> None:
        """Prefix ``message`` with the device's name."""
        super().__init__(f"{device}: {message}")
        self.device = device
        self.detail = message  # the message without the device's name


class IdentityError(DeviceError):
    """An instrument answered, and it is not the one the configuration names (another serial number or model)."""


class DeviceTimeoutError(DeviceError):
    """An instrument did not answer in time."""


class SafetyError(BenchError):
    """The safety guard acted: a move was refused or stopped."""


class SafetyLimitError(SafetyError):
    """A command was refused because it would leave the travel window or exceed the maximum step."""


class EmergencyStopError(SafetyError):
    """The guard was stopped; no move is accepted until :meth:`SafetyGuard.clear_stop`."""


class LaserTimeoutError(BenchError):
    """The laser stayed off longer than the configured timeout."""


class ResetError(BenchError):
    """The reset procedure could not reach P_min; the message says what was tried."""


class BenchClosedError(BenchError):
    """The bench was used after :meth:`close`."""


# -- runs -----------------------------------------------------------------------------------------------------
class RunError(FiberCoupleError):
    """A run folder or one of its checkpoints cannot be used."""


class RunDirError(RunError):
    """A run folder is missing, incomplete or does not match what was asked."""


class CheckpointError(RunError):
    """A checkpoint is missing, incomplete or does not fit the run."""


class TravelExhaustedError(BenchError):
    """An axis reached the edge of its safety window while the optimum drifts on past it (``hold``)."""


class RunAbortedError(RunError):
    """A run or a hold stopped on a bench or disk error (device, laser, reset, safety, a full disk).

    The message says how to continue.
    """
