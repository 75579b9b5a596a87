"""A kind of controller from outside the package, as a ``fibercouple.actuators`` entry point would give it.

Its axes drive the emulated table's axes directly (in this process): what a third-party driver must provide is the
``Actuator`` protocol, and the table's guard, stops and locks come with it.
"""

from __future__ import annotations

from typing import Any

from fibercouple.bench.emulators.table import EmulatedTable
from fibercouple.bench.lab.devices.base import ControllerInfo, ControllerSettings

#: The table the axes drive (set by the test).
TABLE: dict[str, EmulatedTable] = {}


class TableAxis:
    """Axis ``index`` of the emulated table, under the name the config gives it."""

    def __init__(self, name: str, index: int, serial: str) -> None:
        self.name, self.index, self.serial = name, index, serial
        self.label = f"actuator {name} (FAKE1 {serial})"
        self.stops = 0

    def info(self) -> ControllerInfo:
        return ControllerInfo(serial=self.serial, model="FAKE1", firmware="0.1")

    def settings(self) -> ControllerSettings:
        return ControllerSettings(max_velocity_steps_per_s=1e5, acceleration_steps_per_s2=1e6, backlash_steps=0.0)

    def position(self) -> int:
        table = TABLE["table"]
        with table.lock:
            table.update()
            return round(table.axes[self.index].counter)

    def move_by(self, steps: int) -> None:
        table = TABLE["table"]
        with table.lock:
            axis = table.axes[self.index]
            axis.start_move(axis.counter + steps, table.now())

    def is_moving(self) -> bool:
        table = TABLE["table"]
        with table.lock:
            table.update()
            return table.axes[self.index].moving

    def stop(self) -> None:
        self.stops += 1
        table = TABLE["table"]
        with table.lock:
            table.axes[self.index].stop(table.now())

    def close(self) -> None:
        pass


def open_axes(axes: list[Any], timeout_s: float, retries: int) -> list[TableAxis]:
    """The opener an entry point names: one controller's axes (here each on the table axis its channel names)."""
    return [TableAxis(a.name, int(a.channel) - 1, a.serial) for a in axes]
