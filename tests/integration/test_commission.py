"""``fibercouple commission`` on the emulated table: the real drivers, a coupled table, a stop in a middle stage."""

from __future__ import annotations

import json
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fibercouple.commission.learn as learn
from fibercouple.alerts import Alerter, AlertRules
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.faults import Fault, apply
from fibercouple.commission import CommissionError, CommissionOptions, commission
from fibercouple.commission.folder import STAGE_TITLES
from fibercouple.config import Config, load_config, save_config
from fibercouple.store.steplog import StepLog
from tests.conftest import Command
from tests.integration.conftest import lab_config

pytestmark = pytest.mark.slow

RHO = 0.6
PRECISION = [[1.0, 0.0, -RHO, 0.0], [0.0, 1.0, 0.0, -RHO], [-RHO, 0.0, 1.0, 0.0], [0.0, -RHO, 0.0, 1.0]]
#: Small counts: the test is about the stages and what they recover, not about the statistics of the play.
OPTIONS = CommissionOptions(scan_points=21, play_repeats=3, play_far_steps=5000, tries=3, yes=True)


class StopAt:
    """An echo that raises KeyboardInterrupt (a Ctrl-C) the first time a line contains ``text``."""

    def __init__(self, text: str) -> None:
        self.text, self.lines, self.fired = text, [], False

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        if not self.fired and self.text in line:
            self.fired = True
            raise KeyboardInterrupt


def test_commission_recovers_the_emulated_optics_and_continues_after_a_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    truth = load_config(
        None,
        ["testbed.noise_factor=1", "testbed.actuator_model='backlash'", "testbed.meter_noise_relative=0.0005",
         f"testbed.precision={PRECISION}", "env.p_goal=0.85"],
    )  # fmt: skip
    lab = EmulatedLab(truth, velocity_steps_per_s=200_000.0, seed=7)
    lab.start()
    out = tmp_path / "commission"
    try:
        cfg = lab_config(lab)
        plays = [a.play_steps for a in lab.table.axes]
        stop = StopAt("m2x: point 1/")  # in the scans, after m1x and m1y were scanned
        with pytest.raises(KeyboardInterrupt):
            commission(cfg, out, OPTIONS, echo=stop)
        state = json.loads((out / "commission.json").read_text())
        assert state["stages"]["first-light"]["status"] == "done"
        assert state["stages"]["scans"]["status"] == "stopped"
        assert sorted(state["stages"]["scans"]["results"]["axes"]) == ["m1x", "m1y"]
        # The stopped scan took its axis back: the counters are where the scans started.
        assert lab.table.axes[2].counter == pytest.approx(cfg.reset.neutral_steps[2], abs=1)

        again = StopAt("never")
        folder = commission(cfg, out, OPTIONS, echo=again)
        assert again.lines[0] == "[3/9] scans: " + STAGE_TITLES["scans"] + " (continued where it stopped)"
        assert not any("m1x: point" in line for line in again.lines)  # and at the axis
        assert all(folder.done(s) for s in folder.stages)
        _the_table_is_what_the_emulator_is(truth, cfg, plays, folder, out)
        _the_next_commands_run_as_printed(out, tmp_path)
        _agents_fine_tune_until_the_budget(cfg, out, monkeypatch)
    finally:
        lab.close()
    _the_folder_moves_whole(out, tmp_path, monkeypatch)


