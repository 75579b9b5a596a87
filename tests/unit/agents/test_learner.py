"""The learners: k synchronous updates per step, and updates while the motors move (real-time testbed)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.progress import Reporter
from fibercouple.agents.registry import check_settings
from fibercouple.agents.train import train
from fibercouple.bench import EmergencyStopError
from fibercouple.bench.protocol import MoveResult
from fibercouple.bench.virtual import VirtualBench
from fibercouple.errors import ConfigError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

#: A move of the testbed takes 2 % of its simulated duration in wall time: 26 ms for a full 6000-step move.
REAL_TIME = ["testbed.real_time_factor=0.02"]


class _Watch(BaseCallback):
    """Records the update counter and a fingerprint of the actor's weights after every step."""

    def __init__(self) -> None:
        super().__init__()
        self.updates: list[int] = []
        self.actor: list[float] = []

    def _on_step(self) -> bool:
        self.updates.append(int(getattr(self.model, "_n_updates", 0)))
        with torch.no_grad():
            self.actor.append(float(sum(p.double().sum() for p in self.model.actor.parameters())))
        return True


def _learn_with(cfg_overrides: list[str], tmp_path: Path, watch: _Watch, monkeypatch: pytest.MonkeyPatch) -> None:
    import stable_baselines3.common.base_class as base_class

    original = base_class.BaseAlgorithm._init_callback

    def with_watch(self, callback, progress_bar=False):  # type: ignore[no-untyped-def]
        from stable_baselines3.common.callbacks import CallbackList

        return original(self, CallbackList([callback, watch]), progress_bar)

    monkeypatch.setattr(base_class.BaseAlgorithm, "_init_callback", with_watch)
    train(make_cfg(*TINY, "agent.algo=sac", *cfg_overrides), tmp_path / "run", reporter=quiet())


