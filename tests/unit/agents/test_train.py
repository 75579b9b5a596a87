from __future__ import annotations

import errno
import json
from pathlib import Path

import numpy as np
import pytest

import fibercouple.agents.checkpoint as checkpoint_module
from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.checkpoint import CheckpointError, list_checkpoints
from fibercouple.agents.model_loading import load_model
from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import train
from fibercouple.errors import ConfigError, RunAbortedError
from fibercouple.store.run_dir import RunDir, RunDirError
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

ALGO_SETTINGS = {
    "sac": [],
    "tqc": [],
    "crossq": [],
    "td3": [],
    "ddpg": [],
    "ppo": ["agent.hyperparameters={n_steps=64, batch_size=32}"],
    "a2c": ["agent.hyperparameters={}"],
}


class StopAt(Reporter):
    """A reporter that asks the run to stop at a given step, as Ctrl-C would."""

    def __init__(self, step: int, stop: StopRequest) -> None:
        super().__init__(1, stream=__import__("io").StringIO(), live=False)
        self.at, self.stop = step, stop

    def update(self, step: int, *args: object) -> None:
        if step == self.at:
            self.stop.request("SIGINT")


@pytest.mark.parametrize("algo", list(ALGO_SETTINGS))
def test_each_algorithm_trains_and_saves(algo: str, tmp_path: Path) -> None:
    steps = 128 if algo == "ppo" else 150
    cfg = make_cfg(*TINY, *ALGO_SETTINGS[algo], f"agent.algo={algo}", f"train.total_steps={steps}")
    result = train(cfg, tmp_path / "run", reporter=quiet())
    assert result.steps == steps and not result.interrupted
    run = RunDir.open(tmp_path / "run")
    model, step = load_model(run)
    assert step == steps and model.num_timesteps == steps
    action, _ = model.predict(np.zeros(model.observation_space.shape, dtype=np.float32), deterministic=True)
    assert action.shape == (4,)
    manifest = run.manifest()
    assert manifest["seed"] == 0 and manifest["versions"]["stable-baselines3"]
    assert json.loads(run.hyperparameters_path.read_text())["gamma"] == 0.99
    assert run.config() == cfg
    log = StepLog(run.steplog_path)
    assert log.query("SELECT COUNT(*), MIN(step), MAX(step) FROM steps")[0] == (steps, 1, steps)
    assert log.query("SELECT COUNT(*) FROM episodes")[0][0] > 0
    log.close()
    assert any(run.tensorboard_dir.iterdir())


def _buffer(run: Path, step: int) -> dict[str, np.ndarray]:
    with np.load(run / "checkpoints" / f"step_{step:09d}" / "replay_buffer.npz") as data:
        return {k: data[k] for k in data.files}


def test_resume_after_an_interrupt_continues_exactly(tmp_path: Path) -> None:
    overrides = [
        *TINY,
        "agent.algo=sac",
        "train.total_steps=300",
        "testbed.noise_factor=1",
        "env.p_goal=0.9",
        "goal.schedule=step",
        "goal.start=0.8",
        "goal.raises=2",
        "goal.duration_steps=240",
    ]
    cfg = make_cfg(*overrides)
    train(cfg, tmp_path / "a", reporter=quiet())

    stop = StopRequest()
    first = train(cfg, tmp_path / "b", stop=stop, reporter=StopAt(170, stop))
    assert first.interrupted and first.steps == 170
    assert first.checkpoint is not None and first.checkpoint.step == 170
    second = train(RunDir.open(tmp_path / "b").config(), tmp_path / "b", resume=True, reporter=quiet())
    assert second.steps == 300 and not second.interrupted

    a, b = _buffer(tmp_path / "a", 300), _buffer(tmp_path / "b", 300)
    assert int(a["pos"]) == int(b["pos"]) == 300
    for name in a:
        assert np.array_equal(a[name], b[name]), name
    logs = [StepLog(tmp_path / r / "steps.sqlite") for r in ("a", "b")]
    rows = [log.query("SELECT step, goal, power, reward FROM steps ORDER BY step") for log in logs]
    assert rows[0] == rows[1] and len(rows[0]) == 300
    goals = sorted({g for _, g, _, _ in rows[0]})
    assert goals[0] == pytest.approx(0.8) and goals[-1] == pytest.approx(0.9)  # the curriculum reached the env
    episodes = [log.query("SELECT episode, start_step, end_step, goal, outcome FROM episodes") for log in logs]
    assert episodes[0] == episodes[1]


