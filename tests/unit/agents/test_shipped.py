"""Shipped agents: a run folder inside the package, named by a word, read and never written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import fibercouple.agents.shipped as shipped
from fibercouple.agents.export import export_agent
from fibercouple.agents.reports import evaluate_run
from fibercouple.agents.residual import ResidualPolicy
from fibercouple.agents.sources import RunRef, load_agent, load_policy
from fibercouple.agents.train import train
from fibercouple.errors import CheckpointError
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

RESIDUAL = [*TINY, "agent.algo=sac", "agent.residual='quadratic'", "env.p_goal=0.9"]


@pytest.fixture
def packaged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A residual agent trained for 100 steps, exported as the shipped ``pretrained`` into a package of the test."""
    run = tmp_path / "source"
    train(make_cfg(*RESIDUAL, "train.total_steps=100"), run, reporter=quiet())
    package = tmp_path / "package"
    package.mkdir()
    monkeypatch.setattr(shipped, "root", lambda: package)
    export_agent(run, 100, package / "pretrained", {"command": "test", "figures": {}})
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return package / "pretrained"


def test_the_export_keeps_what_acting_and_fine_tuning_need_and_no_buffer(packaged: Path) -> None:
    checkpoint = packaged / "checkpoints" / "step_000000100"
    assert sorted(p.name for p in checkpoint.iterdir()) == ["meta.json", "model.zip", "residual_aligner.json"]
    meta = json.loads((checkpoint / "meta.json").read_text())
    assert set(meta["files"]) == {"model.zip", "residual_aligner.json"} and meta["replay_buffer"] is False
    assert shipped.record(packaged)["command"] == "test"
    assert (packaged / "config.toml").is_file() and not (packaged / "steps.sqlite").exists()


def test_the_name_means_the_shipped_agent_unless_a_folder_has_it(packaged: Path) -> None:
    assert RunRef.parse("pretrained").path == packaged
    assert RunRef.parse("pretrained:100") == RunRef(packaged, 100)
    agent = load_agent("pretrained")
    assert isinstance(agent, ResidualPolicy) and agent.step == 100
    assert isinstance(load_policy("pretrained", make_cfg()), ResidualPolicy)
    Path("pretrained").mkdir()  # a folder of that name where the command runs wins
    assert RunRef.parse("pretrained").path == Path("pretrained")


def test_evaluating_the_shipped_agent_writes_under_runs_not_into_the_package(packaged: Path) -> None:
    before = sorted(p.relative_to(packaged) for p in packaged.rglob("*"))
    report = evaluate_run(packaged, "until-goal", tries=3)
    assert report.files and all(
        Path("runs/evaluations-pretrained").resolve() in f.resolve().parents for f in report.files
    )
    assert sorted(p.relative_to(packaged) for p in packaged.rglob("*")) == before


def test_a_fine_tune_starts_from_the_shipped_agent_but_not_from_its_buffer(packaged: Path) -> None:
    cfg = make_cfg(*RESIDUAL, "train.total_steps=50", "seed=3")
    result = train(cfg, Path("tuned"), init_from="pretrained", reporter=quiet())
    assert result.steps == 50
    with pytest.raises(CheckpointError, match="holds no replay buffer"):
        train(cfg, Path("tuned-2"), init_from="pretrained", init_replay=True, reporter=quiet())