def _the_next_commands_run_as_printed(out: Path, tmp_path: Path) -> None:
    """The report's "What to run next": this environment's fibercouple, paths that exist, the first one run as is."""
    import shlex
    import subprocess

    report = (out / "report.md").read_text()
    block = report.split("## What to run next", 1)[1].split("```")[1]
    commands = [shlex.split(line) for line in block.strip().splitlines() if not line.startswith("#")]
    assert [c[1] for c in commands][:2] == ["align", "hold"] and commands[-1][1] == "commission"
    for argv in commands:
        assert Path(argv[0]).is_file(), argv  # the venv's own script, whatever the PATH
        named = [a for k, a in enumerate(argv) if a.startswith("/") and argv[k - 1] not in ("--out", "-o")]
        assert all(Path(a).exists() for a in named), argv
    elsewhere = tmp_path / "another-folder"
    elsewhere.mkdir()
    done = subprocess.run(commands[0], cwd=elsewhere, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "coupled" in done.stdout or "reached" in done.stdout, done.stdout


def _the_folder_moves_whole(out: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Copied elsewhere (the office PC) with the original gone, its files still work, from any folder."""
    import shutil

    from typer.testing import CliRunner

    from fibercouple.cli import app

    moved = tmp_path / "elsewhere" / "commission-copy"
    shutil.copytree(out, moved)
    shutil.rmtree(out)
    assert "play/" in (moved / "testbed.toml").read_text()  # its paths are the folder's own
    table = load_config(moved / "my-table.toml")
    assert table.testbed.dead_zone_files and all(p.is_file() for p in table.testbed.dead_zone_files)
    assert "query" not in (moved / "my-table.toml").read_text()  # a thorlabs-pm's section has no scpi keys
    elsewhere = tmp_path / "somewhere-else"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    testbed = str(moved / "testbed.toml")
    for args in (
        ["testbed", "show", "--config", testbed],
        ["testbed", "show", "--config", str(moved / "my-table.toml")],
        ["align", "--config", testbed, "--max-episodes", "3"],
        ["hold", "--aligner", "quadratic", "--config", testbed, "--duration", "10m", "--out", "hold"],
        ["train", "--config", testbed, "--algo", "sac", "--steps", "64", "--out", "run", "--set",
         "agent.net_arch=[16]", "--set", "train.eval_every_steps=0"],
    ):  # fmt: skip
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, (args, result.output)


def _the_table_is_what_the_emulator_is(truth: Config, cfg: Config, plays: list[float], folder: Any, out: Path) -> None:
    tb = load_config(out / "testbed.toml").testbed
    true_widths = np.asarray(truth.testbed.width_steps)
    assert np.allclose(tb.width_steps, true_widths, rtol=0.05)
    assert tb.precision is not None and np.allclose(tb.precision, PRECISION, atol=0.05)
    assert tb.amplitude == pytest.approx(truth.testbed.amplitude, rel=0.05)
    assert tb.meter_noise_relative == pytest.approx(np.sqrt(2) * 0.0005, rel=0.5)  # fiber and reference meters
    play = folder.results("play")["axes"]
    for name, true_play in zip(cfg.testbed.axis_names, plays, strict=True):
        assert abs(play[name]["median_steps"] - true_play) <= max(50, 0.2 * true_play), (name, play[name], true_play)

    table = load_config(out / "my-table.toml")
    assert table.lab == cfg.lab  # the same connections, serials and timing
    assert table.reset.neutral_steps == folder.results("couple")["optimum_steps"]
    assert table.testbed.precision == tb.precision
    # The aligner of every later command (and of the couple stage) follows the measured play.
    measured = [round(play[name]["median_steps"], 1) for name in cfg.testbed.axis_names]
    assert table.aligner.play_steps == measured
    assert load_config(out / "testbed.toml").aligner.play_steps == measured
    # The peak it fitted is what a later align expects; the couple stage started from the scans' best point and
    # says whether its moves undid each other.
    couple = folder.results("couple")
    assert table.aligner.peak_power == pytest.approx(couple["fitted_peak"], abs=1e-4)
    assert couple["align_moves"] <= 15 and isinstance(couple["dithers"], list)
    report = (out / "report.md").read_text()
    assert "From the best point of the scans" in report and ("no dithering" in report or "stretch(es)" in report)
    deploy = folder.results("deploy")["contenders"]["quadratic"]
    assert deploy["reached"] == 1.0
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "Deployment test" in html
    assert "my-table.toml" in (out / "report.md").read_text()


def _agents_fine_tune_until_the_budget(cfg: Config, out: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # A test that cannot be passed: the stage fine-tunes chunk after chunk to its budget, testing after each.
    monkeypatch.setattr(learn, "PASS_FIRST_EPISODE", 1.01)
    options = replace(OPTIONS, tries=2, agent="pretrained", table_steps=40, chunk_steps=20)
    lines: list[str] = []
    folder = commission(cfg, out, options, echo=lines.append, start="agent")
    agent = folder.results("agent")
    assert [t["table_steps"] for t in agent["tests"]] == [0, 20, 40]
    assert agent["passed"] is False and agent["agent"] == str(out / "agent" / "pretrained" / "fine-tune")
    steps = StepLog(out / "agent" / "pretrained" / "fine-tune" / "steps.sqlite").query("SELECT MAX(step) FROM steps")
    assert steps[0][0] == 40
    contenders = folder.results("deploy")["contenders"]
    assert set(contenders) == {"quadratic", agent["agent"]}
    assert "## Agent" in (out / "report.md").read_text()
    # Another agent, pre-trained on the table's own testbed first: its own folders and tests.
    sac = replace(options, agent="sac", pretrain_steps=60, table_steps=20)
    folder = commission(cfg, out, sac, echo=lines.append, start="agent")
    agent = folder.results("agent")
    assert agent["name"] == "sac" and [t["table_steps"] for t in agent["tests"]] == [0, 20]
    pretrain = load_config(out / "agent" / "sac" / "pretrain" / "config.toml")
    assert pretrain.bench.kind == "virtual" and pretrain.agent.residual == "quadratic"
    assert pretrain.testbed.precision == load_config(out / "testbed.toml").testbed.precision


def test_first_light_moves_neutral_only_to_a_better_point(tmp_path: Path) -> None:
    centre = Config().testbed.centre_steps
    dark = [centre[0] + 40_000, *centre[1:]]  # 3.3 widths off on m1x: P 0.004 there
    truth = load_config(None, [f"reset.neutral_steps={dark}"])
    lab = EmulatedLab(truth, velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = lab_config(lab)
        lines: list[str] = []
        folder = commission(cfg, tmp_path / "c", OPTIONS, echo=lines.append, until="first-light")
        light = folder.results("first-light")
        assert light["searched"] and light["moved_neutral"]
        assert light["neutral_power"] < 0.01 < cfg.reset.neutral_below_power <= light["best_power"]
        assert folder.found["reset.neutral_steps"] == light["neutral_steps"] != [round(x) for x in dark]
        # Again, from the new neutral: light there, so nothing moves it.
        again = commission(cfg, tmp_path / "c", OPTIONS, echo=lines.append, redo="first-light", until="first-light")
        assert again.results("first-light")["moved_neutral"] is False
        assert again.found["reset.neutral_steps"] == light["neutral_steps"]
    finally:
        lab.close()


def test_ctrl_c_stops_the_command_and_the_same_command_continues(tmp_path: Path) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = lab_config(lab)
        config = save_config(cfg, tmp_path / "my-lab.toml")
        args = ["commission", "--config", str(config), "--out", str(tmp_path / "c"), "--yes", "--scan-points", "21",
                "--scan-range", "60000", "--until", "scans"]  # fmt: skip
        first = Command(*args)
        first.read_until("m1y: point 1/")
        out = first.interrupt()
        assert first.proc.returncode == 130, out
        assert "commission stopped by Ctrl-C: every axis was stopped" in out
        state = json.loads((tmp_path / "c" / "commission.json").read_text())
        assert state["stages"]["scans"]["status"] == "stopped"
        assert list(state["stages"]["scans"]["results"]["axes"]) == ["m1x"]
        assert lab.table.axes[1].counter == pytest.approx(cfg.reset.neutral_steps[1], abs=1)  # m1y taken back
        second = Command(*args)
        rest = second.proc.communicate(timeout=120)[0]
        assert second.proc.returncode == 0, rest
        assert rest.startswith("[3/9] scans") and "m1x: point" not in rest and "m2y: centre" in rest
    finally:
        lab.close()


class Hooks:
    """An echo that does something to the emulated table the first time a line contains each text."""

    def __init__(self, actions: dict[str, Any]) -> None:
        self.actions, self.lines = dict(actions), []

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        for text in [t for t in self.actions if t in line]:
            self.actions.pop(text)()


def test_a_laser_pause_pauses_a_stage_and_a_fault_fails_it_until_the_same_command_continues(tmp_path: Path) -> None:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    options = replace(OPTIONS, scan_range_steps=60_000, scan_points=11, play_repeats=2, play_far_steps=3000)
    try:
        cfg = lab_config(lab)

        def laser_off_for_a_second() -> None:
            lab.laser(False)
            threading.Timer(1.0, lambda: lab.laser(True)).start()

        hooks = Hooks({
            "m1x: point 1/": laser_off_for_a_second,
            "m1y: repeat 1/": lambda: apply(lab, Fault("nan", "fiber")),
        })  # fmt: skip
        alerts = Alerter(None, AlertRules(laser_s=0.3), echo=lambda line: None)
        with pytest.raises(CommissionError, match=r"stage play failed: .* the same command continues at play"):
            commission(cfg, tmp_path / "c", options, echo=hooks, until="play", alerter=alerts)
        assert [e["kind"] for e in alerts.sent] == ["laser-off", "fault"] and alerts.sent[1]["stage"] == "play"
        text = "\n".join(hooks.lines)
        assert "pausing until" in text and "resuming" in text
        state = json.loads((tmp_path / "c" / "commission.json").read_text())
        assert state["stages"]["scans"]["status"] == "done"
        assert state["stages"]["play"]["status"] == "failed" and list(state["stages"]["play"]["results"]["axes"]) == [
            "m1x"
        ]
        apply(lab, Fault("nan", "fiber"), on=False)
        again: list[str] = []
        folder = commission(cfg, tmp_path / "c", options, echo=again.append, until="play", alerter=alerts)
        assert (
            folder.done("play") and again[0] == "[4/9] play: " + STAGE_TITLES["play"] + " (continued where it stopped)"
        )
        assert folder.stages["play"].interruptions == 1 and "failed" in folder.stages["play"].last_interruption
        assert alerts.sent[-1]["kind"] == "finished"
        assert not any("m1x: repeat" in line for line in again)
    finally:
        lab.close()
