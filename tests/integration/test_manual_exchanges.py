"""The emulators against the exchanges their makers' documents give, and against clients nobody here wrote.

The Picomotor 8742's user's manual (its command syntax, error list and ``*IDN?`` forms), a PM100/PM160 driven by the
``ThorlabsPM100`` package (its author's own property map of the meter's SCPI), and each scope family's programming
guide (headers, record length, transfer range, the queries other clients send). Each case is a command as the
document writes it and the reply or state it says follows.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import numpy as np
import pytest

from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.picomotor import Picomotor8742Emulator
from fibercouple.bench.emulators.scope import ScopeEmulator
from fibercouple.bench.emulators.scpi import DMMEmulator, PM160Emulator
from fibercouple.bench.lab.devices.picomotor import open_axes as open_picomotor
from fibercouple.bench.lab.devices.powermeter import VisaPowerMeter
from fibercouple.bench.lab.devices.scope import VisaScope
from fibercouple.config import ActuatorConfig, Config
from fibercouple.errors import DeviceError
from fibercouple.optics.cavity import matching_from_trace
from tests.integration.conftest import lab_config
from tests.integration.test_scope import _cavity

pyvisa = pytest.importorskip("pyvisa")
pytestmark = pytest.mark.slow


# -- the Picomotor 8742 -----------------------------------------------------------------------------------------
class AsciiLink:
    """A raw Ethernet link to an emulated 8742: lines out, reply lines in."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
        self.reader = self.sock.makefile("rb")

    def send(self, text: str, end: str = "\r\n") -> None:
        self.sock.sendall((text + end).encode())

    def ask(self, text: str, end: str = "\r\n") -> str:
        self.send(text, end)
        return self.reader.readline().decode().rstrip("\r\n")

    def close(self) -> None:
        self.reader.close()
        self.sock.close()


@pytest.fixture
def picomotor() -> Any:
    with EmulatedLab(Config(), actuator_kind="picomotor8742") as lab:  # the 8742's own default: 2000 steps/s
        (controller,) = lab.controllers
        assert isinstance(controller, Picomotor8742Emulator)
        link = AsciiLink(controller.port)
        try:
            yield lab, controller, link
        finally:
            link.close()


def test_the_8742_answers_the_manual_s_queries(picomotor: Any) -> None:
    lab, controller, link = picomotor
    assert link.ask("*IDN?") == f"New_Focus 8742 v2.2 08/01/13 {controller.serial}"
    assert link.ask("1VA?") == "2000"  # the default and highest step rate of a standard Picomotor
    assert link.ask("1QM?") == "3"  # a standard Picomotor (2 is the tiny one)
    assert link.ask("1TP?") == str(round(lab.table.axes[0].counter))
    assert link.ask("1MD?") == "1"
    assert link.ask("1VA?;2VA?;3AC?") == "2000; 2000; 100000"  # several queries on a line: "; " between replies
    assert link.ask("TB?") == "0, NO ERROR DETECTED"


def test_a_command_ended_by_a_carriage_return_alone_is_executed(picomotor: Any) -> None:
    lab, _, link = picomotor
    start = round(lab.table.axes[0].counter)
    link.send("1PR100", end="\r")
    assert link.ask("1TP?", end="\r") == str(start + 100) or _settled(lab, link, start + 100)


def _settled(lab: Any, link: AsciiLink, target: int) -> bool:
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline:
        if link.ask("1TP?", end="\r") == str(target):
            return True
        time.sleep(0.02)
    return False


def test_values_out_of_range_and_unknown_commands_are_errors_that_change_nothing(picomotor: Any) -> None:
    _, _, link = picomotor
    link.send("1VA3000")  # above 2000 steps/s
    assert link.ask("TB?") == "7, PARAMETER OUT OF RANGE"
    assert link.ask("1VA?") == "2000"
    link.send("1VA1500")
    assert link.ask("1VA?") == "1500"
    link.send("XY")  # no such command
    assert link.ask("TB?") == "6, COMMAND DOES NOT EXIST"


