"""What the table, its meters or a second process can do to a run, injected into the emulated table or the testbed.

Each test asserts the whole outcome: no traceback, the motors stopped, the message, the checkpoint, and that no NaN
or over-range value reached the step log or the replay buffer.
"""

from __future__ import annotations

import io
import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.agents.checkpoint import list_checkpoints
from fibercouple.agents.model_loading import load_model
from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import train
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.faults import Fault, FaultSchedule, apply, parse_fault
from fibercouple.bench.lab import open_lab_bench
from fibercouple.cli import app
from fibercouple.config import Config, load_config, save_config
from fibercouple.errors import CheckpointError, ConfigError, InUseError, RunAbortedError, SafetyLimitError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import Command, default_ctrl_c
from tests.integration.conftest import lab_config
from tests.unit.agents.conftest import TINY

pytestmark = pytest.mark.slow
MOVE_STOP, MOVE_RELATIVE = 0x0465, 0x0448
runner = CliRunner()


def _quiet() -> Reporter:
    return Reporter(1, stream=io.StringIO(), live=False)


def _lab_training(emulated: EmulatedLab, *overrides: str) -> Config:
    return lab_config(
        emulated, load_config(None, [*TINY, "agent.algo=sac", "train.checkpoint_every_steps=20", *overrides])
    )


def _no_bad_values_logged(run: Path) -> None:
    log = StepLog(run / "steps.sqlite")
    # SQLite stores NaN as NULL.
    bad = log.query("SELECT COUNT(*) FROM steps WHERE power IS NULL OR reward IS NULL OR power > 2 OR power < -1")
    log.close()
    assert bad == [(0,)]
    for checkpoint in list_checkpoints(run / "checkpoints"):
        with np.load(checkpoint.path / "replay_buffer.npz") as data:
            for name in ("observations", "next_observations", "rewards"):
                values = data[name]
                assert np.all(np.isfinite(values)) and np.all(np.abs(values) < 1e6), (checkpoint.path, name)


# -- 1. the table vanishes ------------------------------------------------------------------------------------------
class VanishAt(Reporter):
    """A progress display that unplugs the whole emulated table at a given step, and keeps every line."""

    def __init__(self, step: int, lab: EmulatedLab) -> None:
        super().__init__(1, stream=io.StringIO(), live=False)
        self.at, self.lab, self.lines = step, lab, []

    def update(self, step: int, *args: object) -> None:
        if step == self.at:
            apply(self.lab, Fault("vanish"))

    def line(self, message: str) -> None:
        self.lines.append(message)


def test_the_table_vanishing_during_training_ends_in_one_sentence_with_a_checkpoint(tmp_path: Path) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = _lab_training(lab, "train.total_steps=2000")
        reporter = VanishAt(50, lab)
        with pytest.raises(RunAbortedError) as err:
            train(cfg, tmp_path / "run", reporter=reporter)
        events = reporter.lines
    finally:
        lab.close()
    message = str(err.value)
    assert "checkpoint at step 50" in message and f"fibercouple train --resume {tmp_path / 'run'}" in message
    assert "could not be read back" in message or "The axes stand at" in message
    assert list_checkpoints(tmp_path / "run" / "checkpoints")
    stop_failures = [e for e in events if "the other axes are still told to stop" in e]
    assert len(stop_failures) <= 4  # one per controller at most, not one per attempt
    decided = events.index(stop_failures[0])  # the first failure that used up its retries stops every axis
    assert not [e for e in events[decided:] if "retrying" in e]  # and nothing is retried after it
    log = StepLog(tmp_path / "run" / "steps.sqlite")  # the log was closed cleanly, after the bench
    assert log.query("SELECT COUNT(*) FROM events WHERE kind = 'error'")[0][0] == 1
    log.close()


