"""``study run``: every run in its own folder, a report, finished runs skipped, interrupted ones resumed, a crash
retried once without stopping the others; the local process pool and (when installed) Ray."""

from __future__ import annotations

import importlib.util
import json
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.errors import ConfigError
from fibercouple.studies.report import write_report
from fibercouple.studies.runner import load_study_folder, open_study, run_status, run_study
from tests.conftest import Command

pytestmark = pytest.mark.slow
runner = CliRunner()

STUDY = """
name = "tiny"
title = "Two histories"
paper = "none"
base = [
    "agent.algo='sac'", "agent.net_arch=[16]", "agent.hyperparameters={buffer_size=2000, learning_starts=50}",
    "agent.device='cpu'", "train.checkpoint_every_steps=100", "train.eval_every_steps=150", "train.eval_episodes=2",
    "train.tensorboard=false",
]
grid = { "env.history_length" = [2, 3] }
seeds = 1
steps = %d
until_goal_tries = 2
marks_steps = [150]
"""


def _study(tmp_path: Path, steps: int = 300) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(STUDY % steps)
    return path


def _quiet(_: str) -> None:
    pass


def test_a_study_runs_every_run_in_its_folder_and_reports(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    scaled = open_study(_study(tmp_path), folder)
    result = run_study(scaled, folder, jobs=2, echo=_quiet)
    assert sorted(result.done) == ["history_length-2_seed0", "history_length-3_seed0"] and not result.failed
    for run in scaled.runs:
        run_dir = folder / "runs" / run.name
        assert (run_dir / "config.toml").is_file() and (run_dir / "steps.sqlite").is_file()
        status = json.loads((run_dir / "study_run.json").read_text())
        assert status["status"] == "done" and status["until_goal"]["tries"] == 2
        assert (run_dir / "evaluations" / "until-goal-step300.json").is_file()
        assert run_status(folder, run) == ("done", 300)
    written = write_report(folder, reps=200)
    text = written.markdown.read_text()
    assert "| history_length=2 |" in text and "| history_length=3 |" in text
    assert "paper @ 150" in text and "IQM @ 300" in text
    for name in ("curves.png", "bars.png", "curves.csv"):
        assert (folder / name).stat().st_size > 0
    # the commands on the finished folder: status, report, plot of the study and of one of its runs
    status = runner.invoke(app, ["study", "status", str(folder)])
    assert status.exit_code == 0 and "2 done" in status.output, status.output
    report = runner.invoke(app, ["study", "report", str(folder), "--reps", "200"])
    assert report.exit_code == 0 and "| history_length=3 |" in report.output, report.output
    png = tmp_path / "curves.png"
    plotted = runner.invoke(app, ["plot", str(folder), str(folder / "runs" / scaled.runs[0].name), "--out", str(png)])
    assert plotted.exit_code == 0 and png.stat().st_size > 0, plotted.output
    bad = runner.invoke(app, ["plot", str(tmp_path)])
    assert bad.exit_code == 2 and "neither a run folder" in bad.output
    # the same again: nothing to do
    again = run_study(load_study_folder(folder), folder, jobs=2, echo=_quiet)
    assert sorted(again.skipped) == sorted(result.done) and not again.done


def test_a_folder_of_another_study_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    open_study(_study(tmp_path), folder)
    with pytest.raises(ConfigError, match="holds the study 'tiny' at scale 'full'"):
        open_study(_study(tmp_path), folder, "smoke")
    with pytest.raises(ConfigError, match="is not a study folder"):
        load_study_folder(tmp_path)


def test_a_crashed_run_is_retried_once_and_never_stops_the_others(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    scaled = open_study(_study(tmp_path, steps=120), folder)
    (folder / "runs").mkdir()
    (folder / "runs" / "history_length-2_seed0").write_text("not a folder")  # its run cannot start
    lines: list[str] = []
    result = run_study(scaled, folder, jobs=1, echo=lines.append)
    assert list(result.failed) == ["history_length-2_seed0"]
    assert result.done == ["history_length-3_seed0"]
    assert sum("trying it once more" in line for line in lines) == 1
    assert any("FAILED history_length-2_seed0" in line for line in lines)


def test_an_interrupted_study_resumes_and_skips_the_finished_runs(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    study = _study(tmp_path, steps=1000)
    command = Command("study", "run", str(study), "--out", str(folder), "--jobs", "1", "--no-report")
    command.read_until("to run on local")
    scaled = load_study_folder(folder)
    first, second = scaled.runs
    # wait until the first run has a checkpoint, then Ctrl-C
    deadline = time.monotonic() + 120
    while run_status(folder, first)[1] < 200:
        assert time.monotonic() < deadline, "no checkpoint within 2 minutes"
        time.sleep(0.5)
    output = command.interrupt()
    assert command.proc.returncode == 130, output
    assert "run the same command again to continue" in output
    status, steps = run_status(folder, first)
    assert status == "interrupted" and 0 < steps < 1000
    assert run_status(folder, second)[0] == "pending"
    # again: the interrupted run continues from its checkpoint, the other starts
    result = run_study(scaled, folder, jobs=1, echo=_quiet)
    assert sorted(result.done) == [first.name, second.name]
    log = (folder / "runs" / first.name / "train.log").read_text()
    assert log.count("--- attempt") == 2
    assert "from step 0 to 1000" in log and f"from step {steps} to 1000" in log
    assert run_study(scaled, folder, jobs=1, echo=_quiet).skipped == [first.name, second.name]


@pytest.fixture
def local_ray() -> Iterator[None]:
    """A local Ray for one test, shut down after it (its idle workers would hold memory through the suite)."""
    import ray

    yield
    ray.shutdown()


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (the dev extra has it)")
def test_the_ray_executor_on_a_local_ray_resumes_retries_and_skips(tmp_path: Path, local_ray: None) -> None:
    from fibercouple.agents.callbacks import StopRequest
    from fibercouple.agents.train import train
    from fibercouple.config import config_from_dict
    from tests.unit.agents.test_train import StopAt

    folder = tmp_path / "study"
    scaled = open_study(_study(tmp_path, steps=200), folder)
    first, second = scaled.runs
    # The first run was interrupted at step 100 (a checkpoint there); the second cannot start (its folder is a file).
    stop = StopRequest()
    cfg = config_from_dict({}, [*first.overrides, "train.total_steps=200"])
    assert train(cfg, folder / "runs" / first.name, stop=stop, reporter=StopAt(100, stop)).interrupted
    (folder / "runs" / second.name).write_text("not a folder")
    lines: list[str] = []
    result = run_study(scaled, folder, executor="ray", jobs=2, echo=lines.append)
    assert result.done == [first.name] and list(result.failed) == [second.name]
    assert sum("trying it once more" in line for line in lines) == 1  # a failed task is retried once
    log = (folder / "runs" / first.name / "train.log").read_text()
    assert "from step 100 to 200" in log  # resumed from its checkpoint, not started again
    (folder / "runs" / second.name).unlink()
    again = run_study(scaled, folder, executor="ray", jobs=2, echo=_quiet)
    assert again.skipped == [first.name] and again.done == [second.name] and not again.failed


def test_the_commands(tmp_path: Path) -> None:
    listed = runner.invoke(app, ["study", "list"])
    assert listed.exit_code == 0 and "algorithms" in listed.output and "reset_methods" in listed.output
    shown = runner.invoke(app, ["study", "show", "algorithms", "--scale", "reduced"])
    assert shown.exit_code == 0, shown.output
    assert "9 runs (3 groups × 3 seeds) of 10000 steps" in shown.output
    assert "differs from the authors' code" in shown.output
    bad = runner.invoke(app, ["study", "run", "algorithms", "--set", "env.p_goal=7", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "env.p_goal" in bad.output
    assert not (tmp_path / "x").exists()  # a bad setting is refused before anything is written
    full = runner.invoke(app, ["study", "run", "algorithms", "--out", str(tmp_path / "full")])
    assert full.exit_code == 2, full.output
    assert "to run: 105 runs, about" in full.output and "core-hours" in full.output
    assert "add --yes to start it, or try --scale reduced" in full.output
    assert not (tmp_path / "full").exists()  # asked, not answered: nothing started, nothing written
    cost = runner.invoke(app, ["study", "show", "algorithms", "--scale", "reduced"]).output
    assert "cost: 9 runs, about" in cost


def test_a_shipped_study_at_smoke_scale(tmp_path: Path) -> None:
    out = tmp_path / "resets"
    result = runner.invoke(app, ["study", "run", "reset_methods", "--scale", "smoke", "--out", str(out), "--jobs", "2"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["A_seed0", "B_seed0"]
    text = (out / "report.md").read_text()
    assert "Reset methods A, B and C" in text and "| A |" in text and "| B |" in text
    assert "scale **smoke**" in text and "at steps rounded to 32, not the paper's 500" in text
    curves = pd.read_csv(out / "curves.csv")
    assert sorted(curves["group"].unique()) == ["A", "B"]
    assert all(n >= 2 for n in curves.groupby("group").size())  # a curve, not a dot: the report's figures show
