"""The 8742 driver's own parsing: its identity reply and its connection string."""

from __future__ import annotations

import pytest

from fibercouple.bench.lab.devices.picomotor import _connection, parse_identity
from fibercouple.bench.lab.kinds import check_actuators, expected_model
from fibercouple.config import load_config
from fibercouple.errors import ConfigError


def test_the_identity_reply_gives_serial_model_and_firmware() -> None:
    info = parse_identity("New_Focus 8742 v2.2 08/01/13 13991")
    assert (info.serial, info.model, info.firmware) == ("13991", "8742", "2.2")
    with pytest.raises(ValueError, match="is not an 8742 identity"):
        parse_identity("8742")


def test_a_connection_is_ethernet_or_the_nth_usb_controller() -> None:
    assert _connection("192.168.0.2") == ("192.168.0.2", "network")
    assert _connection("127.0.0.1:47301") == ("127.0.0.1:47301", "network")
    assert _connection("usb:1") == (1, "pyusb")
    with pytest.raises(ValueError, match="usb:N needs the controller's index"):
        _connection("usb:first")


def test_a_picomotor_axis_needs_its_channel_and_its_connection() -> None:
    def check(axis: str) -> None:
        check_actuators(load_config(None, [f"lab.actuators=[{{name='m1x', kind='picomotor8742', {axis}}}]"]).lab)

    with pytest.raises(ConfigError, match="axis m1x is a picomotor8742 and needs its channel"):
        check("serial='13991', connection='h'")
    with pytest.raises(ConfigError, match="axis m1x is a picomotor8742 and needs its connection"):
        check("serial='13991', channel=1")
    check("serial='13991', channel=1, connection='h'")
    cfg = load_config(
        None, ["lab.actuators=[{name='m1x', kind='picomotor8742', serial='13991', channel=1, connection='h'}]"]
    )
    assert expected_model(cfg.lab.actuators[0]) == "8742"