# -- 2. the laser fails during a move ---------------------------------------------------------------------------
def test_a_laser_failure_during_a_move_pauses_and_redoes_the_observation() -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=4000.0)  # a 6000-step move takes 1.5 s
    lab.start()
    try:
        cfg = lab_config(lab)
        events: list[tuple[str, str]] = []
        bench = open_lab_bench(cfg.lab, on_event=lambda kind, message: events.append((kind, message)))
        try:
            FaultSchedule(lab, [Fault("laser-off", at_s=0.4, duration_s=1.5)], report=lambda m: None).start()
            result = bench.move(np.array([6000, 0, 0, 0]))
            kinds = [k for k, _ in events]
            assert kinds.count("laser_pause") == 1 and "laser_resume" in kinds and "laser_during_move" in kinds
            # The in-motion samples of the outage are gone: the power before the move, and after it with the laser on.
            assert result.in_motion.size == 2 and result.sample_times_s.size == 2
            assert result.settled > 0.05
            assert result.settled == pytest.approx(bench.read_power(), rel=1e-3)
        finally:
            bench.close()
    finally:
        lab.close()


# -- 3, 4. NaN and over-range readings of the fiber meter ------------------------------------------------------------
@pytest.mark.parametrize("kind", ["nan", "over-range"])
def test_a_passing_bad_fiber_reading_is_retried(kind: str) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = lab_config(lab, retries=4, retry_backoff_s=0.05)
        events: list[tuple[str, str]] = []
        bench = open_lab_bench(cfg.lab, on_event=lambda kind, message: events.append((kind, message)))
        try:
            FaultSchedule(lab, [Fault(kind, "fiber", at_s=0.0, duration_s=0.1)], report=lambda m: None).start()
            time.sleep(0.02)
            power = bench.read_power()
            assert math.isfinite(power) and 0 < power < 1
            assert any(k == "retry" and "not a power" in m for k, m in events), events
        finally:
            bench.close()
    finally:
        lab.close()


@pytest.mark.parametrize("kind", ["nan", "over-range"])
def test_a_lasting_bad_fiber_reading_ends_training_with_a_checkpoint_and_no_bad_value_logged(
    kind: str, tmp_path: Path
) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = _lab_training(lab, "train.total_steps=2000")
        FaultSchedule(lab, [Fault(kind, "fiber", at_s=3.0)], report=lambda m: None).start()
        with pytest.raises(RunAbortedError) as err:
            train(cfg, tmp_path / "run", reporter=_quiet())
        assert all(MOVE_STOP in c.received_ids() for c in lab.controllers)
    finally:
        lab.close()
    message = str(err.value)
    assert "fiber meter (PM160 1922851): reading failed 3 times" in message and "not a power" in message
    assert "checkpoint at step" in message and "--resume" in message
    _no_bad_values_logged(tmp_path / "run")


def test_rollout_never_shows_a_nan_power(emulated: EmulatedLab, tmp_path: Path) -> None:
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    emulated.fiber.faults.nan = True  # type: ignore[union-attr]
    result = runner.invoke(app, ["rollout", "--config", str(path), "--episodes", "1"])
    assert result.exit_code == 1, result.output
    assert not re.search(r"^\s+\d+\s+nan", result.output, re.M)  # no episode row with a NaN power
    assert "error: fiber meter (PM160 1922851): reading failed" in result.output
    assert "Traceback" not in result.output


# -- 5. failed starts ---------------------------------------------------------------------------------------------
def test_a_start_that_failed_before_its_first_checkpoint_can_be_resumed_or_reused(tmp_path: Path) -> None:
    # No light around neutral: the first reset fails, after the run folder was made.
    dark = "reset.neutral_steps=[5670785.0, 5773194.0, 5661786.0, 5378016.0]"
    run = tmp_path / "run"
    failed = runner.invoke(app, ["train", "--run-dir", str(run), "--steps", "150", *_sets(*TINY, dark)])
    assert failed.exit_code == 1 and "no light around the neutral positions" in failed.output, failed.output
    assert (run / "config.toml").is_file() and not list_checkpoints(run / "checkpoints")
    resumed = runner.invoke(app, ["train", "--resume", str(run)])
    assert resumed.exit_code == 1 and "has no checkpoint yet" in resumed.output, resumed.output
    assert "starting it from step 0 with its saved configuration" in resumed.output
    reused = runner.invoke(app, ["train", "--run-dir", str(run), "--steps", "120", *_sets(*TINY)])
    assert reused.exit_code == 0, reused.output
    assert "never wrote a checkpoint" in reused.output and "reused from step 0" in reused.output
    assert f"done: 120 steps in {run}" in reused.output
    log = StepLog(run / "steps.sqlite")
    assert log.query("SELECT MIN(step), MAX(step), COUNT(*) FROM steps")[0] == (1, 120, 120)
    log.close()


