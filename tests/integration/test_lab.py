"""LabBench → pylablib / pyvisa-py → loopback → emulators: the real path, without hardware."""

from __future__ import annotations

import io
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fibercouple.agents.model_loading import load_model
from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import RunAbortedError, train
from fibercouple.bench import SafetyLimitError, make_guard
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.lab.bench import open_lab_bench
from fibercouple.bench.lab.check import run_lab_check
from fibercouple.config import Config, load_config
from fibercouple.env import make_env
from fibercouple.errors import DeviceError, EmergencyStopError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import default_ctrl_c
from tests.integration.conftest import lab_config
from tests.unit.agents.conftest import TINY

pytestmark = pytest.mark.slow
MOVE_STOP, MOVE_RELATIVE = 0x0465, 0x0448


def _quiet() -> Reporter:
    return Reporter(1, stream=io.StringIO(), live=False)


def test_an_episode_and_a_reset_on_the_emulated_table(emulated: EmulatedLab) -> None:
    env = make_env(lab_config(emulated))
    try:
        assert env.spec is not None and env.spec.nondeterministic
        obs, info = env.reset(seed=0)
        env.action_space.seed(0)
        assert info["power"] >= 0.2 and "neutral" in info["reset"]["phases"]
        for _ in range(5):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            # real in-motion samples: the pre-move reading, the readings during the move, the settled one
            assert len(info["in_motion_power"]) >= 3
            assert env.observation_space.contains(obs)
            if terminated or truncated:
                break
        counters = [round(a.counter) for a in emulated.table.axes]
        assert info["positions_steps"].tolist() == counters
    finally:
        env.close()


def test_a_move_outside_the_window_is_refused_before_anything_is_sent(emulated: EmulatedLab) -> None:
    cfg = lab_config(emulated)
    bench = open_lab_bench(cfg.lab)
    try:
        guard = make_guard(cfg, bench)
        before = [len(c.received) for c in emulated.controllers]
        with pytest.raises(SafetyLimitError, match="safety window"):
            guard.move_to(np.array([8_000_000, 0, 0, 0]))
        with pytest.raises(SafetyLimitError, match="max_reset_step_steps"):
            guard.move(np.array([20_000, 0, 0, 0]))
        for controller, n in zip(emulated.controllers, before, strict=True):
            assert 0x0448 not in [r.message_id for r in controller.received[n:]]
            assert 0x0453 not in [r.message_id for r in controller.received[n:]]
    finally:
        bench.close()


def test_stop_during_a_long_move_reaches_the_controllers_within_200_ms() -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=2000.0)  # a 6000-step move takes 3 s
    lab.start()
    bench = None
    try:
        cfg = lab_config(lab)
        bench = open_lab_bench(cfg.lab)
        guard = make_guard(cfg, bench)
        start = guard.positions_steps()
        stopped_at: list[float] = []

        def press_ctrl_c() -> None:
            stopped_at.append(time.monotonic())
            guard.stop()  # what the Ctrl-C handler of a run does

        threading.Timer(0.5, press_ctrl_c).start()
        with pytest.raises(EmergencyStopError, match="stopped during a move"):
            guard.move(np.array([6000, 6000, -6000, 6000]))
        # The move was cut short on every axis (it takes 3 s whole), however busy the machine.
        assert np.all(np.abs(guard.positions_steps() - start) < 6000)
        for controller in lab.controllers:
            stops = [r.time_s for r in controller.received if r.message_id == MOVE_STOP]
            assert stops and stops[0] - stopped_at[0] < 0.2
            assert not controller.table.axes[controller.axis].moving
        assert 0x0443 not in [r.message_id for c in lab.controllers for r in c.received]  # never homed
    finally:
        if bench is not None:
            bench.close()  # its locks too, so that a failure here is not every later test's
        lab.close()


def test_ctrl_c_while_training_on_the_table(tmp_path: Path) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=3000.0)
    lab.start()
    try:
        cfg = lab_config(lab, load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=1000"]))
        sent: list[float] = []

        def interrupt() -> None:
            # Ctrl-C once training runs (the handler is installed) and a move is likely in flight.
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                db = tmp_path / "run" / "steps.sqlite"
                if db.exists() and StepLog(db).query("SELECT COUNT(*) FROM steps")[0][0] >= 3:
                    break
                time.sleep(0.1)
            sent.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=interrupt, daemon=True).start()
        result = train(cfg, tmp_path / "run", reporter=_quiet())
        assert result.interrupted and result.checkpoint is not None
        stops = [r.time_s for c in lab.controllers for r in c.received if r.message_id == MOVE_STOP]
        assert stops and min(stops) - sent[0] < 0.2
        _, step = load_model(RunDir.open(tmp_path / "run"))
        assert step == result.steps
    finally:
        lab.close()


