"""The emulated KST101 and KIM101 against an APT codec nobody here wrote (``thorlabs-apt-protocol``).

Its encoders build the requests a third-party client sends; its decoder reads every reply. The layouts it knows are
the protocol document's, so a reply it cannot decode, or decodes to other values, is one the real controller would
not give.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.apt import KST101Emulator
from fibercouple.bench.emulators.piezo import KIM101Emulator
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.config import Config
from fibercouple.errors import EmergencyStopError
from tests.integration.conftest import lab_config

apt = pytest.importorskip("thorlabs_apt_protocol", reason="the independent APT codec is a test dependency ([dev])")
pytestmark = pytest.mark.slow

HOST, DEVICE = 0x01, 0x50
CHANNEL_1 = 0x01
#: MOT_REQ_STATUSBITS (what pylablib asks a KST101), for which the codec has a decoder and no encoder.
REQ_STATUSBITS = struct.pack("<HBBBB", 0x0429, CHANNEL_1, 0, DEVICE, HOST)


class AptLink:
    """A third-party client's link: requests from the codec's encoders, replies through its decoder."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.reader = self.sock.makefile("rb")
        self.unpacker = apt.Unpacker(self.reader, on_error="raise")

    def send(self, frame: bytes) -> None:
        self.sock.sendall(frame)

    def receive(self, name: str, timeout_s: float = 2.0) -> Any:
        """The next decoded message called ``name`` (others are skipped); fails after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                message = next(self.unpacker)
            except (StopIteration, TimeoutError):
                continue
            if message.msg == name:
                return message
        raise AssertionError(f"no {name} within {timeout_s} s")

    def ask(self, frame: bytes, name: str) -> Any:
        self.send(frame)
        return self.receive(name)

    def raw_reply(self, frame: bytes) -> tuple[int, bytes]:
        """One request and the raw frame of its reply: (message id, the bytes after the 6-byte header)."""
        self.send(frame)
        header = self._read(6)
        message_id, length, dest, _ = struct.unpack("<HHBB", header)
        return message_id, (self._read(length) if dest & 0x80 else b"")

    def _read(self, n: int) -> bytes:
        data = self.reader.read(n)
        assert data is not None and len(data) == n
        return data

    def close(self) -> None:
        self.reader.close()
        self.sock.close()


def _linked(lab: EmulatedLab, kind: type) -> Iterator[tuple[EmulatedLab, Any, AptLink]]:
    """The lab started, its first controller (of ``kind``) and a third-party client's link to it."""
    with lab:
        controller = lab.controllers[0]
        assert isinstance(controller, kind)
        link = AptLink(controller.port)
        try:
            yield lab, controller, link
        finally:
            link.close()


@pytest.fixture
def kst101() -> Iterator[tuple[EmulatedLab, Any, AptLink]]:
    yield from _linked(EmulatedLab(Config(), velocity_steps_per_s=20_000.0), KST101Emulator)


@pytest.fixture
def kim101() -> Iterator[tuple[EmulatedLab, Any, AptLink]]:
    # At the KIM101's own step rate: 2000 steps/s.
    yield from _linked(EmulatedLab(Config(), actuator_kind="kim101"), KIM101Emulator)


def test_every_reply_of_the_kst101_decodes_with_the_independent_codec(kst101: Any) -> None:
    lab, controller, link = kst101
    info = link.ask(apt.hw_req_info(DEVICE, HOST), "hw_get_info")
    assert (info.serial_number, info.model_number.rstrip(b"\0")) == (int(controller.serial), b"KST101")
    counter = round(lab.table.axes[0].counter)
    assert link.ask(apt.mot_req_poscounter(DEVICE, HOST, CHANNEL_1), "mot_get_poscounter").position == counter
    status = link.ask(apt.mot_req_statusupdate(DEVICE, HOST, CHANNEL_1), "mot_get_statusupdate")
    assert (status.position, status.settled, status.moving_forward, status.moving_reverse) == (counter, True, 0, 0)
    assert link.ask(REQ_STATUSBITS, "mot_get_statusbits").channel_enabled
    velocity = link.ask(apt.mot_req_velparams(DEVICE, HOST, CHANNEL_1), "mot_get_velparams")
    assert velocity.max_velocity == int(20_000 * 53.68)  # the KST101's internal units
    assert link.ask(apt.mot_req_genmoveparams(DEVICE, HOST, CHANNEL_1), "mot_get_genmoveparams").chan_ident == 1
    assert link.ask(apt.mot_req_limswitchparams(DEVICE, HOST, CHANNEL_1), "mot_get_limswitchparams").chan_ident == 1
    # The protocol's status update is 28 bytes: the channel's 14 and 14 reserved.
    message_id, data = link.raw_reply(apt.mot_req_statusupdate(DEVICE, HOST, CHANNEL_1))
    assert (message_id, len(data)) == (0x0481, 28)