def test_a_missing_init_from_leaves_no_run_folder(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["train", "--run-dir", str(tmp_path / "run"), "--init-from", str(tmp_path / "nope"), *_sets(*TINY)]
    )
    assert result.exit_code == 1 and f"--init-from {tmp_path / 'nope'}: run folder" in result.output
    assert not (tmp_path / "run").exists()


def test_resume_with_fewer_steps_than_done_is_refused(tmp_path: Path) -> None:
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=120"]), tmp_path / "run", reporter=_quiet())
    result = runner.invoke(app, ["train", "--resume", str(tmp_path / "run"), "--steps", "100"])
    assert result.exit_code == 1 and "nothing to do" in result.output and "--steps above 120" in result.output
    assert [c.step for c in list_checkpoints(tmp_path / "run" / "checkpoints")][-1] == 120


# -- 7. damaged checkpoints -------------------------------------------------------------------------------------
@pytest.mark.parametrize("damaged", ["replay_buffer.npz", "model.zip"])
def test_resume_skips_a_damaged_checkpoint_and_names_the_file(damaged: str, tmp_path: Path) -> None:
    cfg = load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"])
    train(cfg, tmp_path / "run", reporter=_quiet())
    latest = tmp_path / "run" / "checkpoints" / "step_000000200" / damaged
    latest.write_bytes(latest.read_bytes()[:100])  # truncated, as by a full disk
    with pytest.raises(CheckpointError, match=f"{damaged} has 100 bytes"):
        load_model(RunDir.open(tmp_path / "run"), step=200)  # asked for by its step: refused, naming the file
    result = runner.invoke(app, ["train", "--resume", str(tmp_path / "run"), "--steps", "250"])
    assert result.exit_code == 0, result.output
    assert f"warning: checkpoint {latest.parent} is damaged: {damaged} has 100 bytes" in result.output
    assert "from step 100 to 250" in result.output


@pytest.mark.parametrize("path", ["damaged", "missing manifest", "deleted"])
def test_a_resume_from_an_older_checkpoint_keeps_every_logged_step(path: str, tmp_path: Path) -> None:
    import sqlite3

    cfg = load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=300", "train.checkpoint_every_steps=100"])
    train(cfg, tmp_path / "run", reporter=_quiet())
    newest = tmp_path / "run" / "checkpoints" / "step_000000300"
    if path == "damaged":
        (newest / "model.zip").write_bytes((newest / "model.zip").read_bytes()[:100])
    elif path == "missing manifest":
        (newest / "meta.json").unlink()
    else:
        import shutil

        shutil.rmtree(newest)
    log = tmp_path / "run" / "steps.sqlite"
    with sqlite3.connect(log) as db:
        before = db.execute("SELECT step, power, action_steps FROM steps WHERE step > 200 ORDER BY step").fetchall()
    result = runner.invoke(app, ["train", "--resume", str(tmp_path / "run"), "--steps", "350"])
    assert result.exit_code == 0, result.output
    if path != "deleted":  # a damaged checkpoint is named as such, whatever is wrong with it
        assert f"warning: checkpoint {newest}" in result.output and "is damaged" in result.output, result.output
    assert "from step 200 to 350" in result.output
    assert "the step log held 100 steps after the checkpoint (201–300); they are kept in" in result.output
    with sqlite3.connect(log) as db:
        kept = db.execute("SELECT step, power, action_steps FROM set_aside_steps ORDER BY step").fetchall()
        why = db.execute("SELECT DISTINCT why FROM set_aside_steps").fetchall()
        steps = db.execute("SELECT MIN(step), MAX(step), COUNT(*) FROM steps").fetchone()
    assert kept == before and len(kept) == 100  # every measured step, as it was
    assert why == [("the run resumed from step_000000200, which does not cover them",)]
    assert steps == (1, 350, 350)  # the log's own history is the new one
    if path != "deleted":  # the damaged folder was not written over: it is kept beside the new checkpoint
        aside = [p.name for p in newest.parent.iterdir() if p.name.startswith("damaged-step_000000300")]
        assert len(aside) == 1 and (newest / "meta.json").is_file()