@pytest.mark.parametrize("k", [1, 3])
def test_updates_per_step_k_performs_exactly_k_updates_per_env_step(
    k: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    watch = _Watch()
    _learn_with([f"train.updates_per_step={k}", "train.total_steps=130"], tmp_path, watch, monkeypatch)
    # SAC learns after each step past learning_starts (100): k updates after step 101, 102, … (a callback sees a
    # step before the updates that follow it).
    assert np.all(np.diff(watch.updates[100:]) == k)
    assert watch.updates[100] == 0 and watch.updates[-1] == 29 * k


def test_the_asynchronous_learner_updates_while_the_testbed_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fibercouple.bench.virtual import VirtualBench

    watch = _Watch()
    move = VirtualBench.move

    waited_at: set[int] = set()

    def slow_move(self: VirtualBench, steps: np.ndarray) -> object:
        # The agent's move of each step is in flight until the learner has made two updates (or 20 s passed): a step
        # can only end with two or more updates if they ran while the motors moved, however busy the machine is.
        # (The reset moves of the same step do not wait: the learner may have made its maximum by then.)
        model = getattr(watch, "model", None)  # set once learning starts
        in_worker = threading.current_thread() is not threading.main_thread()
        if in_worker and model is not None and model.num_timesteps > 100 and model.num_timesteps not in waited_at:
            waited_at.add(model.num_timesteps)
            first, deadline = int(model._n_updates), time.monotonic() + 20.0
            while int(model._n_updates) < first + 2 and time.monotonic() < deadline:
                time.sleep(0.001)
        return move(self, steps)

    monkeypatch.setattr(VirtualBench, "move", slow_move)
    _learn_with(
        ["train.learner='async'", "train.max_updates_per_step=8", "train.total_steps=160"],
        tmp_path,
        watch,
        monkeypatch,
    )
    per_step = np.diff(watch.updates[100:])
    assert per_step.max() <= 8
    assert per_step[1:].min() >= 2  # updates ran while each move was in flight (step 101 began before learning)
    # The policy that acts changes from step to step once learning has begun.
    assert np.all(np.diff(watch.actor[101:]) != 0)
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    rows = log.query("SELECT updates, learn_s, wait_s FROM steps WHERE step > 101 ORDER BY step")
    assert [r[0] for r in rows] == list(per_step)  # per_step[0] is step 102
    assert all(r[1] > 0 and r[2] >= 0 for r in rows)
    assert log.query("SELECT COUNT(*) FROM steps WHERE step <= 100 AND updates = 0") == [(100,)]


def test_the_asynchronous_learner_resumes_from_a_checkpoint_taken_mid_run(tmp_path: Path) -> None:
    from tests.unit.agents.test_train import StopAt

    cfg = make_cfg(*TINY, "agent.algo=sac", "train.learner='async'", "train.total_steps=200", *REAL_TIME)
    stop = StopRequest()
    first = train(cfg, tmp_path / "run", stop=stop, reporter=StopAt(150, stop))
    assert first.interrupted and first.checkpoint is not None and first.checkpoint.step == 150
    second = train(RunDir.open(tmp_path / "run").config(), tmp_path / "run", resume=True, reporter=quiet())
    assert second.steps == 200 and not second.interrupted
    rows = StepLog(tmp_path / "run" / "steps.sqlite").query("SELECT COUNT(*), MIN(updates) FROM steps WHERE step > 150")
    assert rows == [(50, rows[0][1])] and rows[0][1] >= 1


def test_ctrl_c_during_a_learning_batch_stops_the_motors_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 1.3 s move in real time; the stop comes while the learner runs updates, and the move in flight is cut short.

    What is asserted is the order of events, not a speed (a lab PC may be busy): the move under way when the stop
    came ended with the bench's "stopped during a move", and the run ended long before the learner's batch could.
    """
    cut_short: list[str] = []
    real_move = VirtualBench.move

    def watched_move(self: VirtualBench, steps: np.ndarray) -> MoveResult:
        try:
            return real_move(self, steps)
        except EmergencyStopError as error:
            cut_short.append(str(error))
            raise

    monkeypatch.setattr(VirtualBench, "move", watched_move)
    cfg = make_cfg(
        *TINY,
        "agent.algo=sac",
        "train.learner='async'",
        "train.min_updates_per_step=0",
        "train.max_updates_per_step=100000",
        "train.total_steps=400",
        "agent.hyperparameters={buffer_size=2000, learning_starts=5}",
        "testbed.real_time_factor=1.0",
    )
    stop = StopRequest()
    stopped_at: list[float] = []

    class StopSoon(Reporter):
        def __init__(self) -> None:
            super().__init__(1, stream=__import__("io").StringIO(), live=False)

        def update(self, step: int, *args: object) -> None:
            if step == 7 and not stopped_at:

                def later() -> None:
                    time.sleep(0.5)  # mid-move: the learner is in its updates
                    stopped_at.append(time.monotonic())
                    stop.request("SIGINT")

                threading.Thread(target=later, daemon=True).start()

    start = time.monotonic()
    result = train(cfg, tmp_path / "run", stop=stop, reporter=StopSoon())
    ended = time.monotonic()
    assert result.interrupted
    assert any("stopped during a move" in message for message in cut_short), cut_short
    # 100 000 updates a step would take minutes: ending within seconds means the learner's batch was not awaited.
    assert ended - stopped_at[0] < 15.0
    assert ended - start < 120
    rows = StepLog(tmp_path / "run" / "steps.sqlite").query("SELECT MAX(updates) FROM steps")
    assert rows[0][0] > 10  # updates did run during the moves


def test_bad_learner_settings_are_refused_with_their_keys() -> None:
    with pytest.raises(ConfigError, match=r"train.learner='async' needs an off-policy algorithm"):
        check_settings(make_cfg("train.learner='async'", "agent.algo='ppo'"))
    with pytest.raises(ConfigError, match=r"train.min_updates_per_step=5 exceeds train.max_updates_per_step=2"):
        make_cfg("train.learner='async'", "train.min_updates_per_step=5", "train.max_updates_per_step=2")
    with pytest.raises(ConfigError, match=r"train.updates_per_step=4 and agent.hyperparameters.gradient_steps=2"):
        check_settings(make_cfg("train.updates_per_step=4", "agent.hyperparameters={gradient_steps=2}"))
    with pytest.raises(ConfigError, match=r"train_freq=4: expected 1"):
        check_settings(make_cfg("agent.hyperparameters={train_freq=4}"))
    with pytest.raises(ConfigError, match=r"train.updates_per_step=2 needs an off-policy algorithm"):
        check_settings(make_cfg("train.updates_per_step=2", "agent.algo='a2c'"))
    with pytest.raises(ConfigError, match=r"train.updates_per_step=4 is for train.learner='sync'"):
        make_cfg("train.updates_per_step=4", "train.learner='async'")


def test_the_asynchronous_learner_logs_episodes_as_the_synchronous_one_does(tmp_path: Path) -> None:
    columns = "start_power, goal, normalized_return, reset_moves, reset_s, reset_phases, episode_return, outcome"
    rows = {}
    for learner in ("sync", "async"):
        cfg = make_cfg(*TINY, "agent.algo=sac", f"train.learner='{learner}'", "train.total_steps=150")
        train(cfg, tmp_path / learner, reporter=quiet())
        log = StepLog(tmp_path / learner / "steps.sqlite")
        rows[learner] = log.query(f"SELECT {columns} FROM episodes ORDER BY episode")
        log.close()
    assert rows["async"] and len(rows["async"][0]) == len(columns.split(", "))
    for sync_row, async_row in zip(rows["sync"], rows["async"], strict=False):
        assert [v is None for v in async_row] == [v is None for v in sync_row]  # the same columns are filled
    assert all(r[0] is not None and r[1] == 0.85 and r[2] is not None and r[3] > 0 for r in rows["async"])