def test_a_full_disk_while_writing_a_checkpoint_keeps_the_folder_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=300")
    calls = {"n": 0}
    original = checkpoint_module.save_replay_buffer

    def crash_on_second(buffer, path):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 2:
            path.write_bytes(b"half a file")
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        original(buffer, path)

    monkeypatch.setattr(checkpoint_module, "save_replay_buffer", crash_on_second)
    with pytest.raises(RunAbortedError) as err:
        train(cfg, tmp_path / "run", reporter=quiet())
    monkeypatch.undo()
    assert str(err.value).startswith("the disk is full (")
    assert "at step 200" in str(err.value) and "its last checkpoint is step 100" in str(err.value)
    assert f"continue with: fibercouple train --resume {tmp_path / 'run'}" in str(err.value)
    complete = list_checkpoints(tmp_path / "run" / "checkpoints")
    assert [c.step for c in complete] == [100]
    assert not any(p.name.startswith(".tmp-") for p in (tmp_path / "run" / "checkpoints").iterdir())  # as it was
    stale = tmp_path / "run" / "checkpoints" / ".tmp-step_000000300-1"  # what a process killed while writing leaves
    stale.mkdir()
    result = train(cfg, tmp_path / "run", resume=True, reporter=quiet())
    assert result.steps == 300
    assert not any(p.name.startswith(".tmp-") for p in (tmp_path / "run" / "checkpoints").iterdir())
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    assert log.query("SELECT COUNT(*), MAX(step) FROM steps")[0] == (300, 300)