def test_a_move_while_a_motor_moves_is_refused_with_motion_in_progress(picomotor: Any) -> None:
    lab, _, link = picomotor
    axis = lab.table.axes[0]
    start = round(axis.counter)
    link.send("1PR4000")  # 2 s at 2000 steps/s
    time.sleep(0.05)
    link.send("1PR-100")  # the manual: a move sent while the motor moves is not taken (no retargeting)
    assert link.ask("TB?") == "105, MOTION IN PROGRESS"
    time.sleep(0.05)
    link.send("ST")  # no motor named: every motor stops
    time.sleep(0.05)
    assert not any(a.moving for a in lab.table.axes)
    # Still forward at 2000 steps/s for 0.1 s or more: a retargeted move would have turned back by 100 steps.
    assert round(axis.counter) >= start + 150


def test_the_driver_takes_the_identity_form_of_firmware_1_9() -> None:
    with EmulatedLab(Config(), actuator_kind="picomotor8742") as lab:
        (controller,) = lab.controllers
        assert isinstance(controller, Picomotor8742Emulator)
        controller.firmware = "v1.9 05/23/12"
        link = AsciiLink(controller.port)
        try:
            assert link.ask("*IDN?") == f"New_Focus 8742 v1.9 05/23/12 SN{controller.serial}"
        finally:
            link.close()
        given = lab_config(lab).lab.actuators[0]
        for serial in (controller.serial, f"SN{controller.serial}"):  # the config may name it either way
            axis = ActuatorConfig.model_validate(given.model_dump() | {"serial": serial})
            (opened,) = open_picomotor([axis], 1.0, 1)
            try:
                info = opened.info()
                assert (info.serial, info.model, info.firmware) == (controller.serial, "8742", "1.9")
            finally:
                opened.close()


# -- the PM100/PM160 power meter --------------------------------------------------------------------------------
@pytest.fixture
def meter() -> Any:
    emulator = PM160Emulator("1922851", lambda: 4.2e-4)
    emulator.start()
    manager = pyvisa.ResourceManager("@py")
    instrument = manager.open_resource(emulator.resource, read_termination="\n", write_termination="\n", timeout=1000)
    try:
        yield emulator, instrument
    finally:
        instrument.close()
        emulator.close()


def test_the_thorlabs_pm100_package_reads_the_emulated_meter(meter: Any) -> None:
    pm100 = pytest.importorskip("ThorlabsPM100.ThorlabsPM100", reason="ThorlabsPM100 is a test dependency ([dev])")
    emulator, instrument = meter
    client = pm100.ThorlabsPM100(inst=instrument)
    assert client.read == pytest.approx(4.2e-4)
    client.measure.scalar.power()  # a measurement started, then fetched
    assert client.fetch == pytest.approx(4.2e-4)
    assert client.system.version == 1999.0
    assert client.sense.power.dc.unit.strip() == "W"
    assert (client.sense.correction.minimum_wavelength, client.sense.correction.maximum_wavelength) == (400, 1100)
    client.sense.correction.wavelength = 780
    assert client.sense.correction.wavelength == 780
    client.sense.correction.wavelength = 1550  # beyond the S120C's 1100 nm: refused, the old correction kept
    assert client.sense.correction.wavelength == 780
    assert client.system.error.next.strip() == '-222,"Data out of range"'
    assert emulator.esr & 0x10


def test_a_meter_that_refuses_the_wavelength_is_refused_before_anything_is_measured(meter: Any) -> None:
    emulator, _ = meter
    with pytest.raises(DeviceError) as refused:
        VisaPowerMeter("fiber", emulator.resource, "1922851", wavelength_nm=1550.0)
    sentence = str(refused.value)
    assert "lab.wavelength_nm = 1550 nm" in sentence and "400–1100 nm" in sentence and "1064 nm" in sentence
    assert '-222,"Data out of range"' in sentence
    assert not any(c.upper().startswith(("MEAS", "READ", "FETC")) for c in emulator.received)
    reading = VisaPowerMeter("fiber", emulator.resource, "1922851", wavelength_nm=850.0)
    try:
        assert reading.wavelength_nm == 850.0 and reading.read_w() == pytest.approx(4.2e-4)
    finally:
        reading.close()


