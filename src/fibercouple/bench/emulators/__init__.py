"""Wire-level emulators of the lab's instruments on loopback, driven by the virtual testbed's optics."""

from fibercouple.bench.emulators.apt import KST101Emulator
from fibercouple.bench.emulators.lab import EmulatedLab
from fibercouple.bench.emulators.scpi import PM160Emulator
from fibercouple.bench.emulators.table import EmulatedTable

__all__ = ["EmulatedLab", "EmulatedTable", "KST101Emulator", "PM160Emulator"]
