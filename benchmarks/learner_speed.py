"""Gradient updates per second on this CPU, and the updates per step the asynchronous learner fits into a move.

Usage: python benchmarks/learner_speed.py [--seconds 3] [--steps 50] [--velocity 5000]
                                          [--out benchmarks/results/learner_speed.json]

1. Updates per second of each learner configuration at the paper's network sizes and batch 256, with one and with
   two torch threads: SAC, TQC and CrossQ (sb3-contrib's defaults, its 1024-wide critic), and SAC and TQC with
   DroQ critics (``agent.critic_layer_norm``, ``agent.critic_dropout = 0.01``). The replay buffer holds 2000
   transitions of the testbed; each figure is the rate over at least ``--seconds`` of ``model.train``.
2. The asynchronous learner (``train.learner = "async"``, SAC, ``max_updates_per_step`` 20) against the emulated
   table (the real drivers on loopback, the emulator in a process of its own, ``--velocity`` steps/s: a 6000-step
   move takes 1.2 s): the updates per step achieved, and the lab loop's overhead per step — its wall time (learning
   plus waiting) minus the motion (longest move / velocity) — with learning (after ``learning_starts``) and
   without (before it), in the same run. Targets: ≥ 10 updates per 1.3 s step on one core; overhead under 20 ms.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from _emulated import free_ports, lab_section, wait_for_port

CONFIGS = {
    "sac": ["agent.algo='sac'"],
    "sac + DroQ critics": ["agent.algo='sac'", "agent.critic_layer_norm=true", "agent.critic_dropout=0.01"],
    "tqc": ["agent.algo='tqc'"],
    "tqc + DroQ critics": ["agent.algo='tqc'", "agent.critic_layer_norm=true", "agent.critic_dropout=0.01"],
    "crossq": ["agent.algo='crossq'"],
}


def updates_per_second(overrides: list[str], threads: int, seconds: float) -> float:
    from fibercouple.agents.registry import build_kwargs, get_algorithm, policy_for
    from fibercouple.config import load_config
    from fibercouple.env import make_env

    torch.set_num_threads(threads)
    cfg = load_config(None, [*overrides, "agent.device='cpu'"])
    env = make_env(cfg)
    kwargs = build_kwargs(cfg.agent, cfg.n_axes)
    kwargs.update(learning_starts=2000, buffer_size=10_000)
    model = get_algorithm(cfg.agent.algo).cls(policy_for(cfg.agent), env, seed=0, device="cpu", verbose=0, **kwargs)
    model.learn(2000)  # fills the buffer (no update before learning_starts)
    model.train(gradient_steps=5, batch_size=model.batch_size)  # warm up
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        model.train(gradient_steps=10, batch_size=model.batch_size)
        done += 10
    return done / (time.perf_counter() - start)


def async_on_the_emulated_table(steps: int, velocity: float, root: Path) -> dict[str, float]:
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import Config, config_from_dict, config_to_dict, save_config
    from fibercouple.store.steplog import StepLog

    torch.set_num_threads(1)
    axes = Config().testbed.axis_names
    ports = free_ports(len(axes) + 2)
    learning_starts = steps // 3
    data = config_to_dict(Config())
    data["agent"] = {"algo": "sac", "device": "cpu", "hyperparameters": {"learning_starts": learning_starts}}
    data["train"] = {
        "total_steps": steps,
        "learner": "async",
        "max_updates_per_step": 20,
        "eval_every_steps": 0,
        "checkpoint_every_steps": 10 * steps,
        "tensorboard": False,
    }
    data["bench"] = {"kind": "lab"}
    data["lab"] = lab_section(list(axes), ports)
    cfg = config_from_dict(data)
    config_path = root / "lab.toml"
    save_config(cfg, config_path)
    emulator = subprocess.Popen(
        [sys.executable, "-m", "fibercouple.cli", "lab", "emulate", "--config", str(config_path)]
        + ["--velocity", str(velocity)],
        stdout=subprocess.DEVNULL,
    )
    try:
        wait_for_port(ports[-1])
        train(cfg, root / "run", reporter=Reporter(steps, stream=io.StringIO(), live=False))
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    rows = StepLog(root / "run" / "steps.sqlite").query(
        "SELECT step, updates, learn_s, wait_s, action_steps, t FROM steps ORDER BY step"
    )
    learning, idle = [], []
    for step, updates, learn_s, wait_s, action_json, t in rows:
        if t == 1:
            continue  # the first step of an episode follows a reset, whose moves are not in the step
        motion = float(np.abs(json.loads(action_json)).max()) / velocity
        overhead = learn_s + wait_s - motion
        (learning if step > learning_starts + 1 else idle).append((updates, learn_s, overhead, motion))
    learn = np.array(learning)
    base = np.array(idle)
    return {
        "steps": steps,
        "velocity_steps_per_s": velocity,
        "median_motion_s": float(np.median(learn[:, 3])),
        "median_updates_per_step": float(np.median(learn[:, 0])),
        "min_updates_per_step": float(learn[:, 0].min()),
        "median_learning_s_per_step": float(np.median(learn[:, 1])),
        "median_overhead_ms_learning": 1000 * float(np.median(learn[:, 2])),
        "median_overhead_ms_not_learning": 1000 * float(np.median(base[:, 2])),
        "steps_measured": len(learn),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--velocity", type=float, default=5000.0)
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/learner_speed.json"))
    args = parser.parse_args()
    speeds = []
    print(f"{'configuration':<22} {'1 thread':>10} {'2 threads':>10}  updates/s")
    for name in args.configs:
        one = updates_per_second(CONFIGS[name], 1, args.seconds)
        two = updates_per_second(CONFIGS[name], 2, args.seconds)
        speeds.append({"configuration": name, "threads_1": one, "threads_2": two})
        print(f"{name:<22} {one:>10.1f} {two:>10.1f}")
    with tempfile.TemporaryDirectory() as folder:
        table = async_on_the_emulated_table(args.steps, args.velocity, Path(folder))
    print("\nasynchronous learner, SAC, on the emulated table:")
    for key, value in table.items():
        print(f"  {key:>32}: {value:.4g}" if isinstance(value, float) else f"  {key:>32}: {value}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"updates_per_second": speeds, "async_on_emulated_table": table}, indent=2) + "\n")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