def test_a_meter_left_in_dbm_is_set_back_to_watts(meter: Any) -> None:
    emulator, instrument = meter
    instrument.write("SENS:POW:UNIT DBM")
    assert float(instrument.query("MEAS:POW?")) == pytest.approx(10 * math.log10(0.42))
    reading = VisaPowerMeter("fiber", emulator.resource, "1922851")
    try:
        assert emulator.power_unit == "W" and reading.read_w() == pytest.approx(4.2e-4)
    finally:
        reading.close()


def test_an_scpi_meter_that_refuses_its_set_up_is_refused_with_what_its_error_queue_says() -> None:
    emulator = DMMEmulator("MY123", lambda: 4.2e-4)
    emulator.start()
    try:
        setup = ("CONF:VOLT:DC 10", "VOLT:DC:NPLX 1")  # a misspelt command: SCPI's −113
        with pytest.raises(DeviceError) as refused:
            VisaPowerMeter("fiber", emulator.resource, "MY123", "34461A", kind="scpi", setup=setup)
        assert 'refused its set-up (CONF:VOLT:DC 10; VOLT:DC:NPLX 1): -113,"Undefined header"' in str(refused.value)
        reading = VisaPowerMeter("fiber", emulator.resource, "MY123", "34461A", kind="scpi", setup=setup[:1])
        reading.close()
    finally:
        emulator.close()


# -- the scopes ------------------------------------------------------------------------------------------------
def _scope_lab(family: str, **scope: object) -> EmulatedLab:
    return EmulatedLab(_cavity(family, **scope), velocity_steps_per_s=200_000.0)


def _raw(lab: EmulatedLab) -> Any:
    assert isinstance(lab.fiber, ScopeEmulator)
    manager = pyvisa.ResourceManager("@py")
    return manager.open_resource(lab.fiber.resource, read_termination="\n", write_termination="\n", timeout=1000)


def test_a_tektronix_answers_with_headers_until_they_are_turned_off() -> None:
    with _scope_lab("tektronix") as lab:
        raw = _raw(lab)
        try:
            assert raw.query("HEADer?") == ":HEADER 1"  # on, as after a reset
            assert raw.query("ACQuire:STATE?") == ":ACQUIRE:STATE 0"
            raw.write("VERBose OFF")
            assert raw.query("ACQuire:STATE?") == ":ACQ:STATE 0"
            assert raw.query("VERBose?") == ":VERB 0"
            raw.write("HEADer OFF")
            assert raw.query("ACQuire:STATE?") == "0"
            fields = raw.query("WFMOutpre?").split(";")
            assert len(fields) == 16 and fields[6] == "10000"  # the record a scope is left with, all of it sent
        finally:
            raw.close()


def test_a_tektronix_opened_with_headers_on_is_set_to_off_and_read_correctly() -> None:
    with _scope_lab("tektronix") as lab:
        assert isinstance(lab.fiber, ScopeEmulator) and lab.fiber.header
        scope_cfg = lab_config(lab).lab.scope
        assert scope_cfg is not None
        scope = VisaScope(scope_cfg, timeout_s=0.5)
        try:
            assert not lab.fiber.header and "HEADer OFF" in lab.fiber.received
            assert 0.1 < scope.read_w() == pytest.approx(lab.table.efficiency(), abs=0.03)
        finally:
            scope.close()


@pytest.mark.parametrize("family", ["rigol", "keysight", "tektronix"])
def test_a_scope_left_with_another_record_is_set_to_one_free_spectral_range_of_1200_points(family: str) -> None:
    with _scope_lab(family) as lab:
        emulator = lab.fiber
        assert isinstance(emulator, ScopeEmulator)
        emulator.start_point = 600 if family == "rigol" else 1  # a Rigol's last user looked at half the screen
        scope_cfg = lab_config(lab).lab.scope
        assert scope_cfg is not None
        scope = VisaScope(scope_cfg, timeout_s=0.5)
        try:
            assert scope.points == 1200
            trace = scope.acquire()
            assert trace.times_s.size == 1200
            assert trace.times_s[0] == pytest.approx(0.0) and trace.times_s[-1] == pytest.approx(0.004, rel=1e-3)
            assert scope.transfer_timeout_s == pytest.approx(0.5 + 1200 / 50_000)
        finally:
            scope.close()


