"""SIGTERM (systemd, Slurm, ``timeout``) stops every command that moves as Ctrl-C does, and it exits with 143."""

from __future__ import annotations

import json
import signal
from pathlib import Path

from tests.conftest import Command


def test_sigterm_stops_a_hold_writes_everything_and_exits_143(tmp_path: Path) -> None:
    out = tmp_path / "hold"
    hold = Command(
        "hold", "--aligner", "quadratic", "--config", "examples/testbed-drifting.toml", "--duration", "2400h",
        "--out", str(out),
    )  # fmt: skip
    hold.read_until("re-coupled: P")
    output = hold.interrupt(signum=signal.SIGTERM)
    assert hold.proc.returncode == 143, output
    assert "hold ended (stopped by SIGTERM)" in output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "sigterm"  # the path of Ctrl-C, named as what it was: axes stopped, then files
    assert (out / "hold.sqlite").is_file() and (out / "power.png").is_file()


def test_sigterm_stops_a_rollout_with_its_summary() -> None:
    rollout = Command("rollout", "--episodes", "100000", "--set", "testbed.real_time_factor=0.01")
    rollout.read_until("start P")  # the table's header: the episodes have begun
    output = rollout.interrupt(signum=signal.SIGTERM)
    assert rollout.proc.returncode == 143, output
    assert "stopped by SIGTERM after" in output


def test_sigterm_stops_training_with_a_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    sets = ["agent.net_arch=[16]", "train.eval_every_steps=0", "testbed.real_time_factor=0.01"]
    train = Command("train", "--algo", "sac", "--steps", "100000", "--out", str(run), *[f"--set={s}" for s in sets])
    train.read_until("Ctrl-C stops safely")
    output = train.interrupt(signum=signal.SIGTERM)
    assert train.proc.returncode == 143, output
    assert "stopped (SIGTERM)" in output and f"fibercouple train --resume {run}" in output


def test_sigterm_ends_serve_as_the_normal_stop_it_is(tmp_path: Path) -> None:
    (tmp_path / "runs").mkdir()
    serve = Command("serve", str(tmp_path / "runs"), "--port", "0")
    serve.read_until("read-only on http://")
    output = serve.interrupt(signum=signal.SIGTERM)
    assert serve.proc.returncode == 0, output
    assert "serve stopped by SIGTERM" in output and "error" not in output