def test_a_laser_failure_pauses_training_without_counting_a_step(tmp_path: Path, emulated: EmulatedLab) -> None:
    cfg = lab_config(
        emulated,
        load_config(
            None,
            [
                *TINY,
                "agent.algo=sac",
                "train.total_steps=60",
                "agent.hyperparameters={buffer_size=2000, learning_starts=1000}",
            ],
        ),
    )

    def outage() -> None:
        emulated.laser(False)
        time.sleep(1.0)
        emulated.laser(True)

    threading.Timer(1.0, outage).start()
    result = train(cfg, tmp_path / "run", reporter=_quiet())
    assert result.steps == 60 and not result.interrupted
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    kinds = [k for (k,) in log.query("SELECT kind FROM events")]
    assert "laser_pause" in kinds and "laser_resume" in kinds
    assert log.query("SELECT COUNT(*), MAX(step) FROM steps")[0] == (60, 60)
    message = log.query("SELECT message FROM events WHERE kind = 'laser_pause'")[0][0]
    assert "below the pause threshold 0.0003 W" in message


def test_a_frozen_controller_ends_in_a_safe_stop_and_a_resumable_checkpoint(
    tmp_path: Path, emulated: EmulatedLab
) -> None:
    cfg = lab_config(
        emulated,
        load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=400", "train.checkpoint_every_steps=20"]),
    )
    threading.Timer(3.0, lambda: setattr(emulated.controller("m2x").faults, "frozen", True)).start()
    with pytest.raises(RunAbortedError) as err:
        train(cfg, tmp_path / "run", reporter=_quiet())
    message = str(err.value)
    assert "actuator m2x (KST101 26003852)" in message and "every axis was told to stop" in message
    assert f"fibercouple train --resume {tmp_path / 'run'}" in message
    for controller in emulated.controllers:
        if controller.serial != "26003852":
            assert MOVE_STOP in controller.received_ids()
    emulated.controller("m2x").faults.frozen = False
    run = RunDir.open(tmp_path / "run")
    _, step = load_model(run)
    resumed = train(run.config(["train.total_steps=" + str(step + 20)]), run.path, resume=True, reporter=_quiet())
    assert resumed.steps == step + 20


def test_after_a_stop_and_a_clear_the_guard_really_moves_the_table(emulated: EmulatedLab) -> None:
    cfg = lab_config(emulated)
    bench = open_lab_bench(cfg.lab)
    try:
        guard = make_guard(cfg, bench)
        start = guard.positions_steps()
        guard.stop()
        with pytest.raises(EmergencyStopError):
            guard.move(np.array([500, 0, 0, 0]))
        guard.clear_stop()  # clears the guard's stop and the table's
        result = guard.move(np.array([500, 0, 0, 0]))
        assert result.positions_steps.tolist() == (start + [500, 0, 0, 0]).tolist()
        assert round(emulated.table.axes[0].counter) == start[0] + 500  # the controller really moved
    finally:
        bench.close()


def test_lab_check_passes_and_refuses_a_wrong_serial(emulated: EmulatedLab) -> None:
    cfg = lab_config(emulated)
    lines: list[str] = []
    assert run_lab_check(cfg, echo=lines.append).ok, lines
    assert any("m1x: the power responds" in line for line in lines)
    # The emulated cubes run at 200 000 steps/s; pylablib's step scale converts from the controller's units.
    assert any("velocity 200000 steps/s" in line for line in lines), lines
    data = cfg.lab.model_dump()
    data["actuators"][1]["serial"] = "26000000"
    wrong = cfg.model_copy(update={"lab": type(cfg.lab).model_validate(data)})
    report = run_lab_check(wrong, echo=lines.append)
    assert not report.ok
    assert "serial number is 26004587, the config expects 26000000" in report.problems[0]


def test_a_dropped_reply_is_retried(emulated: EmulatedLab) -> None:
    events: list[tuple[str, str]] = []
    cfg = lab_config(emulated)
    bench = open_lab_bench(cfg.lab, on_event=lambda kind, message: events.append((kind, message)))
    try:
        emulated.controller("m1y").faults.drop_replies = 1
        emulated.fiber.faults.drop_replies = 1
        assert bench.positions_steps().shape == (4,)
        assert 0 < bench.read_power() < 1
        assert [k for k, _ in events] == ["retry", "retry"]
        assert "actuator m1y (KST101 26004587): position query failed" in events[0][1]
    finally:
        bench.close()


