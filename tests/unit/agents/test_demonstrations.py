"""Demonstrations: an aligner's episodes land in the replay buffer first, are logged as table steps with their
source, survive a resume exactly and are kept when a goal change clears the buffer."""

from __future__ import annotations

import io
import itertools
from pathlib import Path

import numpy as np
import pytest

from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.checkpoint import list_checkpoints
from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import train
from fibercouple.bench.protocol import MoveResult
from fibercouple.bench.virtual import VirtualBench
from fibercouple.errors import ConfigError, DeviceError, RunAbortedError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet
from tests.unit.agents.test_train import StopAt

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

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


# -- a start stopped or failed half way -----------------------------------------------------------------------------
class StopAtLine(Reporter):
    """A progress display that asks for a stop (as Ctrl-C would) when a line starting with ``prefix`` is shown."""

    def __init__(self, prefix: str, stop: StopRequest) -> None:
        super().__init__(1, stream=io.StringIO(), live=False)
        self.prefix, self.stop = prefix, stop

    def line(self, message: str) -> None:
        if message.startswith(self.prefix):
            self.stop.request("SIGINT")


def _episodes(run: Path) -> list[tuple[int, int, int, str | None]]:
    log = StepLog(run / "steps.sqlite")
    try:
        return log.query("SELECT episode, start_step, end_step, source FROM episodes ORDER BY start_step")  # type: ignore[return-value]
    finally:
        log.close()


def _complete_demos(run: Path) -> list[tuple[int, int, int, str | None]]:
    episodes = _episodes(run)
    steps = [end - start + 1 for _, start, end, _ in episodes]
    assert [e[0] for e in episodes] == list(range(len(episodes)))  # numbered once each, demonstrations first
    assert episodes[0][1] == 1 and all(b[1] == a[2] + 1 for a, b in itertools.pairwise(episodes))
    assert sum(steps) <= 150
    return episodes


def test_a_stop_during_the_demonstrations_checkpoints_and_the_resume_runs_the_rest(tmp_path: Path) -> None:
    cfg = make_cfg(*SETTINGS, "train.total_steps=150", "train.demos='separable:5'")
    stop = StopRequest()
    first = train(cfg, tmp_path / "run", stop=stop, reporter=StopAtLine("demonstration 2/5", stop))
    assert first.interrupted and first.stopped_by == "SIGINT"
    demos = [e for e in _episodes(tmp_path / "run") if e[3] == "demo:separable"]
    assert len(demos) == 2 and first.checkpoint is not None and first.checkpoint.step == demos[-1][2]
    assert len(_buffer(tmp_path / "run", first.checkpoint.step)["rewards"]) == demos[-1][2]

    result = train(RunDir.open(tmp_path / "run").config(), tmp_path / "run", resume=True, reporter=quiet())
    assert result.steps == 150 and not result.interrupted
    episodes = _complete_demos(tmp_path / "run")
    sources = [e[3] for e in episodes]
    assert sources[:5] == ["demo:separable"] * 5  # the other three, then the agent's
    assert "demo:separable" not in sources[5:]
    assert _buffer(tmp_path / "run", 150)["rewards"].shape[0] == 150


def test_a_device_fault_during_a_prior_episode_leaves_a_checkpoint_of_the_episodes_before_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = make_cfg(
        *SETTINGS,
        "train.total_steps=150",
        "train.demos='separable:2'",
        "train.prior=['hill:3']",
        "train.prior_size=500",
    )
    moves = {"n": 0}
    original = VirtualBench.move

    def unplug_later(self: VirtualBench, steps: np.ndarray) -> MoveResult:
        if "prior:hill" in str(_sources(tmp_path / "run")) and moves["n"] == 0:
            moves["n"] += 1  # the first move of the second prior episode fails half way
        elif moves["n"]:
            moves["n"] += 1
            if moves["n"] == 3:
                raise DeviceError("actuator m1x", "stopped answering")
        return original(self, steps)

    monkeypatch.setattr(VirtualBench, "move", unplug_later)
    with pytest.raises(RunAbortedError, match="checkpoint at step") as err:
        train(cfg, tmp_path / "run", reporter=quiet())
    monkeypatch.undo()
    assert f"fibercouple train --resume {tmp_path / 'run'}" in str(err.value)
    done = _episodes(tmp_path / "run")
    last = list_checkpoints(tmp_path / "run" / "checkpoints")[-1]
    assert last.step == done[-1][2]  # the end of the last whole episode: the one cut short is not in it
    with np.load(last.path / "prior_buffer.npz") as data:
        assert len(data["rewards"]) == sum(e[2] - e[1] + 1 for e in done if e[3] == "prior:hill")
    assert len(_buffer(tmp_path / "run", last.step)["rewards"]) == sum(
        e[2] - e[1] + 1 for e in done if e[3] == "demo:separable"
    )

    result = train(RunDir.open(tmp_path / "run").config(), tmp_path / "run", resume=True, reporter=quiet())
    assert result.steps == 150
    episodes = _complete_demos(tmp_path / "run")
    assert [e[3] for e in episodes[:5]] == ["demo:separable"] * 2 + ["prior:hill"] * 3
    assert "prior:hill" not in [e[3] for e in episodes[5:]]


def _sources(run: Path) -> list[str | None]:
    if not (run / "steps.sqlite").is_file():
        return []
    return [e[3] for e in _episodes(run)]
