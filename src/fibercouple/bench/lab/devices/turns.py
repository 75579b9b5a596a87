"""Controllers of several open-loop axes that move one axis at a time (KIM101, Picomotor 8742), and their axes.

Such a controller drives one channel at a time, so the axes of one move take their turns: the first move asked for
runs, the next one starts when it has ended, and an axis reports itself moving while its move waits or runs. A move
of the table then lasts the sum of its axes' move times on one controller (side by side across controllers). Every
call to the controller holds its lock: it is one connection, which the table's threads share.
"""

from __future__ import annotations

import threading

from fibercouple.bench.lab.devices.base import ControllerInfo, ControllerSettings, check_identity

#: The channels of a four-channel controller.
CHANNELS = (1, 2, 3, 4)


class TurnTakingController:
    """What every one-channel-at-a-time controller shares; a driver implements the ``_device_*`` methods.

    :param label: the controller in messages ("controller KIM101 97101234").
    """

    def __init__(self, label: str) -> None:
        self.label = label
        self._lock = threading.RLock()
        self._running: int | None = None  # the channel whose move is under way
        self._waiting: list[tuple[int, int]] = []  # (channel, steps): the moves asked for, in order
        self._users = 0

    # -- what a driver implements (each call already holds the lock) -------------------------------------------
    def _device_info(self, label: str) -> ControllerInfo:
        raise NotImplementedError

    def _device_settings(self, label: str, channel: int) -> ControllerSettings:
        raise NotImplementedError

    def _device_position(self, label: str, channel: int) -> int:
        raise NotImplementedError

    def _device_move_by(self, label: str, channel: int, steps: int) -> None:
        raise NotImplementedError

    def _device_is_moving(self, label: str, channel: int) -> bool:
        raise NotImplementedError

    def _device_stop(self, label: str, channel: int) -> None:
        raise NotImplementedError

    def _device_close(self) -> None:
        raise NotImplementedError

    def _may_move(self, channel: int) -> bool:
        """Whether ``channel`` could be moving as far as the controller goes (a stop is sent to it then)."""
        return True

    def _confirm_identity(self, expected_serial: str, expected_model: str) -> None:
        """Refuse (and close) a controller whose serial number or model is not the config's."""
        try:
            info = self.info(self.label)
            check_identity(self.label, info.serial, info.model, expected_serial, expected_model)
        except Exception:
            self._device_close()
            raise

    # -- the axes' calls ---------------------------------------------------------------------------------------
    def axis(self, name: str, channel: int) -> ChannelAxis:
        """The axis ``name`` on ``channel`` (the controller closes when its last axis does)."""
        if channel not in CHANNELS:
            raise ValueError(f"the {self.label} has channels 1 to 4, not {channel}")
        self._users += 1
        return ChannelAxis(self, name, channel)

    def info(self, label: str) -> ControllerInfo:
        """Serial number, model and firmware, as the controller reports them."""
        with self._lock:
            return self._device_info(label)

    def settings(self, label: str, channel: int) -> ControllerSettings:
        """The channel's step rate (steps/s) and acceleration (steps/s²)."""
        with self._lock:
            return self._device_settings(label, channel)

    def position(self, label: str, channel: int) -> int:
        """The channel's step counter."""
        with self._lock:
            return int(self._device_position(label, channel))

    def move_by(self, label: str, channel: int, steps: int) -> None:
        """Start the move now if no other channel moves, else when the moves asked for before it have run.

        It asks the controller nothing more: a move is never repeated, so a lost reply must not fail it (the polls
        of :meth:`is_moving`, which are retried, find the end of the running move and start the next).
        """
        with self._lock:
            if self._running is None:
                self._start(label, channel, steps)
            else:
                self._waiting.append((channel, int(steps)))

    def is_moving(self, label: str, channel: int) -> bool:
        """Whether the channel's move runs or waits for its turn (the next one starts when this one has ended)."""
        with self._lock:
            # Only the running channel's answer can change anything: the others answer from what is known, so that
            # the table's poll of every axis costs one query of the controller, not one per axis.
            if self._running in (channel, None):
                self._advance(label)
            return self._running == channel or any(c == channel for c, _ in self._waiting)

    def stop(self, label: str, channel: int) -> None:
        """Drop the channel's waiting moves and tell it to stop: whether or not its move is known to run."""
        with self._lock:
            self._waiting = [(c, n) for c, n in self._waiting if c != channel]
            if self._running == channel:
                self._running = None
            if self._may_move(channel):  # a stop costs little; a channel believed still that moves costs a mount
                self._device_stop(label, channel)

    def _start(self, label: str, channel: int, steps: int) -> None:
        self._device_move_by(label, channel, int(steps))
        self._running = channel

    def _advance(self, label: str) -> None:
        """Once the running move has ended, start the next one asked for (the next after it, if that ends at once)."""
        while True:
            if self._running is not None:
                if self._device_is_moving(label, self._running):
                    return
                self._running = None
            if not self._waiting:
                return
            channel, steps = self._waiting.pop(0)
            self._start(label, channel, steps)

    def release(self) -> None:
        """One axis is done with the controller; the last one closes the connection (never raises)."""
        self._users -= 1
        if self._users <= 0:
            self._device_close()


class ChannelAxis:
    """One channel of a :class:`TurnTakingController`, as the table drives an axis (the ``Actuator`` protocol)."""

    def __init__(self, controller: TurnTakingController, name: str, channel: int) -> None:
        self.name = name
        self.channel = channel
        self.controller = controller
        self.label = f"actuator {name} ({controller.label.removeprefix('controller ')} channel {channel})"
        self._closed = False

    def info(self) -> ControllerInfo:
        """Serial number, model and firmware of the controller."""
        return self.controller.info(self.label)

    def settings(self) -> ControllerSettings:
        """The channel's step rate and acceleration."""
        return self.controller.settings(self.label, self.channel)

    def position(self) -> int:
        """The channel's step counter."""
        return self.controller.position(self.label, self.channel)

    def move_by(self, steps: int) -> None:
        """Start (or queue behind the controller's other channels) a relative move; returns at once."""
        self.controller.move_by(self.label, self.channel, steps)

    def is_moving(self) -> bool:
        """Whether the axis moves or waits for its turn."""
        return self.controller.is_moving(self.label, self.channel)

    def stop(self) -> None:
        """Stop the axis and drop its waiting move."""
        self.controller.stop(self.label, self.channel)

    def close(self) -> None:
        """Release the axis (the controller closes with its last axis); never raises."""
        if not self._closed:
            self._closed = True
            self.controller.release()
