"""A whole emulated table: four KST101 controllers and two PM160 meters on loopback, driven by one optics model.

``fibercouple lab emulate`` runs one in the foreground, so the whole lab workflow (``lab check``, ``rollout``,
``train``, ``evaluate``) can be tried without hardware; the tests run the real drivers against it.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from fibercouple.bench.emulators.apt import KST101Emulator
from fibercouple.bench.emulators.scpi import PM160Emulator
from fibercouple.bench.emulators.table import EmulatedTable
from fibercouple.config import ActuatorConfig, Config, LabConfig, MeterConfig
from fibercouple.optics.actuators import load_dead_zone_csv, paper_dead_zones

#: The paper lab's serial numbers (SPEC §2.1), used when the config names none.
PAPER_ACTUATOR_SERIALS = ("26004585", "26004587", "26003852", "26003794")
PAPER_FIBER_METER, PAPER_REFERENCE_METER = "1922851", "1922850"


def _port(text: str | None) -> int:
    match = re.search(r":(\d+)(?:::SOCKET)?$", text or "")
    return int(match.group(1)) if match else 0


@dataclass
class EmulatedLab:
    """The emulated instruments of ``cfg``'s table (the testbed's optics, the lab section's serials and ports).

    :param velocity_steps_per_s: the controllers' velocity (the real default depends on the cube's settings).
    :param time_scale: emulated seconds per real second.
    :param ports: take the ports from ``cfg.lab`` (True) or let the OS choose free ones (False, for tests).
    :param port_base: listen on consecutive ports from this one instead (the controllers in axis order, then the
        fiber meter and the reference meter), so that two emulated tables on one computer do not collide.
    """

    cfg: Config
    velocity_steps_per_s: float = 10_000.0
    time_scale: float = 1.0
    ports: bool = False
    seed: int = 0
    port_base: int | None = None
    controllers: list[KST101Emulator] = field(default_factory=list)
    fiber: PM160Emulator | None = None
    reference: PM160Emulator | None = None

    def __post_init__(self) -> None:
        cfg, tb = self.cfg, self.cfg.testbed
        rng = np.random.default_rng(self.seed)
        if tb.noise_factor > 0:
            zones = (
                [load_dead_zone_csv(p) for p in tb.dead_zone_files]
                if tb.dead_zone_files is not None
                else paper_dead_zones()
            )
            plays = [tb.noise_factor * float(z.sample(rng)) for z in zones]
        else:
            plays = [0.0] * cfg.n_axes
        coupling = tb.coupling()  # the paper's fit or the optics of a beam testbed, as the virtual bench's
        lab = cfg.lab
        self.table = EmulatedTable(
            coupling,
            np.rint(cfg.reset.neutral_steps),
            plays,
            self.velocity_steps_per_s,
            calibration=(lab.calibration_slope, lab.calibration_offset_w),
            meter_noise_relative=tb.meter_noise_relative,
            time_scale=self.time_scale,
            seed=self.seed,
        )
        for i in range(cfg.n_axes):
            given = lab.actuators[i] if i < len(lab.actuators) else None
            serial = given.serial if given else (PAPER_ACTUATOR_SERIALS[i] if i < 4 else f"2600{i:04d}")
            port = _port(given.connection if given else None) if self.ports else 0
            self.controllers.append(KST101Emulator(serial, self.table, i, port=self._port_of(i, port)))
        fiber_serial = lab.fiber_meter.serial if lab.fiber_meter else PAPER_FIBER_METER
        reference_serial = lab.reference_meter.serial if lab.reference_meter else PAPER_REFERENCE_METER
        self.fiber = PM160Emulator(
            fiber_serial,
            self.table.fiber_power_w,
            port=self._port_of(cfg.n_axes, _port(lab.fiber_meter.resource) if self.ports and lab.fiber_meter else 0),
        )
        self.reference = PM160Emulator(
            reference_serial,
            self.table.reference_power_w,
            port=self._port_of(
                cfg.n_axes + 1, _port(lab.reference_meter.resource) if self.ports and lab.reference_meter else 0
            ),
        )
        self._ticking = threading.Event()
        #: set when the first client connects to any of the instruments (``lab emulate``'s fault clock starts then).
        self.connected = threading.Event()
        for controller in self.controllers:
            controller.on_connect = self.connected.set
        self.fiber.on_connect = self.reference.on_connect = self.connected.set

    def _port_of(self, index: int, configured: int) -> int:
        return configured if self.port_base is None else self.port_base + index

    # -- running -----------------------------------------------------------------------------------------------
    def start(self) -> LabConfig:
        """Start every instrument; return the lab section that reaches them."""
        for controller in self.controllers:
            controller.start()
        assert self.fiber is not None and self.reference is not None
        self.fiber.start()
        self.reference.start()
        self._ticking.set()
        threading.Thread(target=self._tick, name="emulated-table", daemon=True).start()
        return self.lab_config()

    def _tick(self) -> None:
        # Moves complete on time (and MOVE_COMPLETED is pushed) even when nobody is asking.
        while self._ticking.is_set():
            self.table.update()
            time.sleep(0.002)

    def lab_config(self) -> LabConfig:
        """The ``[lab]`` section that reaches these emulators (serial numbers and loopback addresses)."""
        assert self.fiber is not None and self.reference is not None
        base = self.cfg.lab.model_dump()
        base.update(
            actuators=[
                ActuatorConfig(name=n, serial=c.serial, connection=c.url).model_dump()
                for n, c in zip(self.cfg.testbed.axis_names, self.controllers, strict=True)
            ],
            fiber_meter=MeterConfig(resource=self.fiber.resource, serial=self.fiber.serial).model_dump(),
            reference_meter=MeterConfig(resource=self.reference.resource, serial=self.reference.serial).model_dump(),
        )
        return LabConfig.model_validate(base)

    def close(self) -> None:
        """Stop every emulator."""
        self._ticking.clear()
        for controller in self.controllers:
            controller.close()
        for meter in (self.fiber, self.reference):
            if meter is not None:
                meter.close()

    def __enter__(self) -> EmulatedLab:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- faults ------------------------------------------------------------------------------------------------
    def laser(self, on: bool) -> None:
        """Switch the emulated laser on or off (the reference meter then reads its power or nothing)."""
        self.table.laser_on = on

    def controller(self, axis_name: str) -> KST101Emulator:
        """The emulated controller of ``axis_name``."""
        return self.controllers[list(self.cfg.testbed.axis_names).index(axis_name)]