def test_a_checkpoint_without_its_manifest_is_named_damaged_and_refused_with_strict(tmp_path: Path) -> None:
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"]), tmp_path / "run", reporter=_quiet())
    newest = tmp_path / "run" / "checkpoints" / "step_000000200"
    (newest / "meta.json").unlink()
    run = str(tmp_path / "run")
    result = runner.invoke(app, ["evaluate", run, "--protocol", "episodes", "--episodes", "2"])
    assert result.exit_code == 0, result.output
    assert f"warning: checkpoint {newest} is damaged: its meta.json is missing; it is skipped" in result.output
    strict = runner.invoke(app, ["evaluate", run, "--strict", "--protocol", "episodes", "--episodes", "2"])
    assert strict.exit_code == 1 and "--strict: refused" in strict.output, strict.output


def test_commands_that_load_a_run_say_which_step_they_used_when_the_newest_is_damaged(tmp_path: Path) -> None:
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"]), tmp_path / "run", reporter=_quiet())
    newest = tmp_path / "run" / "checkpoints" / "step_000000200" / "model.zip"
    newest.write_bytes(newest.read_bytes()[:100])
    said = f"warning: checkpoint {newest.parent} is damaged: model.zip has 100 bytes"
    used = "using the checkpoint of step 100, the newest intact one"
    run = str(tmp_path / "run")
    for command in (
        ["evaluate", run, "--protocol", "episodes", "--episodes", "2"],
        ["compare", run, "--tries", "2", "--out", str(tmp_path / "c")],
        ["hold", run, "--duration", "1m", "--out", str(tmp_path / "h")],
    ):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, result.output
        assert said in result.output and used in result.output, result.output
        assert "warning: warning:" not in result.output  # one prefix per message
        strict = runner.invoke(app, [*command[:2], "--strict", *command[2:]])
        assert strict.exit_code == 1 and "--strict: refused" in strict.output, strict.output
        assert "error: checkpoint " in strict.output and "warning:" not in strict.output, strict.output
    assert (tmp_path / "run" / "evaluations" / "episodes-step100.json").is_file()  # named after the step it used
    assert "run@100" in (tmp_path / "c" / "compare.json").read_text()


def test_init_from_a_damaged_checkpoint_names_the_file(tmp_path: Path) -> None:
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=100"]), tmp_path / "pre", reporter=_quiet())
    buffer = tmp_path / "pre" / "checkpoints" / "step_000000100" / "replay_buffer.npz"
    buffer.write_bytes(b"PK")
    result = runner.invoke(
        app,
        ["train", "--algo", "sac", "--run-dir", str(tmp_path / "fine"), "--init-from", f"{tmp_path / 'pre'}:100"]
        + ["--init-replay"]
        + _sets(*TINY),
    )
    assert result.exit_code == 1 and "replay_buffer.npz has 2 bytes" in result.output, result.output
    assert "Traceback" not in result.output


