"""Tables of four-channel controllers that move one channel at a time: KIM101 piezo-inertia cubes (pylablib's
KinesisPiezoMotor) and New Focus Picomotor 8742s (pylablib's Picomotor8742), each on its wire-level emulator."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import RunAbortedError, train
from fibercouple.bench import make_guard
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.picomotor import Picomotor8742Emulator
from fibercouple.bench.emulators.piezo import KIM101Emulator
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.bench.lab.check import run_lab_check
from fibercouple.config import Config, load_config
from fibercouple.env import make_env
from fibercouple.errors import DeviceError, EmergencyStopError
from tests.integration.conftest import lab_config
from tests.unit.agents.conftest import TINY

pytestmark = pytest.mark.slow
PZMOT_MOVE_ABSOLUTE = 0x08D4


KINDS = ("kim101", "picomotor8742")
SERIALS = {"kim101": "97000001", "picomotor8742": "13991"}
MODELS = {"kim101": "KIM101", "picomotor8742": "8742"}


@pytest.fixture(params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def channels(kind: str) -> Iterator[EmulatedLab]:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0, actuator_kind=kind)  # type: ignore[arg-type]
    lab.start()
    yield lab
    lab.close()


def _moves(controller: object) -> int:
    """The move commands a KIM101 (PZMOT_MOVE_ABSOLUTE) or an 8742 (xxPR) emulator has received."""
    if isinstance(controller, KIM101Emulator):
        return sum(r.message_id == PZMOT_MOVE_ABSOLUTE for r in controller.received)
    assert isinstance(controller, Picomotor8742Emulator)
    return sum("PR" in line.upper() for line in controller.received)


def _most_moving_at_once(lab: EmulatedLab, done: threading.Event) -> int:
    most = 0
    while not done.is_set():
        with lab.table.lock:
            most = max(most, sum(axis.moving for axis in lab.table.axes))
        time.sleep(0.0005)
    return most


def _move_watched(lab: EmulatedLab, guard: Any, steps: np.ndarray) -> tuple[Any, list[int]]:
    """``guard.move(steps)``, and the most axes of ``lab`` that moved at once during it."""
    done = threading.Event()
    most: list[int] = []
    watcher = threading.Thread(target=lambda: most.append(_most_moving_at_once(lab, done)))
    watcher.start()
    try:
        return guard.move(steps), most
    finally:
        done.set()
        watcher.join()


def test_one_controller_drives_four_axes_one_channel_at_a_time(kind: str, channels: EmulatedLab) -> None:
    kim101 = channels
    cfg = lab_config(kim101)
    assert [(a.kind, a.serial, a.channel) for a in cfg.lab.actuators] == [
        (kind, SERIALS[kind], channel) for channel in (1, 2, 3, 4)
    ]
    assert len(kim101.controllers) == 1
    bench = open_lab_bench(cfg.lab)
    try:
        guard = make_guard(cfg, bench)
        start = guard.positions_steps()
        steps = np.array([3000, -4000, 5000, -2000])
        result, most = _move_watched(kim101, guard, steps)
        assert result.positions_steps.tolist() == (start + steps).tolist()
        assert [round(a.counter) for a in kim101.table.axes] == (start + steps).tolist()
        assert most == [1]  # one channel at a time: the axes took their turns
        assert _moves(kim101.controllers[0]) == 4
        if kind == "picomotor8742":
            assert kim101.controllers[0].errors == []  # never a move while another motor moved
    finally:
        bench.close()


def test_an_episode_and_lab_check_on_a_table_of_channels(kind: str, channels: EmulatedLab) -> None:
    kim101 = channels
    cfg = lab_config(kim101)
    lines: list[str] = []
    assert run_lab_check(cfg, echo=lines.append).ok, lines
    assert any(f"{MODELS[kind]} {SERIALS[kind]}" in line for line in lines), lines
    env = make_env(cfg)
    try:
        obs, info = env.reset(seed=0)
        for _ in range(3):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            if terminated or truncated:
                break
        assert info["positions_steps"].tolist() == [round(a.counter) for a in kim101.table.axes]
    finally:
        env.close()


def test_a_mixed_table_a_kst101_a_kim101_channel_and_two_picomotors() -> None:
    base = Config()
    data = base.lab.model_dump()
    data["actuators"] = [
        {"name": "m1x", "serial": "26004585"},
        {"name": "m1y", "kind": "kim101", "serial": "97101234", "channel": 1},
        {"name": "m2x", "kind": "picomotor8742", "serial": "13991", "channel": 1, "connection": "127.0.0.1"},
        {"name": "m2y", "kind": "picomotor8742", "serial": "13991", "channel": 2, "connection": "127.0.0.1"},
    ]
    cfg = base.model_copy(update={"lab": type(base.lab).model_validate(data)})
    with EmulatedLab(cfg, velocity_steps_per_s=200_000.0) as lab:
        kinds = sorted(type(c).__name__ for c in lab.controllers)
        assert kinds == ["KIM101Emulator", "KST101Emulator", "Picomotor8742Emulator"]
        table = lab_config(lab)
        bench = open_lab_bench(table.lab)
        try:
            guard = make_guard(table, bench)
            start = guard.positions_steps()
            steps = np.array([1000, 2000, -3000, 4000])
            assert guard.move(steps).positions_steps.tolist() == (start + steps).tolist()
            assert [a.label for a in bench.actuators] == [
                "actuator m1x (KST101 26004585)",
                "actuator m1y (KIM101 97101234 channel 1)",
                "actuator m2x (8742 13991 channel 1)",
                "actuator m2y (8742 13991 channel 2)",
            ]
        finally:
            bench.close()


def test_a_kst101_where_a_kim101_is_configured_is_refused_before_anything_moves() -> None:
    with EmulatedLab(Config(), velocity_steps_per_s=200_000.0) as lab:  # KST101 cubes
        data = lab.lab_config().model_dump()
        for channel, axis in enumerate(data["actuators"], start=1):
            axis.update(kind="kim101", serial=data["actuators"][0]["serial"], channel=channel)
        data["actuators"] = data["actuators"][:1] + [
            {**a, "connection": data["actuators"][0]["connection"]} for a in data["actuators"][1:]
        ]
        wrong = type(lab.cfg.lab).model_validate(data)
        with pytest.raises(DeviceError, match=r"KST101.*KIM101|KIM101.*KST101"):
            open_lab_bench(wrong)
        assert not any(r.message_id in (0x0448, 0x0453, PZMOT_MOVE_ABSOLUTE) for r in lab.controllers[0].received)


def test_a_stop_during_the_turns_stops_the_running_channel_and_drops_the_waiting(kind: str) -> None:
    with EmulatedLab(Config(), velocity_steps_per_s=20_000.0, actuator_kind=kind) as lab:  # type: ignore[arg-type]
        cfg = lab_config(lab)
        bench = open_lab_bench(cfg.lab)
        try:
            guard = make_guard(cfg, bench)
            start = guard.positions_steps()
            threading.Timer(0.1, guard.stop).start()
            with pytest.raises(EmergencyStopError):
                guard.move(np.array([8000, 8000, 8000, 8000]))  # 0.4 s a channel: the stop comes in the first
            time.sleep(0.2)
            counters = np.array([round(a.counter) for a in lab.table.axes])
            assert not any(a.moving for a in lab.table.axes)
            assert 0 < counters[0] - start[0] < 8000  # stopped on its way
            assert counters[1:].tolist() == start[1:].tolist()  # their turns never came
        finally:
            bench.close()


def test_a_frozen_controller_of_channels_ends_training_in_a_safe_stop(
    tmp_path: Path, kind: str, channels: EmulatedLab
) -> None:
    kim101 = channels
    cfg = lab_config(
        kim101,
        load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=400", "train.checkpoint_every_steps=20"]),
    )
    controller = kim101.controller("m2x")

    def freeze_once_training_moves() -> None:  # not while connecting, however long that takes on a busy machine
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if _moves(controller) >= 8:
                break
            time.sleep(0.01)
        controller.faults.frozen = True

    threading.Thread(target=freeze_once_training_moves, daemon=True).start()
    with pytest.raises(RunAbortedError) as err:
        train(cfg, tmp_path / "run", reporter=Reporter(1, stream=io.StringIO(), live=False))
    message = str(err.value)
    assert f"{MODELS[kind]} {SERIALS[kind]}" in message and "every axis was told to stop" in message
    assert f"fibercouple train --resume {tmp_path / 'run'}" in message


def test_the_emulated_drives_step_shorter_backward(kind: str) -> None:
    model = "inertia" if kind == "kim101" else "picomotor"
    cfg = load_config(None, [f"testbed.actuator_model='{model}'", "testbed.step_backward_ratio=0.8"])
    with EmulatedLab(cfg, velocity_steps_per_s=200_000.0, actuator_kind=kind) as lab:  # type: ignore[arg-type]
        bench = open_lab_bench(lab_config(lab).lab)
        try:
            axis = lab.table.axes[0]
            before_counter, before_mechanism = axis.counter, axis.mechanism
            bench.move(np.array([5000, 0, 0, 0]))
            bench.move(np.array([-5000, 0, 0, 0]))
            assert axis.counter == before_counter  # the counter counts the steps sent
            assert axis.mechanism == pytest.approx(before_mechanism + 5000 * (1 - 0.8))  # the mount did not return
        finally:
            bench.close()


def test_an_8742_of_another_serial_number_is_refused_before_anything_moves() -> None:
    with EmulatedLab(Config(), velocity_steps_per_s=200_000.0, actuator_kind="picomotor8742") as lab:
        data = lab.lab_config().model_dump()
        for axis in data["actuators"]:
            axis["serial"] = "20001"
        wrong = type(lab.cfg.lab).model_validate(data)
        with pytest.raises(DeviceError, match="serial number is 13991, the config expects 20001"):
            open_lab_bench(wrong)
        assert _moves(lab.controllers[0]) == 0


def test_a_reply_lost_inside_a_move_is_asked_again_and_the_move_is_sent_once(kind: str, channels: EmulatedLab) -> None:
    cfg = lab_config(channels)
    bench = open_lab_bench(cfg.lab)
    try:
        guard = make_guard(cfg, bench)
        start = guard.positions_steps()
        before = _moves(channels.controllers[0])
        channels.controllers[0].faults.drop_replies = 1  # the next reply: one asked for inside the first channel's move
        steps = np.array([1500, -1500, 1500, -1500])
        assert guard.move(steps).positions_steps.tolist() == (start + steps).tolist()
        assert _moves(channels.controllers[0]) - before == 4  # each channel's move went out once
    finally:
        bench.close()


def test_every_command_runs_on_a_table_of_channels(tmp_path: Path, kind: str, channels: EmulatedLab) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from fibercouple.config import save_config

    runner = CliRunner()
    cfg = lab_config(channels, load_config(None, [*TINY, "train.eval_every_steps=0", "env.max_episode_steps=8"]))
    path = tmp_path / "lab.toml"
    save_config(cfg, path)
    run = tmp_path / "run"
    for name, args in (
        ("lab check", ["lab", "check"]),
        ("rollout", ["rollout", "--episodes", "1"]),
        ("align", ["align", "--max-episodes", "3", "--goal", "0.7"]),  # the command, not the aligner, under test
        ("train", ["train", "--algo", "sac", "--steps", "30", "--out", str(run)]),
        ("train async", ["train", "--algo", "sac", "--steps", "20", "--out", str(tmp_path / "async"),
                         "--set", "train.learner='async'"]),
        ("evaluate", ["evaluate", str(run), "--protocol", "episodes", "--episodes", "2"]),
        ("hold", ["hold", str(run), "--duration", "3s", "--period", "1s", "--out", str(tmp_path / "hold")]),
        ("lab find-light", ["lab", "find-light"]),
    ):  # fmt: skip
        result = runner.invoke(app, [*args, "--config", str(path)])
        assert result.exit_code == 0, f"{name}: {result.output}"
    assert "lab check passed" in runner.invoke(app, ["lab", "check", "--config", str(path)]).output
    assert _moves(channels.controllers[0]) > 30


def _daisy_chain(**second: object) -> Config:
    """m1x, m1y on the 8742 13991 at the connection (address 1), m2x, m2y on 13992 behind it (address 2)."""
    base = Config()
    data = base.lab.model_dump()
    data["actuators"] = [
        {"name": name, "kind": "picomotor8742", "serial": serial, "channel": channel, "connection": "127.0.0.1",
         "address": address, **(second if serial == "13992" else {})}
        for name, serial, channel, address in (
            ("m1x", "13991", 1, 1), ("m1y", "13991", 2, 1), ("m2x", "13992", 1, 2), ("m2y", "13992", 2, 2),
        )
    ]  # fmt: skip
    return base.model_copy(update={"lab": type(base.lab).model_validate(data)})


def test_two_daisy_chained_8742s_on_one_connection_each_take_their_turns_side_by_side() -> None:
    with EmulatedLab(_daisy_chain(), velocity_steps_per_s=200_000.0) as lab:
        assert len(lab.controllers) == 1 and [u.serial for u in lab.controllers[0].chained] == ["13992"]
        table = lab_config(lab)
        assert {a.connection for a in table.lab.actuators} == {lab.controllers[0].url}
        assert [a.address for a in table.lab.actuators] == [1, 1, 2, 2]
        lines: list[str] = []
        assert run_lab_check(table, echo=lines.append).ok, lines
        assert any("8742 13992" in line for line in lines), lines
        bench = open_lab_bench(table.lab)
        try:
            guard = make_guard(table, bench)
            start = guard.positions_steps()
            steps = np.array([8000, -6000, 9000, -4000])
            result, most = _move_watched(lab, guard, steps)
            assert result.positions_steps.tolist() == (start + steps).tolist()
            assert most == [2]  # one motor of each controller at a time, the two controllers side by side
            assert "2>1PR9000" in lab.controllers[0].received and "1>1PR8000" in lab.controllers[0].received
            assert bench.actuators[2].label == "actuator m2x (8742 13992 channel 1)"
        finally:
            bench.close()


def test_a_chained_8742_of_another_serial_number_is_refused_before_anything_moves() -> None:
    with EmulatedLab(_daisy_chain(), velocity_steps_per_s=200_000.0) as lab:
        data = lab_config(lab).lab.model_dump()
        for axis in data["actuators"][2:]:
            axis["serial"] = "20002"
        with pytest.raises(DeviceError, match="serial number is 13992, the config expects 20002"):
            open_lab_bench(type(lab.cfg.lab).model_validate(data))
        assert _moves(lab.controllers[0]) == 0
