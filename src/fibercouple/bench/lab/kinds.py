"""The kinds of motor controller a table's axes can be driven by, and what each needs of its axes' settings.

One registry: the built-in kinds (a KST101 stepper cube, a KIM101 piezo-inertia cube, a New Focus Picomotor 8742)
and the kinds another package registers through the ``fibercouple.actuators`` entry points (docs/lab.md, "Adding a
kind of controller"). The schema (:class:`~fibercouple.config.ActuatorConfig`) keeps only the shape of an axis'
settings; :func:`check_actuators` checks them against their kind before anything is opened, and
:func:`open_controller` opens a controller by its kind's opener.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fibercouple.config import ActuatorConfig, LabConfig
from fibercouple.errors import ConfigError

#: The entry-point group where another package registers a kind of controller: ``name = "module:function"``, the
#: function called as ``open(axes, timeout_s, retries)`` with the axes of one controller.
ENTRY_POINT_GROUP = "fibercouple.actuators"


@dataclass(frozen=True)
class ControllerKind:
    """One kind of controller: how it is opened and what its axes' settings must say.

    :param model: the model string it reports (its ``*IDN?`` or hardware info); "" for a registered kind, whose
        axes must give ``model`` so that another controller at that address is refused.
    :param opener: ``module:function`` that opens one controller and returns its axes.
    :param channels: the motors one controller drives (one moving at a time); 1 = one axis, no channel setting.
    :param needs_connection: whether ``connection`` must be given (an 8742 has no serial port of its own).
    :param chains: whether controllers of this kind share a connection as a daisy chain, told apart by ``address``.
    :param step_nm: the actuator travel of one step (nm), nominal: what the reports convert steps to µm with
        (None: not known for the kind).
    :param step_source: where ``step_nm`` comes from, for the report.
    """

    name: str
    model: str
    opener: str
    channels: int = 1
    needs_connection: bool = False
    chains: bool = False
    step_nm: float | None = None
    step_source: str = ""


#: The built-in kinds, in the order the errors list them.
BUILT_IN: dict[str, ControllerKind] = {
    k.name: k
    for k in (
        ControllerKind(
            "kst101",
            "KST101",
            "fibercouple.bench.lab.devices.kinesis:open_axes",
            step_nm=1e6 / 2_184_533.33,
            step_source="a KST101 microstep of a Z8/ZFS actuator, 2 184 533 per mm",
        ),
        ControllerKind(
            "kim101",
            "KIM101",
            "fibercouple.bench.lab.devices.piezo:open_axes",
            channels=4,
            step_nm=20.0,
            step_source="a PIA piezo-inertia step, nominal (it varies by direction and load)",
        ),
        ControllerKind(
            "picomotor8742",
            "8742",
            "fibercouple.bench.lab.devices.picomotor:open_axes",
            channels=4,
            needs_connection=True,
            chains=True,
            step_nm=30.0,
            step_source="a Picomotor step, nominal (below 30 nm; it varies by direction and load)",
        ),
    )
}


def registered_kinds() -> dict[str, ControllerKind]:
    """The kinds that installed packages register, beside the built-in (a built-in name cannot be taken over)."""
    from importlib.metadata import entry_points

    return {
        ep.name: ControllerKind(ep.name, "", ep.value, channels=4)
        for ep in entry_points(group=ENTRY_POINT_GROUP)
        if ep.name not in BUILT_IN
    }


def controller_kinds() -> dict[str, ControllerKind]:
    """Every kind an axis can name: the built-in ones, then the registered ones."""
    return {**BUILT_IN, **registered_kinds()}


def kind_of(axis: ActuatorConfig) -> ControllerKind:
    """The kind that drives ``axis``, refused with a sentence naming the kinds there are."""
    kinds = controller_kinds()
    if axis.kind not in kinds:
        raise ConfigError(
            f"lab.actuators: axis {axis.name} has kind = {axis.kind!r}, which no installed package provides; "
            f"expected one of {', '.join(kinds)}"
        )
    return kinds[axis.kind]


def expected_model(axis: ActuatorConfig) -> str:
    """The model string the axis' controller must report: its ``model``, or its kind's."""
    return axis.model or kind_of(axis).model


def check_actuators(cfg: LabConfig) -> None:
    """Refuse, before anything is opened, an axis whose settings its kind cannot take (with the fix in the message)."""
    for axis in cfg.actuators:
        _check_axis(axis, kind_of(axis))
    _check_daisy_chains(cfg.actuators)


def _check_axis(axis: ActuatorConfig, kind: ControllerKind) -> None:
    where = f"lab.actuators: axis {axis.name}"
    if not kind.model and axis.model is None:
        raise ConfigError(
            f"{where} is a {kind.name} (a registered kind) and needs its model, so that another controller at that "
            "address is refused"
        )
    if kind.channels > 1 and axis.channel is None:
        raise ConfigError(f"{where} is a {kind.name} and needs its channel (1–{kind.channels}): set channel = 1 … 4")
    if kind.channels > 1 and axis.channel is not None and axis.channel > kind.channels:
        raise ConfigError(f"{where} has channel = {axis.channel}, but a {kind.name} has {kind.channels} channels")
    if kind.channels == 1 and axis.channel is not None:
        several = " or ".join(f'"{k.name}"' for k in BUILT_IN.values() if k.channels > 1)
        raise ConfigError(
            f"{where} has channel = {axis.channel}, but a {kind.name} drives one axis and has no channels; remove "
            f"channel or set kind = {several}"
        )
    if kind.needs_connection and axis.connection is None:
        raise ConfigError(f"{where} is a {kind.name} and needs its connection: HOST or HOST:PORT (Ethernet) or usb:N")
    if axis.address is not None and not kind.chains:
        raise ConfigError(
            f"{where} has address = {axis.address}, but only a picomotor8742 is reached through a daisy chain; "
            f"remove address (a {kind.name} has its own connection)"
        )


def _chained(axis: ActuatorConfig, kinds: dict[str, ControllerKind]) -> bool:
    kind = kinds.get(axis.kind)
    return kind is not None and kind.chains and axis.connection is not None


def _check_daisy_chains(actuators: Sequence[ActuatorConfig]) -> None:
    """Controllers that share a connection are a daisy chain: each needs its own address, and one controller one."""
    chains: dict[str, dict[str, ActuatorConfig]] = {}
    kinds = controller_kinds()  # the installed packages' entry points are read once
    for axis in actuators:
        if _chained(axis, kinds):
            chains.setdefault(axis.connection or "", {}).setdefault(axis.serial, axis)
        first = chains.get(axis.connection or "", {}).get(axis.serial)
        if first is not None and first.address != axis.address:
            raise ConfigError(
                f"lab.actuators: axes {first.name} and {axis.name} are on the controller {axis.serial} but give it "
                f"the addresses {first.address} and {axis.address}; one controller has one address"
            )
    for connection, controllers in chains.items():
        if len(controllers) < 2:
            continue
        unaddressed = [a for a in controllers.values() if a.address is None]
        if unaddressed:
            raise ConfigError(
                f"lab.actuators: the 8742s {', '.join(controllers)} share the connection {connection!r}, a daisy "
                f"chain, so each needs its address; axis {unaddressed[0].name} (controller {unaddressed[0].serial}) "
                "has none: set address = 1 … 31 (the 8742's front panel or its SA? reply)"
            )
        addresses = [a.address for a in controllers.values() if a.address is not None]
        if len(set(addresses)) != len(addresses):
            twice = sorted({a for a in addresses if addresses.count(a) > 1})[0]
            raise ConfigError(
                f"lab.actuators: two 8742s on the connection {connection!r} have the address {twice}; each "
                "controller of a daisy chain needs its own"
            )


def controller_groups(cfg: LabConfig) -> list[list[ActuatorConfig]]:
    """The axes of ``cfg`` grouped by what is opened at once, in the order they first appear.

    A controller's axes go together (a KIM101's channels), and so do the controllers of one daisy chain: they share
    the connection of the one cabled to the computer.
    """
    groups: dict[str, list[ActuatorConfig]] = {}
    kinds = controller_kinds()
    for axis in cfg.actuators:
        key = f"{axis.kind} link {axis.connection}" if _chained(axis, kinds) else axis.serial
        groups.setdefault(key, []).append(axis)
    return list(groups.values())


def open_controller(axes: list[ActuatorConfig], timeout_s: float, retries: int) -> list[Any]:
    """Open one controller and return its axes, by its kind's opener (built in, or a registered entry point)."""
    module_name, _, function = kind_of(axes[0]).opener.partition(":")
    open_axes = getattr(importlib.import_module(module_name), function)
    return list(open_axes(axes, timeout_s, retries))