def test_keeps_the_last_k_checkpoints(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=400", "train.keep_checkpoints=2")
    train(cfg, tmp_path / "run", reporter=quiet())
    assert [c.step for c in list_checkpoints(tmp_path / "run" / "checkpoints")] == [300, 400]


def test_the_replay_buffer_is_cleared_when_the_goal_rises(tmp_path: Path) -> None:
    cfg = make_cfg(
        *TINY,
        "agent.algo=sac",
        "train.total_steps=260",
        "env.p_goal=0.9",
        "goal.schedule=step",
        "goal.start=0.8",
        "goal.raises=1",
        "goal.duration_steps=300",
        "train.replay_on_goal_change=clear",
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    events = log.query("SELECT step, message FROM events WHERE kind = 'goal_change'")
    assert len(events) == 1 and "replay buffer cleared" in events[0][1]
    assert log.query("SELECT COUNT(*) FROM events WHERE kind LIKE 'goal%'")[0][0] == 1  # one change, one event
    assert int(_buffer(tmp_path / "run", 260)["pos"]) < 260 - 150 + 30


def test_evaluation_during_training_uses_its_own_env(tmp_path: Path) -> None:
    cfg = make_cfg(
        *TINY, "agent.algo=sac", "train.total_steps=200", "train.eval_every_steps=100", "train.eval_episodes=3"
    )
    train(cfg, tmp_path / "run", reporter=quiet())
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    evaluations = log.query("SELECT step, episodes, p_goal, p_fail FROM evaluations")
    assert [e[:2] for e in evaluations] == [(100, 3), (200, 3)]  # the final model is always evaluated
    # Evaluation steps are not training steps.
    assert log.query("SELECT COUNT(*) FROM steps")[0][0] == 200


def test_init_from_another_run(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=150")
    train(cfg, tmp_path / "pre", reporter=quiet())
    source, _ = load_model(RunDir.open(tmp_path / "pre"))
    fine = make_cfg(
        *TINY,
        "agent.algo=sac",
        "train.total_steps=100",
        "testbed.noise_factor=1",
        "agent.hyperparameters={buffer_size=2000, learning_starts=1000}",
    )
    train(fine, tmp_path / "fine", init_from=f"{tmp_path / 'pre'}:150", init_replay=True, reporter=quiet())
    tuned, _ = load_model(RunDir.open(tmp_path / "fine"))
    # learning_starts=1000: no gradient step yet, so the weights are still the source's
    for key, value in source.policy.state_dict().items():
        assert np.array_equal(value.numpy(), tuned.policy.state_dict()[key].numpy()), key
    assert int(_buffer(tmp_path / "fine", 100)["pos"]) == 250


def test_a_fine_tune_starts_where_its_source_ended(tmp_path: Path) -> None:
    settings = [*TINY, "agent.algo=sac", "train.eval_every_steps=200", "train.eval_episodes=10"]
    train(make_cfg(*settings, "train.total_steps=200"), tmp_path / "pre", reporter=quiet())
    # One step, before learning_starts: nothing is learned, so the fine-tune is its source as loaded.
    train(
        make_cfg(*settings, "train.total_steps=1"), tmp_path / "fine", init_from=str(tmp_path / "pre"), reporter=quiet()
    )
    source, _ = load_model(RunDir.open(tmp_path / "pre"))
    tuned, _ = load_model(RunDir.open(tmp_path / "fine"))
    # The learned entropy coefficient lives outside get_parameters(); it once restarted at 1.0 (log 0).
    assert source.log_ent_coef.item() != 0.0
    assert tuned.log_ent_coef.item() == source.log_ent_coef.item()
    assert tuned._n_updates == source._n_updates > 0
    for name in ("ent_coef_optimizer", "critic.optimizer", "actor.optimizer"):
        a, b = (m.get_parameters()[name]["state"] for m in (source, tuned))
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key]["exp_avg"].numpy(), b[key]["exp_avg"].numpy()), (name, key)
    for key, value in source.critic_target.state_dict().items():
        assert np.array_equal(value.numpy(), tuned.critic_target.state_dict()[key].numpy()), key
    # Its first evaluation (on the same seeded evaluation env) is the source's last one.
    rows = [
        StepLog(tmp_path / run / "steps.sqlite").query(
            "SELECT p_goal, p_fail, mean_final_power, mean_return FROM evaluations ORDER BY step"
        )
        for run in ("pre", "fine")
    ]
    assert rows[1][0] == rows[0][-1]


def test_bad_inputs_get_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match="does not exist"):
        train(make_cfg(*TINY), tmp_path / "missing", resume=True, reporter=quiet())
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=120")
    train(cfg, tmp_path / "run", reporter=quiet())
    with pytest.raises(RunDirError, match="already holds a run"):
        train(cfg, tmp_path / "run", reporter=quiet())
    other = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=120", "env.history_length=6")
    with pytest.raises(
        CheckpointError, match=r"that run had env\.history_length=4, this one 6; its weights read other"
    ):
        train(other, tmp_path / "other", init_from=str(tmp_path / "run"), reporter=quiet())
    with pytest.raises(CheckpointError, match="trained sac, this one tqc"):
        train(make_cfg(*TINY, "agent.algo=tqc"), tmp_path / "tqc", init_from=str(tmp_path / "run"), reporter=quiet())
    with pytest.raises(CheckpointError, match="no checkpoint at step 7"):
        load_model(RunDir.open(tmp_path / "run"), step=7)
    with pytest.raises(ConfigError, match="not accepted by sac"):
        train(
            make_cfg(*TINY, "agent.algo=sac", "agent.hyperparameters={learnig_rate=1}"),
            tmp_path / "x",
            reporter=quiet(),
        )
    assert not (tmp_path / "x").exists()  # refused before the run folder was made


