"""The shipped agent is in the wheel, and acts from the installed package on every example testbed."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "src" / "fibercouple" / "agents" / "shipped" / "pretrained"

ACT_EVERYWHERE = """
import sys
from pathlib import Path
import numpy as np
import fibercouple
from fibercouple.agents.sources import load_agent
from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.episodes.loop import run_episodes
package = Path(fibercouple.__file__).resolve()
assert str(package).startswith(sys.argv[1]), package  # the wheel's copy, not the source tree
agent = load_agent("pretrained")
assert str(Path(agent.name)) and agent.step is not None
for example in sorted(Path(sys.argv[2]).glob("testbed-*.toml")):
    cfg = load_config(example)
    env = make_env(cfg)
    misfit = agent.fits(env)
    if misfit is not None:  # a table of other axes (the cavity's six): refused with the shapes, as every command does
        assert cfg.n_axes != 4 and "observes shape" in misfit, misfit
        print(example.name, "does not fit:", misfit)
        continue
    records = run_episodes(env, agent, 1, seed=0)
    assert records[0].steps >= 1
    print(example.name, records[0].outcome, records[0].steps)
print("acted on", len(list(Path(sys.argv[2]).glob("testbed-*.toml"))), "testbeds")
"""


@pytest.mark.slow
def test_the_shipped_agent_loads_from_the_installed_wheel_and_acts_on_every_example(tmp_path: Path) -> None:
    if not (SHIPPED / "config.toml").is_file():
        pytest.fail(f"the shipped agent is missing from {SHIPPED}: run benchmarks/pretrained_agent.py --export")
    wheels = tmp_path / "wheels"
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels)]
    done = subprocess.run([*build, str(ROOT)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = wheels.glob("fibercouple-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.endswith("agents/shipped/pretrained/config.toml") for n in names)
    assert any(n.endswith("/model.zip") and "agents/shipped/pretrained/checkpoints/" in n for n in names)
    assert not any(n.endswith(("replay_buffer.npz", "state.pkl")) for n in names)
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site), "OMP_NUM_THREADS": "1"}
    ran = subprocess.run(
        [sys.executable, "-c", ACT_EVERYWHERE, str(site.resolve()), str(ROOT / "examples")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert "acted on" in ran.stdout
