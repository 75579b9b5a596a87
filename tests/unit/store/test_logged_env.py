"""``align --out`` and ``rollout --out``: the same step log as training, for commands that only run episodes."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.config import load_config
from fibercouple.store.steplog import StepLog


def test_align_and_rollout_log_every_step_and_episode_as_training_does(tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["align", "--aligner", "quadratic", "--goal", "0.85", "--from-reset", "--out", str(tmp_path / "a")]
    aligned = runner.invoke(app, args)
    assert aligned.exit_code == 0, aligned.output
    log = StepLog(tmp_path / "a" / "steps.sqlite")
    try:
        moves = log.query("SELECT step, episode, t, power, action_steps, source FROM steps ORDER BY step")
        episodes = log.query("SELECT episode, steps, outcome, end_power, source FROM episodes ORDER BY episode")
    finally:
        log.close()
    assert f"after {len(moves)} moves" in aligned.output
    assert [m[0] for m in moves] == list(range(1, len(moves) + 1)) and {m[5] for m in moves} == {"align:quadratic"}
    assert episodes[-1][2] == "goal" and episodes[-1][3] >= 0.85 and sum(e[1] for e in episodes) == len(moves)
    assert len(json.loads(moves[0][4])) == 4
    assert load_config(tmp_path / "a" / "config.toml").env.p_goal == 0.85

    rolled = runner.invoke(app, ["rollout", "--episodes", "3", "--policy", "random", "--out", str(tmp_path / "r")])
    assert rolled.exit_code == 0, rolled.output
    log = StepLog(tmp_path / "r" / "steps.sqlite")
    try:
        assert log.query("SELECT COUNT(*), MIN(source) FROM episodes")[0] == (3, "rollout:random")
        steps = log.query("SELECT COUNT(*) FROM steps")[0][0]
        assert steps == log.query("SELECT SUM(steps) FROM episodes")[0][0] > 0
    finally:
        log.close()


def test_a_folder_is_locked_while_its_command_runs(tmp_path: Path) -> None:
    import pytest

    from fibercouple.env import make_env
    from fibercouple.errors import InUseError
    from fibercouple.store.logged_env import StepLogEnv

    cfg = load_config(None, [])
    env = StepLogEnv(make_env(cfg), tmp_path / "a", cfg, "align:hill", lambda goal: 1.0)
    assert (tmp_path / "a" / ".lock").read_text().startswith("PID ")
    with pytest.raises(InUseError, match=r"the folder .* is in use"):
        StepLogEnv(make_env(cfg), tmp_path / "a", cfg, "align:hill", lambda goal: 1.0)
    env.close()
    assert (tmp_path / "a" / ".lock").read_text() == ""  # released: the page shows the folder as finished