# -- 8. a scan is checked whole before its first move -------------------------------------------------------------
def test_a_scan_that_would_leave_the_window_is_refused_before_the_first_move(
    emulated: EmulatedLab, tmp_path: Path
) -> None:
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    result = runner.invoke(
        app, ["lab", "scan", "--axis", "m1x", "--range", "3200000", "--points", "4", "--config", str(path)]
    )
    assert result.exit_code == 1, result.output
    assert "refused before its first move: point 4 of 4 would leave the safety window (m1x at 7070785" in result.output
    assert MOVE_RELATIVE not in emulated.controller("m1x").received_ids()
    assert not (tmp_path / "scan_m1x.csv").exists()


# -- 9. two processes ---------------------------------------------------------------------------------------------
def test_a_run_folder_in_use_is_refused_with_the_holder(tmp_path: Path) -> None:
    cfg = load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=100"])
    train(cfg, tmp_path / "run", reporter=_quiet())
    holder = RunDir.open(tmp_path / "run")
    holder.acquire()
    try:
        with pytest.raises(InUseError, match=rf"the run {tmp_path / 'run'} is in use by PID {os.getpid()}"):
            train(RunDir.open(tmp_path / "run").config(["train.total_steps=150"]), tmp_path / "run", resume=True)
    finally:
        holder.release()
    extended = train(RunDir.open(tmp_path / "run").config(["train.total_steps=120"]), tmp_path / "run", resume=True)
    assert extended.steps == 120  # free again once the holder let go


