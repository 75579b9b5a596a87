"""One grammar for what a run starts from and for the policy a command runs: RUN[:STEP], NAME:EPISODES, a name."""

from __future__ import annotations

from pathlib import Path

import pytest

from fibercouple.agents.policies import ModelPolicy
from fibercouple.agents.sources import RunRef, load_policy, parse_source
from fibercouple.agents.start import StartFrom
from fibercouple.agents.train import train
from fibercouple.aligners import QuadraticAligner
from fibercouple.episodes import Policy
from fibercouple.errors import ConfigError, RunDirError
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet


@pytest.mark.parametrize(
    ("text", "path", "step"),
    [
        ("runs/a", "runs/a", None),
        ("runs/a:300", "runs/a", 300),
        ("C:/runs/a", "C:/runs/a", None),
        ("x:y:12", "x:y", 12),
    ],
)
def test_a_run_reference_is_a_folder_and_perhaps_a_step(text: str, path: str, step: int | None) -> None:
    ref = RunRef.parse(text)
    assert ref == RunRef(Path(path), step)
    assert RunRef.parse(str(ref)) == ref  # it reads back what it writes


def test_a_source_is_an_aligner_or_a_run(tmp_path: Path) -> None:
    source = parse_source("separable:4", "train.demos")
    assert (source.aligner, source.episodes, source.run) == ("separable", 4, None)
    with pytest.raises(ConfigError, match=r"train\.demos 'separable:0': expected at least one episode"):
        parse_source("separable:0", "train.demos")
    with pytest.raises(ConfigError, match=r"train\.demos 'runs/x': expected NAME:EPISODES .* or a run folder"):
        parse_source("runs/x", "train.demos")


def test_a_policy_is_loaded_by_an_aligners_name_or_a_run(tmp_path: Path) -> None:
    cfg = make_cfg()
    aligner = load_policy("quadratic", cfg)
    assert isinstance(aligner, QuadraticAligner) and isinstance(aligner, Policy)
    assert (aligner.kind, aligner.name, aligner.observation_shape) == ("aligner", "quadratic", None)
    train(make_cfg(*TINY, "agent.algo=sac", "train.total_steps=100"), tmp_path / "run", reporter=quiet())
    agent = load_policy(f"{tmp_path / 'run'}:100", cfg)
    assert isinstance(agent, ModelPolicy) and agent.kind == "agent" and agent.name == "run@100"
    assert agent.observation_shape == (33,)
    with pytest.raises(ConfigError, match="'magic' is neither an aligner"):
        load_policy("magic", cfg)
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunDirError, match="empty"):
        load_policy(str(tmp_path / "empty"), cfg)


def test_a_new_runs_start_is_checked_before_anything_is_made(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY)
    with pytest.raises(ConfigError, match="--init-replay takes the replay buffer of --init-from's run"):
        StartFrom.of(cfg, None, init_replay=True)
    with pytest.raises(ConfigError, match=r"train\.prior 'magic:2': 'magic' is not an aligner"):
        StartFrom.of(make_cfg(*TINY, "train.prior=['magic:2']"))
    with pytest.raises(ConfigError, match="--init-replay"):
        train(cfg, tmp_path / "run", init_replay=True, reporter=quiet())
    assert not (tmp_path / "run").exists()


def test_demonstrations_from_a_run_stop_at_its_step(tmp_path: Path) -> None:
    import numpy as np

    settings = [*TINY, "agent.algo=sac", "agent.hyperparameters={buffer_size=2000, learning_starts=1000}"]
    train(make_cfg(*settings, "train.total_steps=150"), tmp_path / "source", reporter=quiet())
    runs = {}
    for name, demos in (("all", f"{tmp_path / 'source'}"), ("early", f"{tmp_path / 'source'}:60")):
        cfg = make_cfg(*settings, "train.total_steps=10", f"train.demos='{demos}'")
        train(cfg, tmp_path / name, reporter=quiet())
        with np.load(tmp_path / name / "checkpoints" / "step_000000010" / "replay_buffer.npz") as data:
            runs[name] = int(data["pos"]) - 10
    assert 0 < runs["early"] <= 60 < runs["all"]