@pytest.mark.parametrize("steps", [40_000, -40_000])
def test_the_status_bits_say_the_direction_of_the_move(kst101: Any, steps: int) -> None:
    lab, _, link = kst101
    link.send(apt.mot_move_relative(DEVICE, HOST, CHANNEL_1, steps))  # 2 s at 20 000 steps/s
    expected = (True, False) if steps > 0 else (False, True)
    for request, name in ((REQ_STATUSBITS, "mot_get_statusbits"), (apt.mot_req_statusupdate(DEVICE, HOST, CHANNEL_1),
                                                                    "mot_get_statusupdate")):  # fmt: skip
        status = link.ask(request, name)
        assert (status.moving_forward, status.moving_reverse) == expected
    stopped = link.ask(apt.mot_move_stop(DEVICE, HOST, CHANNEL_1, 1), "mot_move_stopped")
    assert stopped.chan_ident == 1 and not lab.table.axes[0].moving


def test_parameters_a_client_sets_read_back_as_set(kst101: Any) -> None:
    _, _, link = kst101
    link.send(apt.mot_set_jogparams(DEVICE, HOST, CHANNEL_1, 2, 5000, 0, 30_000, 200_000, 2))
    jog = link.ask(apt.mot_req_jogparams(DEVICE, HOST, CHANNEL_1), "mot_get_jogparams")
    assert (jog.jog_mode, jog.step_size, jog.acceleration, jog.max_velocity, jog.stop_mode) == (
        2,
        5000,
        30_000,
        200_000,
        2,
    )
    link.send(apt.mot_set_homeparams(DEVICE, HOST, CHANNEL_1, 2, 1, 100_000, 3000))
    home = link.ask(apt.mot_req_homeparams(DEVICE, HOST, CHANNEL_1), "mot_get_homeparams")
    assert (home.home_dir, home.limit_switch, home.home_velocity, home.offset_distance) == (2, 1, 100_000, 3000)
    link.send(apt.mot_set_moverelparams(DEVICE, HOST, CHANNEL_1, -1234))
    assert (
        link.ask(apt.mot_req_moverelparams(DEVICE, HOST, CHANNEL_1), "mot_get_moverelparams").relative_distance == -1234
    )
    link.send(apt.mot_set_moveabsparams(DEVICE, HOST, CHANNEL_1, 5_001_000))
    absolute = link.ask(apt.mot_req_moveabsparams(DEVICE, HOST, CHANNEL_1), "mot_get_moveabsparams")
    assert absolute.absolute_position == 5_001_000
    link.send(apt.mot_set_velparams(DEVICE, HOST, CHANNEL_1, 0, 110, 268_400))
    velocity = link.ask(apt.mot_req_velparams(DEVICE, HOST, CHANNEL_1), "mot_get_velparams")
    assert velocity.max_velocity == pytest.approx(268_400, abs=60)  # 5000 steps/s, kept in steps/s and back


def test_the_short_form_moves_use_the_stored_distance_and_position(kst101: Any) -> None:
    lab, _, link = kst101
    axis = lab.table.axes[0]
    start = round(axis.counter)
    link.send(apt.mot_set_moverelparams(DEVICE, HOST, CHANNEL_1, 1500))
    completed = link.ask(apt.mot_move_relative(DEVICE, HOST, CHANNEL_1), "mot_move_completed")
    assert completed.position == start + 1500 == round(axis.counter)
    link.send(apt.mot_set_moveabsparams(DEVICE, HOST, CHANNEL_1, start - 700))
    completed = link.ask(apt.mot_move_absolute(DEVICE, HOST, CHANNEL_1), "mot_move_completed")
    assert completed.position == start - 700 == round(axis.counter)


def test_move_home_is_answered_by_the_header_only_move_homed_and_performs_nothing(kst101: Any) -> None:
    lab, _, link = kst101
    before = lab.table.axes[0].counter
    message_id, data = link.raw_reply(apt.mot_move_home(DEVICE, HOST, CHANNEL_1))
    assert (message_id, data) == (0x0444, b"")  # the short form: no data packet
    assert lab.table.axes[0].counter == before  # homing would throw away the alignment


def test_a_message_too_short_for_its_data_is_ignored_and_the_link_kept(kst101: Any) -> None:
    _, controller, link = kst101
    link.send(struct.pack("<HHBB", 0x0453, 2, DEVICE | 0x80, HOST) + b"\x01\x00")  # MOVE_ABSOLUTE without a position
    assert link.ask(apt.hw_req_info(DEVICE, HOST), "hw_get_info").model_number.rstrip(b"\0") == b"KST101"
    assert controller.malformed == [0x0453]


