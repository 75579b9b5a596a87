"""A cavity table: the scope driver (pyvisa-py) against its wire-level emulator, and every axis through the table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.scope import VOLTS_PER_CODE, ScopeEmulator
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.bench.lab.devices.scope import VisaScope
from fibercouple.config import Config, ScopeConfig, config_from_dict, config_to_dict, load_config, save_config
from fibercouple.errors import ConfigError, DeviceTimeoutError, IdentityError
from fibercouple.optics.cavity import transmission
from tests.integration.conftest import lab_config

pytestmark = pytest.mark.slow
EXAMPLE = Path(__file__).parents[2] / "examples" / "testbed-cavity.toml"
#: The matched positions lie this far from where the table starts (steps): a start at about a quarter matched.
MISMATCH = [6000, -3000, 2500, 0, -2000, 1500]


def _cavity(family: str = "rigol", **scope: object) -> Config:
    settings = {"family": family, "resource": "TCPIP::127.0.0.1::1::SOCKET", "serial": "SC0001", "fsr_s": 0.004,
                "hg00_at_s": 0.0003, "finesse": 300.0, "acquire_timeout_s": 0.5, **scope}  # fmt: skip
    centre = [5_000_000 + m for m in MISMATCH]
    return load_config(EXAMPLE, [f"testbed.centre_steps={centre}", f"lab.scope={_toml(settings)}"])


def _toml(table: dict[str, object]) -> str:
    return "{" + ", ".join(f"{k}={v!r}" for k, v in table.items()) + "}"


@pytest.mark.parametrize("family", ["rigol", "keysight", "tektronix"])
def test_each_family_s_trace_is_the_cavity_s_and_gives_its_mode_matching(family: str) -> None:
    with EmulatedLab(_cavity(family), velocity_steps_per_s=200_000.0) as lab:
        assert isinstance(lab.fiber, ScopeEmulator)
        scope_cfg = lab_config(lab).lab.scope
        assert scope_cfg is not None
        scope = VisaScope(scope_cfg, timeout_s=0.5)
        try:
            info = scope.info()
            assert (info.model, info.serial) == (scope_cfg.expected_model, "SC0001")
            trace = scope.acquire()
            # One free spectral range, its samples at the emulator's times, in volts to the converter's code.
            assert trace.times_s[0] == pytest.approx(0.0) and trace.times_s[-1] == pytest.approx(0.004, rel=1e-3)
            coupling = lab.table.coupling
            cavity = coupling.optics.cavity  # type: ignore[attr-defined]
            positions = np.array([a.mechanism for a in lab.table.axes])
            detuning = (trace.times_s - 0.0003) / 0.004
            expected = transmission(coupling.powers(positions, 12), cavity.mode_spacing_fsr, 300.0, detuning)  # type: ignore[attr-defined]
            assert np.max(np.abs(trace.volts - expected)) < VOLTS_PER_CODE + 6 * 0.002
            assert trace.volts.max() == pytest.approx(float(expected.max()), abs=0.02)
            truth = lab.table.efficiency()
            assert 0.1 < truth < 0.5  # misaligned: several modes show
            assert scope.matching(trace) == pytest.approx(truth, abs=0.03)
            assert f"{scope.commands.data}" in lab.fiber.received[-1]
        finally:
            scope.close()


def test_a_trigger_that_never_comes_is_a_timeout_that_says_what_to_check() -> None:
    with EmulatedLab(_cavity("keysight", acquire_timeout_s=0.2), velocity_steps_per_s=200_000.0) as lab:
        assert isinstance(lab.fiber, ScopeEmulator)
        scope_cfg = lab_config(lab).lab.scope
        assert scope_cfg is not None
        scope = VisaScope(scope_cfg, timeout_s=0.5)
        try:
            lab.fiber.stalled = True
            with pytest.raises(
                DeviceTimeoutError, match=r"no trace within lab\.scope\.acquire_timeout_s=0\.2 s: is the"
            ):
                scope.acquire()
            lab.fiber.stalled = False
            assert scope.acquire().volts.size == 1200  # it triggers again: nothing was left armed wrongly
        finally:
            scope.close()


def test_a_dropped_reply_is_asked_again_and_the_reading_is_the_cavity_s() -> None:
    with EmulatedLab(_cavity("tektronix"), velocity_steps_per_s=200_000.0) as lab:
        assert isinstance(lab.fiber, ScopeEmulator)
        events: list[tuple[str, str]] = []
        bench = open_lab_bench(lab_config(lab).lab, on_event=lambda kind, text: events.append((kind, text)))
        try:
            before = lab.fiber.acquisitions
            lab.fiber.faults.drop_replies = 1
            assert bench.read_power() == pytest.approx(lab.table.efficiency(), abs=0.03)
            assert [kind for kind, _ in events] == ["retry"] and "scope (TBS2104 SC0001)" in events[0][1]
            # The reply lost was the first "stopped yet?": the retry armed the scope again, and one trace was taken.
            assert lab.fiber.acquisitions == before + 1
            # A move reads traces while the axes travel and one after: the last is the mode-matching there.
            result = bench.move(np.array(MISMATCH))
            assert result.settled == pytest.approx(lab.table.efficiency(), abs=0.01) and result.settled > 0.95
            # The trace as the agent observes it: HG00 resonates 0.3 ms of the 4 ms record in, its bin the share.
            observed = bench.trace_observation(64)
            assert observed[int(0.3 / 4 * 64)] == pytest.approx(result.settled, abs=0.02)
        finally:
            bench.close()


def test_a_scope_of_another_model_is_refused_before_anything_moves() -> None:
    with EmulatedLab(_cavity("rigol", model="DS1054Z"), velocity_steps_per_s=200_000.0) as lab:
        data = lab_config(lab).lab.model_dump()
        data["scope"]["model"] = "MSO5074"
        with pytest.raises(IdentityError, match="model is 'DS1054Z', the config expects 'MSO5074'"):
            open_lab_bench(type(lab.cfg.lab).model_validate(data))
        assert not any(r.message_id == 0x0448 for c in lab.controllers for r in c.received)


def test_the_scope_settings_are_checked() -> None:
    scope = "lab.scope={family='rigol', resource='TCPIP::1.2.3.4::5555::SOCKET', serial='X', fsr_s=0.01, "
    with pytest.raises(ConfigError, match=r"lab\.scope\.family"):
        load_config(None, [scope.replace("rigol", "lecroy") + "hg00_at_s=0.0, finesse=300.0}"])
    with pytest.raises(ConfigError, match=r"\[lab.scope\] and \[lab.fiber_meter\] are both given"):
        load_config(None, [scope + "hg00_at_s=0.0, finesse=300.0}", "lab.fiber_meter={resource='U', serial='1'}"])
    with pytest.raises(ConfigError, match="finesse"):
        load_config(None, [scope + "hg00_at_s=0.0, finesse=1.0}"])
    data = config_to_dict(load_config(EXAMPLE.with_name("lab-emulated-cavity.toml"), []))
    del data["lab"]["scope"]
    with pytest.raises(ConfigError, match=r"needs \[lab.fiber_meter\] \(or, for a cavity, \[lab.scope\]\)"):
        config_from_dict(data)
    assert ScopeConfig(family="tektronix", resource="R", serial="S", fsr_s=1.0, hg00_at_s=0.0,
                       finesse=10.0).expected_model == "TBS2104"  # fmt: skip
    with pytest.raises(ValueError, match=r"needs testbed\.model = 'cavity'"):
        EmulatedLab(load_config(None, [scope + "hg00_at_s=0.0, finesse=300.0}"]))


def test_align_couples_the_emulated_cavity_table_from_where_it_is_and_hold_shows_its_trace(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app

    runner = CliRunner()
    with EmulatedLab(_cavity(), velocity_steps_per_s=500_000.0) as lab:
        start = lab.table.efficiency()
        path = tmp_path / "cavity-lab.toml"
        save_config(lab_config(lab), path)
        result = runner.invoke(app, ["align", "--config", str(path), "--max-episodes", "2"])
        assert result.exit_code == 0, result.output
        assert "coupled: P" in result.output and "scope" not in result.output  # nothing retried, nothing failed
        assert start < 0.5 and lab.table.efficiency() >= 0.88  # the goal 0.9, read off the trace
        held = tmp_path / "hold"
        args = ["hold", "--aligner", "quadratic", "--duration", "2s", "--period", "0.5s", "--out", str(held)]
        result = runner.invoke(app, [*args, "--config", str(path)])
        assert result.exit_code == 0, result.output
        trace = json.loads((held / "status.json").read_text())["trace"]
        assert len(trace["volts"]) == len(trace["detuning_fsr"]) == 600  # the record, each of 2 samples' highest
        assert trace["matching"] == pytest.approx(lab.table.efficiency(), abs=0.03)
        hg00 = min(trace["peaks"], key=lambda p: abs(p[0]))
        assert abs(hg00[0]) < 0.01 and hg00[1] == pytest.approx(
            trace["matching"] * sum(p[1] for p in trace["peaks"]), abs=1e-4
        )


def test_the_emulated_ramp_bows_as_the_testbed_says() -> None:
    lab = EmulatedLab(_cavity(), velocity_steps_per_s=200_000.0)  # not started: the optics alone
    assert isinstance(lab.fiber, ScopeEmulator) and lab.fiber.scan is not None
    scan = lab.fiber.scan
    times = np.arange(4000) * (0.004 / 4000)
    straight = int(np.argmax(scan(times)))  # HG00, 0.3 ms in
    assert straight == pytest.approx(300, abs=2)
    scan.bow = 0.2  # type: ignore[attr-defined]
    # HG00 comes where u + 0.2·u·(1 − u) = 0.075 of the record: u = (1.2 − √(1.2² − 4·0.2·0.075)) / 0.4.
    u = (1.2 - np.sqrt(1.44 - 0.06)) / 0.4
    assert int(np.argmax(scan(times))) == pytest.approx(u * 4000, abs=2)
