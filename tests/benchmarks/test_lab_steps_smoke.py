"""The benchmarks of learning on the table run in their smoke modes (seconds), and write what they promise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_lab_steps_benchmark_runs_in_its_smoke_mode(tmp_path: Path) -> None:
    out = tmp_path / "lab_steps.json"
    command = [
        sys.executable,
        str(ROOT / "benchmarks" / "lab_steps.py"),
        "--smoke",
        "--tables",
        "g",
        "--contenders",
        "residual",
        "--defer",
        "agree",
        "off",
        "--root",
        str(tmp_path / "runs"),
        "--out",
        str(out),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "first-episode success at P_goal 0.9 by table steps" in done.stdout
    data = json.loads(out.read_text())
    (result,) = data["results"]
    assert result["table"] == "g" and result["contender"] == "residual"
    assert [h["step"] for h in result["history"]] == [20, 40]  # the whole curve, to the budget
    deployed = result["deployed"]
    assert 0.0 <= deployed["first_episode_success"] <= 1.0
    assert set(deployed["by_rule"]) == {"agree", "off"} and deployed["by_rule"]["off"]["deferred"] == 0
    assert deployed["first_episode_success"] == deployed["by_rule"]["agree"]["first_episode_success"]
    assert set(data["aligners"]["g"]) == {"quadratic", "separable"}
    assert "  agree" in done.stdout and "deferred" in done.stdout


def test_the_first_episode_benchmark_loads_every_contender_afresh_in_its_smoke_mode(tmp_path: Path) -> None:
    out = tmp_path / "first_episode.json"
    command = [sys.executable, str(ROOT / "benchmarks" / "first_episode.py"), "--smoke", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(out.read_text())["results"]["a"]
    # The shipped agent as the commands load it, with its saved aligner forced on, with its curvature only; the
    # aligners afresh at each start, and each through 3 starts in a row.
    fresh = {"agent", "agent, saved aligner", "agent, saved H", "quadratic", "separable"}
    in_a_row = {"quadratic, 3 in a row", "separable, 3 in a row"}
    assert set(figures) == fresh | in_a_row
    assert all(figures[name]["starts"] == 2 for name in fresh) and all(figures[n]["starts"] == 3 for n in in_a_row)
    assert all(0.0 <= f["first_episode_success"] <= 1.0 and f["dithers"] >= 0 for f in figures.values())
    assert all(f["steps_p90"] >= f["steps_median"] for f in figures.values() if f["first_episode_success"] > 0)