def test_a_reply_lost_while_connecting_is_retried_and_a_wrong_identity_is_not(emulated: EmulatedLab) -> None:
    events: list[tuple[str, str]] = []
    cfg = lab_config(emulated)
    emulated.controller("m2x").faults.drop_replies = 1  # its answer to the identity query at connection
    emulated.reference.faults.drop_replies = 1
    bench = open_lab_bench(cfg.lab, on_event=lambda kind, message: events.append((kind, message)))
    try:
        assert bench.positions_steps().shape == (4,)
    finally:
        bench.close()
    retried = sorted(message.split(":")[0] for kind, message in events if kind == "retry")
    assert retried == ["actuator m2x (KST101 26003852)", "reference meter (PM160 1922850)"], events
    assert all("connecting failed" in message for _, message in events)

    data = cfg.lab.model_dump()
    data["actuators"][0]["serial"] = "26000001"
    wrong = type(cfg.lab).model_validate(data)
    events.clear()
    with pytest.raises(DeviceError, match="serial number is 26004585, the config expects 26000001"):
        open_lab_bench(wrong, on_event=lambda kind, message: events.append((kind, message)))
    assert events == []  # an answer that names another controller will not change: not retried


def test_a_move_that_does_not_finish_in_time_stops_every_axis() -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=1000.0)
    lab.start()
    try:
        cfg = lab_config(lab, move_timeout_s=0.5)
        bench = open_lab_bench(cfg.lab)
        try:
            bench.move(np.array([0, 10, 0, 0]))  # the step rates are read: 1000 steps/s
            # The mount slows to 10 steps/s: 300 steps would take 30 s, where the rate read gives 0.3 s.
            lab.table.axes[1].velocity_steps_per_s = 10.0
            assert bench.move_time_limit_s(np.array([0, 300, 0, 0])) == pytest.approx(1.6)
            with pytest.raises(DeviceError, match=r"did not finish within 1.6 s \(lab.move_timeout_s=0.5 s"):
                bench.move(np.array([0, 300, 0, 0]))
            assert all(MOVE_STOP in c.received_ids() for c in lab.controllers)
            assert not any(a.moving for a in lab.table.axes)
        finally:
            bench.close()
    finally:
        lab.close()


def test_rollout_with_a_lab_config_runs_on_the_emulated_table(tmp_path: Path, emulated: EmulatedLab) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from fibercouple.config import save_config

    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    result = CliRunner().invoke(app, ["rollout", "--config", str(path), "--episodes", "1", "--seed", "0"])
    assert result.exit_code == 0, result.output
    assert "the table" in result.output.splitlines()[0]
    assert "summary: 1 episodes" in result.output
    assert "simulated" not in result.output  # the table's clock is real time
    moves = [c.received_ids().count(MOVE_RELATIVE) for c in emulated.controllers]
    assert sum(moves) > 0  # the episode's moves reached the emulated controllers through the real driver