def test_on_a_drifting_table_a_resumed_run_follows_on_from_the_same_neutral(tmp_path: Path) -> None:
    import pickle

    overrides = [
        *TINY,
        "agent.algo=sac",
        "train.total_steps=300",
        "env.p_goal=0.5",
        "reset.neutral_every_episodes=2",
        "testbed.step_loss_fraction=0.05",
        "testbed.drift_steps_per_s=[20, -10, 10, 0]",
        "testbed.drift_random_walk_steps=[20, 20, 20, 20]",
    ]
    cfg = make_cfg(*overrides)
    assert cfg.neutral_mode() == "follow"
    train(cfg, tmp_path / "a", reporter=quiet())
    stop = StopRequest()
    train(cfg, tmp_path / "b", stop=stop, reporter=StopAt(170, stop))
    with (tmp_path / "b" / "checkpoints" / "step_000000170" / "state.pkl").open("rb") as fh:
        resetter = pickle.load(fh)["train_env"]["env"]["resetter"]
    assert resetter["goal_positions_steps"], "the agent reached the goal before step 170: neutral has moved"
    train(RunDir.open(tmp_path / "b").config(), tmp_path / "b", resume=True, reporter=quiet())
    logs = [StepLog(tmp_path / r / "steps.sqlite") for r in ("a", "b")]
    rows = [log.query("SELECT step, power, positions_steps FROM steps ORDER BY step") for log in logs]
    assert rows[0] == rows[1] and len(rows[0]) == 300
    phases = [log.query("SELECT reset_phases FROM episodes ORDER BY episode") for log in logs]
    assert phases[0] == phases[1] and any("neutral" in p for (p,) in phases[0][1:])


def test_an_on_policy_run_says_it_trains_whole_rollouts(tmp_path: Path) -> None:
    from fibercouple.agents.train import on_policy_total_steps

    cfg = make_cfg("agent.net_arch=[16]", "train.eval_every_steps=0", "agent.algo=a2c", "train.total_steps=12")
    total, sentence = on_policy_total_steps(cfg)
    assert total == 15 and "train.total_steps=12 becomes 15: a2c collects n_steps = 5" in str(sentence)
    assert on_policy_total_steps(make_cfg("agent.algo=sac", "train.total_steps=12")) == (12, None)
    result = train(cfg, tmp_path / "run", reporter=quiet())
    assert result.steps == 15
    assert RunDir.open(tmp_path / "run").config().train.total_steps == 15  # the folder says what it trained
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    notes = [m for (m,) in log.query("SELECT message FROM events WHERE kind = 'note'")]
    log.close()
    assert any("becomes 15" in note for note in notes)


def test_a_device_that_is_not_there_is_refused(tmp_path: Path) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ConfigError, match=r"agent\.device='cuda:1': torch finds no CUDA device"):
        train(make_cfg(*TINY, "agent.device='cuda:1'"), tmp_path / "run", reporter=quiet())
    assert not (tmp_path / "run").exists()


def test_a_full_disk_under_the_step_log_ends_in_a_sentence_and_the_run_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sqlite3

    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=200")
    original = StepLog.log_episode

    def full_after_150(self: StepLog, **row: object) -> None:
        if int(row["end_step"]) > 150:  # type: ignore[call-overload]
            raise sqlite3.OperationalError("database or disk is full")
        original(self, **row)  # type: ignore[arg-type]

    monkeypatch.setattr(StepLog, "log_episode", full_after_150)
    with pytest.raises(RunAbortedError, match=r"^the step log could not be written \(database or disk is full\)"):
        train(cfg, tmp_path / "run", reporter=quiet())
    monkeypatch.undo()
    assert [c.step for c in list_checkpoints(tmp_path / "run" / "checkpoints")] == [100]
    assert train(cfg, tmp_path / "run", resume=True, reporter=quiet()).steps == 200