def test_every_reply_of_the_kim101_decodes_and_its_step_rate_is_the_protocol_s(kim101: Any) -> None:
    lab, controller, link = kim101
    info = link.ask(apt.hw_req_info(DEVICE, HOST), "hw_get_info")
    assert (info.serial_number, info.model_number.rstrip(b"\0"), info.nchs) == (int(controller.serial), b"KIM101", 4)
    drive = link.ask(apt.pzmot_req_driveopparams(DEVICE, HOST, CHANNEL_1), "pzmot_get_params")
    assert (drive.submsgid, drive.chan_ident, drive.step_rate) == (7, 1, 2000)  # the emulator's default: the highest
    link.send(apt.pzmot_set_driveopparams(DEVICE, HOST, CHANNEL_1, 112, 3000, 50_000))  # above 2000: not taken
    assert link.ask(apt.pzmot_req_driveopparams(DEVICE, HOST, CHANNEL_1), "pzmot_get_params").step_rate == 2000
    link.send(apt.pzmot_set_driveopparams(DEVICE, HOST, CHANNEL_1, 112, 500, 50_000))
    drive = link.ask(apt.pzmot_req_driveopparams(DEVICE, HOST, CHANNEL_1), "pzmot_get_params")
    assert (drive.step_rate, drive.step_accn) == (500, 50_000)
    status = link.ask(apt.pzmot_req_statusupdate(DEVICE, HOST, CHANNEL_1), "pzmot_get_statusupdate")
    assert (status.chan_ident, status.position) == (1, round(lab.table.axes[0].counter))
    link.send(apt.pzmot_set_kcubechanenablemode(DEVICE, HOST, 1))
    enabled = link.ask(apt.pzmot_req_kcubechanenablemode(DEVICE, HOST), "pzmot_get_params")
    assert enabled.submsgid == 0x2B


def test_a_jog_moves_the_enabled_channel_by_its_jog_step_in_each_direction(kim101: Any) -> None:
    lab, _, link = kim101
    axis = lab.table.axes[0]
    link.send(apt.pzmot_set_kcubechanenablemode(DEVICE, HOST, 1))
    link.send(apt.pzmot_set_kcubejogparams(DEVICE, HOST, CHANNEL_1, 2, 300, 200, 1000, 10_000))  # single steps
    start = round(axis.counter)
    assert link.ask(apt.pzmot_move_jog(DEVICE, HOST, CHANNEL_1, 1), "pzmot_move_completed").abs_position == start + 300
    assert link.ask(apt.pzmot_move_jog(DEVICE, HOST, CHANNEL_1, 2), "pzmot_move_completed").abs_position == start + 100


def test_only_mot_move_stop_stops_a_kim101_move(kim101: Any) -> None:
    lab, controller, link = kim101
    axis = lab.table.axes[0]
    link.send(apt.pzmot_set_kcubechanenablemode(DEVICE, HOST, 1))
    start = round(axis.counter)
    link.send(apt.pzmot_move_absolute(DEVICE, HOST, CHANNEL_1, start + 20_000))  # 10 s at 2000 steps/s
    time.sleep(0.1)
    link.send(apt.pzmot_move_absolute(DEVICE, HOST, CHANNEL_1, round(axis.counter)))  # a move under way: ignored
    time.sleep(0.1)
    assert axis.moving
    link.send(apt.mot_move_stop(DEVICE, HOST, CHANNEL_1, 1))
    completed = link.receive("pzmot_move_completed")
    assert not axis.moving and completed.abs_position == round(axis.counter) < start + 20_000
    assert len(controller.stop_times) == 1


def test_status_updates_stop_after_ten_without_an_acknowledgement_and_run_on_with_one(kim101: Any) -> None:
    _, controller, link = kim101
    link.send(apt.hw_start_updatemsgs(DEVICE, HOST))
    for _ in range(10):
        link.receive("pzmot_get_statusupdate")
    time.sleep(0.5)  # five more periods: none comes
    assert controller.updates_sent == 10
    link.send(apt.hw_start_updatemsgs(DEVICE, HOST))
    for _ in range(14):  # past ten, each acknowledged
        link.receive("pzmot_get_statusupdate")
        link.send(apt.pzmot_ack_statusupdate(DEVICE, HOST))
    link.send(apt.hw_stop_updatemsgs(DEVICE, HOST))
    sent = controller.updates_sent
    time.sleep(0.35)
    assert controller.updates_sent <= sent + 1  # one may have been on its way


def test_a_stop_during_a_kim101_move_stops_every_channel_through_mot_move_stop() -> None:
    # The emulator honours only the protocol's stop: a move to where a channel stands, pylablib's own stop, is
    # ignored while it moves. The four channels take their turns at 2000 steps/s: the move would last 8 s.
    with EmulatedLab(Config(), actuator_kind="kim101") as lab:
        (controller,) = lab.controllers
        assert isinstance(controller, KIM101Emulator) and not controller.retarget_moves
        bench = open_lab_bench(lab_config(lab).lab)
        try:
            assert 0x0012 in controller.received_ids()  # the driver runs without unsolicited updates
            failure: list[BaseException] = []

            def move() -> None:
                try:
                    bench.move(np.array([4000, 4000, 4000, 4000]))
                except BaseException as err:
                    failure.append(err)

            mover = threading.Thread(target=move)
            mover.start()
            time.sleep(0.5)
            stopped_at = time.monotonic()
            bench.stop()
            mover.join(timeout=10)
            assert not mover.is_alive() and isinstance(failure[0], EmergencyStopError)
            assert not any(axis.moving for axis in lab.table.axes)
            assert controller.stop_times and controller.stop_times[0] - stopped_at < 0.5
            assert 0x0465 in controller.received_ids()
        finally:
            bench.close()