@pytest.mark.parametrize(
    ("signum", "name", "status"), [(signal.SIGINT, "Ctrl-C", 130), (signal.SIGTERM, "SIGTERM", 143)]
)
def test_ctrl_c_during_a_scan_takes_the_axis_back_and_says_where_the_axes_stand(
    tmp_path: Path, emulated: EmulatedLab, signum: int, name: str, status: int
) -> None:
    import subprocess
    import sys

    from fibercouple.config import save_config

    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    start = round(emulated.table.axes[0].counter)
    proc = subprocess.Popen(
        [sys.executable, "-m", "fibercouple.cli", "lab", "scan", "--axis", "m1x", "--config", str(path)]
        + ["--points", "401", "-o", str(tmp_path / "scan.csv")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=default_ctrl_c,
    )
    assert proc.stdout is not None
    lines = []
    while not any("point 11/401" in line for line in lines):
        lines.append(proc.stdout.readline())
        assert lines[-1] or proc.poll() is None, "".join(lines)
    proc.send_signal(signum)  # SIGTERM as systemd, Slurm and `timeout` send it: the same stop as Ctrl-C
    out = "".join(lines) + proc.communicate(timeout=60)[0]
    assert proc.returncode == status, out
    assert f"the scan stopped by {name}, nothing written; counters now m1x {start}," in out
    assert round(emulated.table.axes[0].counter) == start
    assert not (tmp_path / "scan.csv").exists()


def test_the_emulated_table_can_be_driven_by_a_beam_testbed() -> None:
    cfg = load_config(Path("examples/testbed-beam-hg10.toml"))
    lab = EmulatedLab(cfg, velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        expected = float(cfg.testbed.coupling().efficiency(np.asarray(cfg.reset.neutral_steps)))
        assert lab.table.efficiency() == pytest.approx(expected)  # one lobe of the HG10 beam
        bench = open_lab_bench(lab.lab_config())
        try:
            assert bench.read_power() == pytest.approx(expected, rel=0.02)  # through the real drivers
        finally:
            bench.close()
    finally:
        lab.close()


def test_a_person_at_the_table_reads_moves_and_goes_back_to_neutral(
    tmp_path: Path, emulated: EmulatedLab, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    from typer.testing import CliRunner

    from fibercouple.bench.lab.bench import lock_table
    from fibercouple.cli import app
    from fibercouple.config import save_config

    runner = CliRunner()
    cfg = lab_config(emulated)
    path = tmp_path / "lab.toml"
    save_config(cfg, path)
    journal = tmp_path / "journal.jsonl"
    monkeypatch.setenv("FIBERCOUPLE_JOURNAL", str(journal))
    start = [a.counter for a in emulated.table.axes]
    status = runner.invoke(app, ["lab", "status", "--config", str(path)])
    assert status.exit_code == 0 and f"m1x: counter {int(start[0])} (still; window" in status.output, status.output
    read = runner.invoke(app, ["lab", "read", "--config", str(path)])
    assert read.exit_code == 0 and "efficiency 0.9" in read.output, read.output
    plan = runner.invoke(app, ["lab", "move", "--axis", "m2x", "--by", "25000", "--dry-run", "--config", str(path)])
    assert plan.exit_code == 0 and "(+25000 steps)" in plan.output and "in 3 move(s)" in plan.output, plan.output
    assert "dry run: nothing was moved" in plan.output and [a.counter for a in emulated.table.axes] == start
    moved = runner.invoke(app, ["lab", "move", "--axis", "m2x", "--by", "25000", "--config", str(path)])
    assert moved.exit_code == 0 and "done: counters now" in moved.output, moved.output
    assert emulated.table.axes[2].counter == start[2] + 25000
    outside = runner.invoke(app, ["lab", "move", "--axis", "m1x", "--to", "9000000", "--config", str(path)])
    assert outside.exit_code == 1 and "would leave the safety window" in outside.output, outside.output
    assert emulated.table.axes[0].counter == start[0]  # refused before the first move
    neutral = runner.invoke(app, ["lab", "neutral", "--config", str(path)])
    assert neutral.exit_code == 0 and "at neutral:" in neutral.output, neutral.output
    assert [a.counter for a in emulated.table.axes] == start
    # What moved is in the table's journal (the dry run and the refused move are not: nothing moved).
    entries = [json.loads(line) for line in journal.read_text().splitlines()]
    assert [e["command"] for e in entries] == ["lab move --axis m2x --by 25000", "lab neutral"]
    assert entries[0]["after_steps"][2] - entries[0]["before_steps"][2] == 25000 and entries[0]["outcome"] == "done"
    assert entries[1]["after_steps"] == [int(x) for x in start] and entries[1]["power"] > 0.9
    shown = runner.invoke(app, ["lab", "journal"])
    assert shown.exit_code == 0 and f"lab neutral: done, m2x {int(start[2]) + 25000}→{int(start[2])}" in shown.output
    held = lock_table(cfg.lab)  # another holder of the table
    try:
        busy = runner.invoke(app, ["lab", "status", "--config", str(path)])
    finally:
        for lock in held:
            lock.release()
    assert busy.exit_code == 0 and busy.output.startswith("in use:"), busy.output


def test_a_dry_run_of_a_scan_a_dead_zone_or_find_light_prints_the_plan_and_moves_nothing(
    tmp_path: Path, emulated: EmulatedLab
) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from fibercouple.config import save_config

    runner = CliRunner()
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    start = [a.counter for a in emulated.table.axes]
    moves_before = [c.received_ids().count(MOVE_RELATIVE) for c in emulated.controllers]
    scan = runner.invoke(
        app, ["lab", "scan", "--axis", "m1y", "--range", "20000", "--points", "5", "--dry-run", "--config", str(path),
              "--out", str(tmp_path / "scan.csv")],
    )  # fmt: skip
    assert scan.exit_code == 0, scan.output
    low, high = int(start[1]) - 10_000, int(start[1]) + 10_000
    assert f"a scan of 5 points: m1y between {low} and {high} steps, 6 move(s)" in scan.output, scan.output
    assert "dry run: nothing was moved" in scan.output and not (tmp_path / "scan.csv").exists()
    zone = runner.invoke(
        app, ["lab", "dead-zone", "--axis", "m2x", "--repeats", "3", "--dry-run", "--config", str(path)]
    )
    assert zone.exit_code == 0 and "3 dead-zone measurement(s): m2x between" in zone.output, zone.output
    outside = runner.invoke(
        app, ["lab", "scan", "--axis", "m1x", "--range", "9000000", "--dry-run", "--config", str(path)]
    )
    assert outside.exit_code == 1 and "safety window" in outside.output, outside.output
    light = runner.invoke(app, ["lab", "find-light", "--radius", "40000", "--dry-run", "--config", str(path)])
    assert light.exit_code == 0 and "then up to 624 points of a grid of" in light.output, light.output
    assert "dry run: nothing was moved" in light.output and "between" in light.output
    assert [a.counter for a in emulated.table.axes] == start
    assert [c.received_ids().count(MOVE_RELATIVE) for c in emulated.controllers] == moves_before
