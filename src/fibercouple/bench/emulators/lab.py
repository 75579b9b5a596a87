"""A whole emulated table: KST101 or KIM101 controllers and two PM160 meters on loopback, driven by one optics model.

A cavity testbed (``testbed.model = "cavity"``) has a scope on the cavity's transmission instead of the fiber meter.

``fibercouple lab emulate`` runs one in the foreground, so the whole lab workflow (``lab check``, ``rollout``,
``train``, ``evaluate``) can be tried without hardware; the tests run the real drivers against it.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fibercouple.bench.emulators.apt import KST101Emulator
from fibercouple.bench.emulators.picomotor import Picomotor8742Emulator
from fibercouple.bench.emulators.piezo import KIM101Emulator
from fibercouple.bench.emulators.scope import CavityScan, ScopeEmulator
from fibercouple.bench.emulators.scpi import DMMEmulator, PM160Emulator
from fibercouple.bench.emulators.table import EmulatedTable
from fibercouple.config import ActuatorConfig, Config, LabConfig, MeterConfig, ScopeConfig
from fibercouple.config.cavity import CavityConfig
from fibercouple.optics.actuators import load_dead_zone_csv, paper_dead_zones
from fibercouple.optics.cavity import CavityCoupling

#: The paper lab's serial numbers (SPEC §2.1), used when the config names none.
PAPER_ACTUATOR_SERIALS = ("26004585", "26004587", "26003852", "26003794")
PAPER_FIBER_METER, PAPER_REFERENCE_METER = "1922851", "1922850"
#: The serial numbers of emulated KIM101s when the config names none (one per four axes).
KIM101_SERIALS = ("97000001", "97000002", "97000003", "97000004")
#: The serial numbers of emulated Picomotor 8742s when the config names none (one per four axes).
PICOMOTOR_SERIALS = ("13991", "13992", "13993", "13994")
#: The scope of an emulated cavity table when the config names none: a Rigol on a 100 Hz ramp, HG00 at 0.5 ms.
DEFAULT_SCOPE = {"family": "rigol", "resource": "TCPIP::127.0.0.1::0::SOCKET", "serial": "DS1ZA000000001",
                 "fsr_s": 0.01, "hg00_at_s": 0.0005}  # fmt: skip

Controller = KST101Emulator | KIM101Emulator | Picomotor8742Emulator

#: The controllers the emulator speaks the wire protocol of.
EmulatedKind = Literal["kst101", "kim101", "picomotor8742"]
#: Each kind's step rate when none is given (steps/s): a KST101 cube's move velocity as the paper lab's table used it,
#: the KIM101's highest step rate in the APT protocol (1–2000) and the 8742's default and highest for a standard
#: Picomotor (its manual: 2000; 1750 for a tiny one).
DEFAULT_STEP_RATE = {"kst101": 10_000.0, "kim101": 2000.0, "picomotor8742": 2000.0}


def _port(text: str | None) -> int:
    match = re.search(r":(\d+)(?:::SOCKET)?$", text or "")
    return int(match.group(1)) if match else 0


@dataclass
class EmulatedLab:
    """The emulated instruments of ``cfg``'s table (the testbed's optics, the lab section's serials and ports).

    :param velocity_steps_per_s: every controller's step rate; none = each kind's (``DEFAULT_STEP_RATE``), the speed
        of the real instrument, so that every emulated figure of table time is a real one. A faster one is for tests.
    :param time_scale: emulated seconds per real second.
    :param ports: take the ports from ``cfg.lab`` (True) or let the OS choose free ones (False, for tests).
    :param port_base: listen on consecutive ports from this one instead (the controllers in axis order, then the
        fiber meter and the reference meter), so that two emulated tables on one computer do not collide.
    :param actuator_kind: the controllers when ``cfg.lab.actuators`` names none: a KST101 per axis, or a KIM101 or a
        Picomotor 8742 per four axes (channels 1–4). With a ``testbed.actuator_model`` of ``inertia`` or
        ``picomotor``, the emulated steps backward are ``testbed.step_backward_ratio`` of those forward.
    """

    cfg: Config
    velocity_steps_per_s: float | None = None
    time_scale: float = 1.0
    ports: bool = False
    seed: int = 0
    port_base: int | None = None
    actuator_kind: EmulatedKind = "kst101"
    controllers: list[Controller] = field(default_factory=list)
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
            calibration=(lab.calibration_slope, lab.calibration_offset_w),
            meter_noise_relative=tb.meter_noise_relative,
            time_scale=self.time_scale,
            seed=self.seed,
        )
        figures = tb.step_size_figures()
        if figures is not None:
            ratios = np.broadcast_to(np.asarray(figures.backward_ratio, dtype=np.float64), (cfg.n_axes,))
            for axis, ratio in zip(self.table.axes, ratios, strict=True):
                axis.gain_backward = float(ratio)
        self.actuators = self._actuators()
        for axis, given in zip(self.table.axes, self.actuators, strict=True):
            axis.velocity_steps_per_s = self.velocity_steps_per_s or DEFAULT_STEP_RATE.get(given.kind, 10_000.0)
        shared: dict[str, KIM101Emulator | Picomotor8742Emulator] = {}  # the controllers of several axes
        links: dict[str, Picomotor8742Emulator] = {}  # the 8742 at each connection of a daisy chain
        for i, given in enumerate(self.actuators):
            port = self._port_of(len(self.controllers), _port(given.connection) if self.ports else 0)
            if given.kind == "kst101":
                self.controllers.append(KST101Emulator(given.serial, self.table, i, port=port))
            elif given.serial in shared:
                shared[given.serial].axes.append(i)
            elif given.address is not None and given.connection in links:  # behind the chain's first controller
                host = links[given.connection]
                unit = Picomotor8742Emulator(given.serial, self.table, [i], address=given.address, link=host)
                host.chained.append(unit)
                shared[given.serial] = unit
            else:
                emulator = KIM101Emulator if given.kind == "kim101" else Picomotor8742Emulator
                made = emulator(given.serial, self.table, [i], port=port)
                if isinstance(made, Picomotor8742Emulator) and given.address is not None:
                    made.address = given.address
                    links[str(given.connection)] = made
                shared[given.serial] = made
                self.controllers.append(made)
        n_controllers = len(self.controllers)
        self.scope = self._scope_config()
        if self.scope is not None:
            self.fiber = self._scope(self.scope, coupling, n_controllers)
        else:
            self.fiber = self._meter(lab.fiber_meter, PAPER_FIBER_METER, self.table.fiber_power_w, n_controllers)
        self.reference = self._meter(
            lab.reference_meter, PAPER_REFERENCE_METER, self.table.reference_power_w, n_controllers + 1
        )
        self._ticking = threading.Event()
        #: set when the first client connects to any of the instruments (``lab emulate``'s fault clock starts then).
        self.connected = threading.Event()
        for controller in self.controllers:
            controller.on_connect = self.connected.set
        self.fiber.on_connect = self.reference.on_connect = self.connected.set

    def _meter(
        self, given: MeterConfig | None, serial: str, read_power_w: Callable[[], float], index: int
    ) -> PM160Emulator:
        """A PM160, or for an scpi meter a DMM on a photodiode whose volts, times the config's scale, are the watts."""
        port = self._port_of(index, _port(given.resource) if self.ports and given else 0)
        if given is not None and given.kind == "scpi":
            return DMMEmulator(given.serial, read_power_w, model=given.expected_model, port=port,
                               volts_per_w=1.0 / given.scale)  # fmt: skip
        return PM160Emulator(given.serial if given else serial, read_power_w, port=port)

    def _scope_config(self) -> ScopeConfig | None:
        """The lab's scope; for a cavity testbed without one, a Rigol with the testbed's finesse."""
        if self.cfg.lab.scope is not None:
            return self.cfg.lab.scope
        if self.cfg.testbed.model != "cavity":
            return None
        finesse = (self.cfg.testbed.cavity or CavityConfig()).finesse
        return ScopeConfig.model_validate(DEFAULT_SCOPE | {"finesse": finesse})

    def _scope(self, scope: ScopeConfig, coupling: object, index: int) -> ScopeEmulator:
        """A scope on the cavity's transmission, its ramp as the lab's settings say (one FSR per record)."""
        if not isinstance(coupling, CavityCoupling):
            raise ValueError(
                "lab.scope reads a cavity's trace: the emulated table needs testbed.model = 'cavity' "
                f"(got {self.cfg.testbed.model!r})"
            )
        optics = self.cfg.testbed.cavity or CavityConfig()
        scan = CavityScan(self.table, coupling, scope.fsr_s, scope.hg00_at_s, noise_v=optics.detector_noise,
                          seed=self.seed, bow=optics.scan_nonlinearity)  # fmt: skip
        port = self._port_of(index, _port(scope.resource) if self.ports else 0)
        return ScopeEmulator(scope.serial, family=scope.family, model=scope.expected_model, port=port, scan=scan,
                             record_s=scope.fsr_s, time_scale=self.time_scale)  # fmt: skip

    def _actuators(self) -> list[ActuatorConfig]:
        """Every axis's controller: as ``cfg.lab.actuators`` gives it, else ``actuator_kind`` with default serials."""
        cfg = self.cfg
        axes = []
        for i, name in enumerate(cfg.testbed.axis_names):
            if i < len(cfg.lab.actuators):
                axes.append(cfg.lab.actuators[i])
            elif self.actuator_kind == "kim101":
                serial = KIM101_SERIALS[i // 4] if i < 16 else f"9700{i // 4:04d}"
                axes.append(ActuatorConfig(name=name, kind="kim101", serial=serial, channel=i % 4 + 1))
            elif self.actuator_kind == "picomotor8742":
                serial = PICOMOTOR_SERIALS[i // 4] if i < 16 else f"{14000 + i // 4}"
                axes.append(
                    ActuatorConfig(
                        name=name, kind="picomotor8742", serial=serial, channel=i % 4 + 1, connection="127.0.0.1"
                    )
                )
            else:
                serial = PAPER_ACTUATOR_SERIALS[i] if i < 4 else f"2600{i:04d}"
                axes.append(ActuatorConfig(name=name, serial=serial))
        return axes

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
                ActuatorConfig(
                    name=n,
                    kind=a.kind,
                    serial=a.serial,
                    channel=a.channel,
                    connection=self.controller(n).url,
                    address=a.address,
                ).model_dump()
                for n, a in zip(self.cfg.testbed.axis_names, self.actuators, strict=True)
            ],
            fiber_meter=None if self.scope is not None else self._meter_config(self.cfg.lab.fiber_meter, self.fiber),
            scope=None if self.scope is None else self.scope.model_dump() | {"resource": self.fiber.resource},
            reference_meter=self._meter_config(self.cfg.lab.reference_meter, self.reference),
        )
        return LabConfig.model_validate(base)

    @staticmethod
    def _meter_config(given: MeterConfig | None, meter: PM160Emulator) -> dict[str, object]:
        """The config's meter (its kind and scale) at the emulator's address, or a PM160's."""
        if given is None:
            return MeterConfig(resource=meter.resource, serial=meter.serial).model_dump()
        return given.model_dump() | {"resource": meter.resource}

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

    def controller(self, axis_name: str) -> Controller:
        """The emulated controller of ``axis_name`` (a KIM101 drives up to four axes)."""
        serial = self.actuators[list(self.cfg.testbed.axis_names).index(axis_name)].serial
        chained = [u for c in self.controllers if isinstance(c, Picomotor8742Emulator) for u in c.chained]
        return next(c for c in [*self.controllers, *chained] if c.serial == serial)
