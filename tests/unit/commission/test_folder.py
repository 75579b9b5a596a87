"""The commissioning folder and the order of the stages: every refusal comes before anything moves."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.commission import STAGES, CommissionFolder, CommissionOptions, commission, plan_stages
from fibercouple.commission.context import CommissionError
from fibercouple.config import load_config
from fibercouple.errors import ConfigError

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
LAB = EXAMPLES / "lab-emulated.toml"


def _lab(*overrides: str):
    return load_config(LAB, list(overrides))


def _finished(folder: CommissionFolder, *names: str) -> None:
    for name in names:
        folder.finish(name, {}, 0.0, 0.0, 0)


def test_a_new_folder_runs_every_stage_and_a_stopped_one_continues_where_it_stopped(tmp_path: Path) -> None:
    folder = CommissionFolder.open(tmp_path / "c", _lab())
    assert plan_stages(folder).stages == STAGES
    _finished(folder, "check", "first-light")
    folder.begin("scans")  # then the process died
    reopened = CommissionFolder.open(tmp_path / "c", _lab())
    assert reopened.stages["scans"].status == "stopped"
    assert plan_stages(reopened).stages == STAGES[2:]
    assert plan_stages(reopened, until="play").stages == ("scans", "play")


def test_from_redo_and_until(tmp_path: Path) -> None:
    folder = CommissionFolder.open(tmp_path / "c", _lab())
    _finished(folder, *STAGES)
    assert plan_stages(folder).stages == ()
    assert "every stage has finished" in plan_stages(folder).reason
    assert plan_stages(folder, start="testbed").stages == STAGES[5:]
    assert plan_stages(folder, redo="scans").stages == ("scans",)  # the others stay as they were
    folder.stages["report"].status = "pending"
    assert plan_stages(folder, redo="deploy").stages == ("deploy", "report")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"start": "play"}, "--from play: the stage check before it has not finished"),
        ({"redo": "couple"}, "--redo couple: the stage check before it"),
        ({"start": "scans", "redo": "play"}, "give one of them"),
        ({"until": "nowhere"}, "--until 'nowhere' is not a stage"),
    ],
)
def test_a_stage_out_of_order_is_refused(tmp_path: Path, kwargs: dict[str, str], message: str) -> None:
    folder = CommissionFolder.open(tmp_path / "c", _lab())
    with pytest.raises(ConfigError, match=message):
        plan_stages(folder, **kwargs)


def test_a_folder_of_another_table_or_of_other_files_is_refused(tmp_path: Path) -> None:
    CommissionFolder.open(tmp_path / "c", _lab())
    other = _lab("lab.actuators=[{name='m1x', serial='26009999'}, {name='m1y', serial='26004587'}, "
                 "{name='m2x', serial='26003852'}, {name='m2y', serial='26003794'}]")  # fmt: skip
    with pytest.raises(ConfigError, match=r"commissioning of another table .*m1x kst101 26004585"):
        CommissionFolder.open(tmp_path / "c", other)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match=r"other files and no commission\.json"):
        CommissionFolder.open(tmp_path / "busy", _lab())
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="is a file"):
        CommissionFolder.open(tmp_path / "file", _lab())
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "commission.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ConfigError, match="not the state of a commissioning"):
        CommissionFolder.open(tmp_path / "bad", _lab())


def test_a_virtual_configuration_an_unknown_agent_or_a_bad_count_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs a lab configuration"):
        commission(load_config(None), tmp_path / "c", CommissionOptions())
    with pytest.raises(CommissionError, match="--agent 'dqn'"):
        commission(_lab(), tmp_path / "c", CommissionOptions(agent="dqn"))
    with pytest.raises(CommissionError, match="--scan-points 3"):
        CommissionOptions(scan_points=3)
    assert not (tmp_path / "c").exists()  # refused before a folder was made


def test_the_command_refuses_in_one_sentence_before_anything_moves(tmp_path: Path) -> None:
    runner = CliRunner()
    virtual = runner.invoke(app, ["commission", "--out", str(tmp_path / "v")])
    assert virtual.exit_code == 2 and "needs a lab configuration" in virtual.output
    order = runner.invoke(app, ["commission", "--config", str(LAB), "--out", str(tmp_path / "o"), "--from", "couple"])
    assert order.exit_code == 2 and "the stage check before it has not finished" in order.output
    assert not (tmp_path / "o" / "scans").exists()


def test_a_folder_that_another_commissioning_runs_in_is_refused_before_anything_moves(tmp_path: Path) -> None:
    from fibercouple.errors import InUseError
    from fibercouple.locks import ProcessLock

    CommissionFolder.open(tmp_path / "c", _lab())
    with (
        ProcessLock(tmp_path / "c" / ".lock", "the commissioning"),
        pytest.raises(InUseError, match=r"the commissioning .* is in use by PID"),
    ):
        commission(_lab(), tmp_path / "c", CommissionOptions(yes=True), echo=lambda line: None)
    data = json.loads((tmp_path / "c" / "commission.json").read_text())
    assert {stage["status"] for stage in data["stages"].values()} == {"pending"}  # no stage began