def test_a_lock_dies_with_its_process(tmp_path: Path) -> None:
    code = (
        "import sys, time; from fibercouple.store.run_dir import RunDir; "
        f"r = RunDir({str(tmp_path)!r}); r.acquire(); print('locked', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, preexec_fn=default_ctrl_c)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    with pytest.raises(InUseError, match=f"PID {proc.pid}"):
        RunDir(tmp_path).acquire()
    proc.kill()  # kill -9: no chance to clean up
    proc.wait(timeout=10)
    run = RunDir(tmp_path)
    run.acquire()
    run.release()


def test_a_second_process_on_the_same_table_is_refused(emulated: EmulatedLab) -> None:
    cfg = lab_config(emulated)
    first = open_lab_bench(cfg.lab)
    try:
        with pytest.raises(InUseError, match=rf"the controller 26004585 of axis m1x is in use by PID {os.getpid()}"):
            open_lab_bench(cfg.lab)
    finally:
        first.close()
    open_lab_bench(cfg.lab).close()  # free again


# -- 10. every pause is shown ---------------------------------------------------------------------------------------
def test_rollout_shows_a_laser_pause_and_its_end(emulated: EmulatedLab, tmp_path: Path) -> None:
    path = tmp_path / "lab.toml"
    save_config(lab_config(emulated), path)
    threading.Timer(0.8, lambda: emulated.laser(False)).start()
    threading.Timer(2.0, lambda: emulated.laser(True)).start()
    result = runner.invoke(app, ["rollout", "--config", str(path), "--episodes", "3"])
    assert result.exit_code == 0, result.output
    assert "is below the pause threshold" in result.output and "resuming" in result.output


# -- minor --------------------------------------------------------------------------------------------------------
def test_a_folder_given_as_config_or_a_file_as_run_says_what_it_is(tmp_path: Path) -> None:
    (tmp_path / "config.toml").write_text("")
    folder = runner.invoke(app, ["rollout", "--config", str(tmp_path)])
    assert folder.exit_code == 2 and "is a folder, not a TOML file (a run folder?" in folder.output
    a_file = runner.invoke(app, ["evaluate", str(tmp_path / "config.toml")])
    assert a_file.exit_code == 1 and "is a file, not a run folder" in a_file.output


# -- the fault switches of `lab emulate` ---------------------------------------------------------------------------
def test_fault_switches_parse_and_refuse_with_the_syntax() -> None:
    axes = ("m1x", "m1y", "m2x", "m2y")
    assert parse_fault("drop@m2x:30x3", axes) == Fault("drop", "m2x", 30.0, None, 3)
    assert parse_fault("nan@fiber:20+5", axes) == Fault("nan", "fiber", 20.0, 5.0)
    assert parse_fault("vanish:60", axes) == Fault("vanish", None, 60.0)
    for bad, message in [
        ("melt", "KIND one of drop, freeze"),
        ("nan@m1x", "nan takes one of fiber, reference"),
        ("vanish:1+2", "vanish does not clear by itself"),
        ("laser-off:1x2", "only drop takes a count"),
        ("drop:9999999999", r"T=9999999999 s is more than a day"),  # it overflowed the emulator's timer thread
        ("laser-off:1+100000", r"D=100000 s is more than a day"),
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_fault(bad, axes)
    shown = runner.invoke(app, ["lab", "emulate", "-h"], terminal_width=200).output
    assert "KIND[@TARGET][:T[+D][xN]]" in shown  # the whole syntax, brackets and all
    for rate in ("0", "-5", "inf"):
        refused = runner.invoke(app, ["lab", "emulate", "--velocity", rate])
        assert refused.exit_code == 2 and "is not a step rate: give a positive number of steps/s" in refused.output


def test_lab_emulate_runs_a_planned_fault_counting_from_the_first_connection(tmp_path: Path) -> None:
    import socket

    emulator = Command("lab", "emulate", "--fault", "laser-off:0.5+0.5")
    emulator.read_until("fault planned")
    time.sleep(1.5)  # nobody has connected yet: the fault's clock has not started
    port = int(re.search(r"socket://127\.0\.0\.1:(\d+)", "".join(emulator.lines)).group(1))  # type: ignore[union-attr]
    with socket.create_connection(("127.0.0.1", port)):
        emulator.read_until("fault cleared")
    out = emulator.interrupt(timeout_s=30)
    assert "fault planned: laser-off at 0.5 s for 0.5 s" in out
    assert out.index("first connection: the planned faults count from now") < out.index("fault started: laser-off")
    assert "emulated table stopped" in out


def test_two_emulated_tables_on_one_computer_with_port_bases_of_their_own(tmp_path: Path) -> None:
    import socket

    with socket.socket() as probe:  # a free range: the OS's choice of a port, and the next ones after it
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
    base = min(base, 64000)
    lab = "examples/lab-emulated.toml"
    first = Command("lab", "emulate", "--config", lab, "--port-base", str(base))
    first.read_until("emulated table running")
    try:
        second = Command("lab", "emulate", "--config", lab, "--port-base", str(base + 10))
        second.read_until(f"127.0.0.1::{base + 15}::SOCKET")  # the reference meter, after the fiber meter
        out = second.interrupt(timeout_s=30)
        assert f"socket://127.0.0.1:{base + 10}" in out and f"127.0.0.1::{base + 14}::SOCKET" in out, out
        clash = runner.invoke(app, ["lab", "emulate", "--config", lab, "--port-base", str(base)])
        assert clash.exit_code == 1 and "--port-base" in clash.output, clash.output
    finally:
        first.interrupt(timeout_s=30)


def _sets(*settings: str) -> list[str]:
    return [arg for s in settings for arg in ("--set", s)]


def test_a_move_plan_beyond_the_window_is_a_safety_error() -> None:
    from fibercouple.bench import make_guard, make_virtual_bench

    cfg = Config()
    guard = make_guard(cfg, make_virtual_bench(cfg))
    start = guard.positions_steps()
    with pytest.raises(SafetyLimitError, match="point 2 of 2"):
        guard.check_plan(np.stack([start, start + [5_000_000, 0, 0, 0]]), "a plan")
    assert np.array_equal(guard.positions_steps(), start)


def test_evaluate_on_the_table_shows_and_logs_a_laser_pause(emulated: EmulatedLab, tmp_path: Path) -> None:
    cfg = _lab_training(
        emulated, "train.total_steps=40", "agent.hyperparameters={buffer_size=2000, learning_starts=1000}"
    )
    train(cfg, tmp_path / "run", reporter=_quiet())
    threading.Timer(1.0, lambda: emulated.laser(False)).start()
    threading.Timer(2.0, lambda: emulated.laser(True)).start()
    result = runner.invoke(app, ["evaluate", str(tmp_path / "run"), "--protocol", "episodes", "--episodes", "2"])
    assert result.exit_code == 0, result.output
    assert "is below the pause threshold" in result.output and "resuming" in result.output
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    kinds = log.query("SELECT step, kind FROM events WHERE message LIKE 'evaluate: laser check%'")
    log.close()
    assert (40, "laser_pause") in kinds and (40, "laser_resume") in kinds


# -- a run's history is never destroyed by a command -------------------------------------------------------------
def test_resume_never_overwrites_a_step_log_it_cannot_continue(tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "run"
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"]), run, reporter=_quiet())
    shutil.rmtree(run / "checkpoints")

    def history() -> list[tuple[object, ...]]:
        log = StepLog(run / "steps.sqlite")
        try:
            return log.query("SELECT step, power, reward FROM steps ORDER BY step")
        finally:
            log.close()

    before = history()
    for command in (["train", "--resume", str(run), "--steps", "300"], ["train", "--out", str(run), *_sets(*TINY)]):
        refused = runner.invoke(app, command)
        assert refused.exit_code == 1 and "200 logged steps but no checkpoint" in refused.output, refused.output
        assert history() == before and len(before) == 200


def test_an_emptied_or_damaged_step_log_is_said_kept_aside_and_the_run_goes_on(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"]), run, reporter=_quiet())
    (run / "steps.sqlite").write_bytes(b"")
    for leftover in ("steps.sqlite-wal", "steps.sqlite-shm"):
        (run / leftover).unlink(missing_ok=True)
    emptied = runner.invoke(app, ["train", "--resume", str(run), "--steps", "250"])
    assert emptied.exit_code == 0, emptied.output
    assert "holds no steps though the checkpoint is at step 200" in emptied.output
    (run / "steps.sqlite").write_bytes(b"this is not a database" * 100)
    for command in (["evaluate", str(run), "--protocol", "episodes", "--episodes", "1"], ["plot", str(run)]):
        said = runner.invoke(app, command)
        assert said.exit_code == 1 and "is damaged" in said.output and "Traceback" not in said.output, said.output
    resumed = runner.invoke(app, ["train", "--resume", str(run), "--steps", "300"])
    assert resumed.exit_code == 0, resumed.output
    assert "It is kept as" in resumed.output and f"done: 300 steps in {run}" in resumed.output
    kept = list(run.glob("steps.sqlite.damaged-*"))
    assert len(kept) == 1 and kept[0].read_bytes().startswith(b"this is not a database")


def test_a_step_log_with_a_garbage_page_is_a_sentence_and_the_resume_keeps_it(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(load_config(None, [*TINY, "agent.algo=sac", "train.total_steps=200"]), run, reporter=_quiet())
    for leftover in ("steps.sqlite-wal", "steps.sqlite-shm"):
        (run / leftover).unlink(missing_ok=True)
    log = bytearray((run / "steps.sqlite").read_bytes())
    page = 4096
    assert len(log) > 4 * page
    log[3 * page : 4 * page] = b"A" * page  # one page of the steps turned to garbage; the header still reads
    (run / "steps.sqlite").write_bytes(bytes(log))
    said = runner.invoke(app, ["plot", str(run), "--out", str(tmp_path / "p.png")])
    assert said.exit_code == 1 and "is damaged" in said.output and "Traceback" not in said.output, said.output
    resumed = runner.invoke(app, ["train", "--resume", str(run), "--steps", "300"])
    assert resumed.exit_code == 0, resumed.output
    assert "is damaged" in resumed.output and "It is kept as" in resumed.output
    kept = list(run.glob("steps.sqlite.damaged-*"))
    # Kept as it was: every page past SQLite's 100-byte file header (whose change counter an open may bump).
    assert len(kept) == 1 and kept[0].read_bytes()[100:] == bytes(log)[100:]
