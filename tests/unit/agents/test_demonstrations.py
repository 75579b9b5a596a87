"""Demonstrations: an aligner's episodes land in the replay buffer first, are logged as table steps with their
source, survive a resume exactly and are kept when a goal change clears the buffer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.train import train
from fibercouple.errors import ConfigError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet
from tests.unit.agents.test_train import StopAt

SETTINGS = [*TINY, "agent.algo=sac", "env.p_goal=0.88"]
DEMOS = "train.demos='separable:3'"


def _buffer(run: Path, step: int) -> dict[str, np.ndarray]:
    with np.load(run / "checkpoints" / f"step_{step:09d}" / "replay_buffer.npz") as data:
        return {k: data[k] for k in data.files}


def test_demonstrations_come_first_and_count_as_table_steps(tmp_path: Path) -> None:
    cfg = make_cfg(*SETTINGS, "train.total_steps=150", DEMOS)
    result = train(cfg, tmp_path / "run", reporter=quiet())
    assert result.steps == 150
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    demo_steps = log.query("SELECT COUNT(*), MIN(step), MAX(step) FROM steps WHERE source = 'demo:separable'")[0]
    n = demo_steps[0]
    assert 3 <= n <= 90 and demo_steps[1:] == (1, n)
    assert log.query("SELECT COUNT(*) FROM steps")[0][0] == 150  # demonstrations + the agent's own = the total
    assert log.query("SELECT COUNT(*) FROM episodes WHERE source = 'demo:separable'")[0][0] == 3
    agent_episodes = log.query("SELECT MIN(episode) FROM episodes WHERE source IS NULL")[0][0]
    assert agent_episodes == 3  # the agent's episodes are numbered after the demonstrations
    rewards = log.query("SELECT reward FROM steps WHERE source = 'demo:separable' ORDER BY step")
    log.close()
    buffer = _buffer(tmp_path / "run", 150)
    assert int(buffer["pos"]) == 150
    assert np.allclose(buffer["rewards"][:n, 0], [r for (r,) in rewards])  # the env's own rewards, in order


def test_a_run_with_demonstrations_resumes_exactly(tmp_path: Path) -> None:
    cfg = make_cfg(*SETTINGS, "train.total_steps=200", DEMOS)
    train(cfg, tmp_path / "a", reporter=quiet())
    stop = StopRequest()
    first = train(cfg, tmp_path / "b", stop=stop, reporter=StopAt(130, stop))
    assert first.interrupted
    train(RunDir.open(tmp_path / "b").config(), tmp_path / "b", resume=True, reporter=quiet())
    a, b = _buffer(tmp_path / "a", 200), _buffer(tmp_path / "b", 200)
    for name in a:
        assert np.array_equal(a[name], b[name]), name


def test_a_goal_change_that_clears_the_buffer_keeps_the_demonstrations(tmp_path: Path) -> None:
    cfg = make_cfg(
        *TINY,
        "agent.algo=sac",
        "env.p_goal=0.88",
        "goal.schedule=step",
        "goal.start=0.8",
        "goal.raises=1",
        "goal.duration_steps=160",
        "train.replay_on_goal_change='clear'",
        "train.total_steps=200",
        DEMOS,
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    demo_rewards = [r for (r,) in log.query("SELECT reward FROM steps WHERE source = 'demo:separable' ORDER BY step")]
    (message,) = log.query("SELECT message FROM events WHERE kind = 'goal_change'")[0]
    log.close()
    n = len(demo_rewards)
    assert n > 0 and f"cleared but for its first {n} transitions (demonstrations)" in message
    after = _buffer(tmp_path / "run", 200)
    assert n < int(after["pos"]) < 200  # the agent's transitions before the change are gone
    assert np.allclose(after["rewards"][:n, 0], demo_rewards)  # the demonstrations are still at the head


def test_demonstrations_need_a_replay_buffer(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY, "agent.algo=ppo", "agent.hyperparameters={n_steps=64, batch_size=32}", DEMOS)
    with pytest.raises(ConfigError, match=r"train\.demos='separable:3' needs an off-policy algorithm"):
        train(cfg, tmp_path / "run", reporter=quiet())
    assert not (tmp_path / "run").exists()  # refused before the run folder was made


def test_another_runs_step_log_becomes_demonstrations_with_the_same_observations(tmp_path: Path) -> None:
    source_cfg = make_cfg(
        *SETTINGS, "train.total_steps=100", "agent.hyperparameters={buffer_size=2000, learning_starts=1000}"
    )
    train(source_cfg, tmp_path / "source", reporter=quiet())
    source = _buffer(tmp_path / "source", 100)  # what that run stored, observation by observation
    log = StepLog(tmp_path / "source" / "steps.sqlite")
    complete = log.query("SELECT COALESCE(SUM(steps), 0) FROM episodes")[0][0]
    log.close()
    cfg = make_cfg(
        *SETTINGS,
        "train.total_steps=50",
        "agent.hyperparameters={buffer_size=2000, learning_starts=1000}",
        f"train.demos='{tmp_path / 'source'}'",
    )
    result = train(cfg, tmp_path / "run", reporter=quiet())
    assert result.steps == 50  # another run's transitions are not new table steps
    mine = _buffer(tmp_path / "run", 50)
    assert int(mine["pos"]) == complete + 50
    # The rebuilt observations, actions and rewards are those the source run stored (its complete episodes).
    for name in ("observations", "next_observations", "rewards", "dones"):
        assert np.allclose(mine[name][:complete], source[name][:complete], atol=1e-6), name
    assert np.allclose(mine["actions"][:complete], np.clip(source["actions"][:complete], -1, 1), atol=2e-4)


def test_recorded_demonstrations_must_share_the_observation_layout(tmp_path: Path) -> None:
    train(make_cfg(*SETTINGS, "train.total_steps=60"), tmp_path / "source", reporter=quiet())
    cfg = make_cfg(*SETTINGS, "train.total_steps=60", "env.history_length=2", f"train.demos='{tmp_path / 'source'}'")
    with pytest.raises(ConfigError, match=r"that run had env\.history_length=4, this one 2"):
        train(cfg, tmp_path / "run", reporter=quiet())