def test_a_record_the_scope_refuses_is_one_sentence_naming_the_setting() -> None:
    with _scope_lab("keysight", record_points=100_000) as lab:  # above the 62 500 points it transfers
        scope_cfg = lab_config(lab).lab.scope
        assert scope_cfg is not None
        with pytest.raises(DeviceError) as refused:
            VisaScope(scope_cfg, timeout_s=0.5)
        sentence = str(refused.value)
        assert "lab.scope.record_points = 100000" in sentence and '-222,"Data out of range"' in sentence


def test_the_scopes_answer_the_queries_other_clients_send() -> None:
    with _scope_lab("rigol") as lab:
        raw = _raw(lab)
        try:
            assert raw.query(":WAV:SOUR?") == "CHAN1"
            raw.write(":RUN")
            assert raw.query(":TRIG:STAT?") == "RUN"
            raw.write(":STOP")
            assert raw.query(":TRIG:STAT?") == "STOP"
            assert raw.query(":WAV:STAR?") == "1" and raw.query(":WAV:STOP?") == "1200"
        finally:
            raw.close()
    with _scope_lab("keysight") as lab:
        raw = _raw(lab)
        try:
            assert isinstance(lab.fiber, ScopeEmulator)
            before = lab.fiber.acquisitions
            raw.write(":WAVeform:POINts 500")
            raw.write(":DIGitize")  # one acquisition, done when it returns
            assert raw.query(":WAVeform:POINts?") == "500" and lab.fiber.acquisitions == before + 1
            codes = raw.query_binary_values(":WAVeform:DATA?", datatype="B", container=np.array)
            assert codes.size == 500
        finally:
            raw.close()


# It asks a socket for its status byte, which a raw socket has not (pyvisa-py says so in a warning, and it goes on).
@pytest.mark.filterwarnings("ignore:A VISA IO error occurred:UserWarning")
def test_tektronix_s_own_package_reads_the_cavity_s_trace_from_an_emulated_2_series() -> None:
    tm_devices = pytest.importorskip("tm_devices", reason="Tektronix's tm-devices is a test dependency ([dev])")
    from tm_devices.helpers import PYVISA_PY_BACKEND

    # No log files or console lines of its own, and Python's exception hook left as it is.
    tm_devices.configure_logging(log_console_level="NONE", log_file_level="NONE", log_uncaught_exceptions=False)
    with _scope_lab("tektronix", model="MSO24") as lab:  # a 2 Series MSO: its programming manual's commands
        emulator = lab.fiber
        assert isinstance(emulator, ScopeEmulator) and emulator.header
        with tm_devices.DeviceManager(verbose=False) as manager:
            manager.visa_library = PYVISA_PY_BACKEND
            scope = manager.add_scope("127.0.0.1", alias="cavity", connection_type="SOCKET", port=emulator.port)
            assert (scope.model, scope.serial) == ("MSO24", "SC0001")
            assert "HEADER OFF" in emulator.received  # its package turns the headers off as it opens, as ours does
            scope.write("ACQuire:STOPAfter SEQuence")
            scope.write("ACQuire:STATE RUN")
            deadline = time.monotonic() + 2
            while scope.query("ACQuire:STATE?") != "0" and time.monotonic() < deadline:
                time.sleep(0.005)
            codes = np.array(scope.curve_query(1), dtype=np.float64)
            y_mult, y_off = (float(scope.query(f"WFMOutpre:{f}?")) for f in ("YMUlt", "YOFf"))
            x_incr = float(scope.query("WFMOutpre:XINcr?"))
        assert codes.size == 10_000  # the record it was left with: all of it
        volts = (codes - y_off) * y_mult
        detuning = (np.arange(codes.size) * x_incr - 0.0003) / 0.004
        assert (
            0.1 < matching_from_trace(detuning, volts, 300.0, 0.01) == pytest.approx(lab.table.efficiency(), abs=0.03)
        )
