"""Training as a separate process, stopped by Ctrl-C (SIGINT) or killed outright, then resumed."""

from __future__ import annotations

import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fibercouple.agents.checkpoint import list_checkpoints, read_checkpoint
from fibercouple.agents.model_loading import load_model
from fibercouple.store.run_dir import RunDir
from tests.conftest import default_ctrl_c
from tests.unit.agents.conftest import TINY

pytestmark = pytest.mark.slow


def _start(run: Path, *extra: str) -> subprocess.Popen[str]:
    args = [
        sys.executable,
        "-m",
        "fibercouple.cli",
        "train",
        "--algo",
        "sac",
        "--run-dir",
        str(run),
        "--steps",
        "100000",
    ]
    for setting in [*TINY, *extra]:
        args += ["--set", setting]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, preexec_fn=default_ctrl_c
    )


def _logged_steps(run: Path) -> int:
    try:
        with sqlite3.connect(run / "steps.sqlite", timeout=5) as db:
            return int(db.execute("SELECT COALESCE(MAX(step), 0) FROM steps").fetchone()[0])
    except sqlite3.Error:
        return 0


def _wait_for_steps(run: Path, proc: subprocess.Popen[str], steps: int, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while _logged_steps(run) < steps:
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "training did not progress"
        time.sleep(0.2)


def _resume(run: Path, steps: int) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fibercouple.cli", "train", "--resume", str(run), "--steps", str(steps)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_ctrl_c_checkpoints_and_says_how_to_resume(tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = _start(run, "train.checkpoint_every_steps=1000")
    _wait_for_steps(run, proc, 130)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert f"fibercouple train --resume {run}" in out
    last = list_checkpoints(run / "checkpoints")[-1]
    assert last.step >= 130 and last.step == _logged_steps(run)  # nothing lost: the stop checkpointed
    resumed = _resume(run, last.step + 40)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert _logged_steps(run) == last.step + 40


def test_a_killed_run_loses_at_most_the_steps_since_its_last_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = _start(run, "train.checkpoint_every_steps=20", "train.keep_checkpoints=50")
    _wait_for_steps(run, proc, 220)
    proc.kill()  # SIGKILL: no handler runs, a checkpoint may be half written
    proc.communicate(timeout=30)
    logged = _logged_steps(run)
    checkpoints = list_checkpoints(run / "checkpoints")
    last = checkpoints[-1]
    assert logged - 20 - 1 <= last.step <= logged
    for info in checkpoints:  # every complete checkpoint is readable
        meta, state = read_checkpoint(info)
        assert meta["step"] == info.step == state["step"]
    model, step = load_model(RunDir.open(run))
    assert step == last.step and model.num_timesteps == last.step
    resumed = _resume(run, last.step + 30)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    with sqlite3.connect(run / "steps.sqlite") as db:
        steps = [s for (s,) in db.execute("SELECT step FROM steps ORDER BY step")]
    assert steps == list(range(1, last.step + 31))  # the log describes one consistent history


def test_ctrl_c_during_a_rollout_prints_the_summary_of_the_ended_episodes() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fibercouple.cli", "rollout", "--episodes", "1000000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=default_ctrl_c,
    )
    assert proc.stdout is not None
    lines = [proc.stdout.readline() for _ in range(5)]  # the header, the column names and three episodes
    assert lines[-1].split()[0] == "3", lines
    proc.send_signal(signal.SIGINT)
    out = "".join(lines) + proc.communicate(timeout=60)[0]
    assert proc.returncode == 130, out
    episodes = int(re.search(r"stopped by Ctrl-C after (\d+) complete episodes", out).group(1))
    assert episodes >= 3
    assert f"summary: {episodes} episodes" in out
    assert "Traceback" not in out
