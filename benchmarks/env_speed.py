"""Env steps per second on the virtual testbed with a random policy, resets included.

Usage: python benchmarks/env_speed.py [--steps 20000] [--repeats 5] [--out benchmarks/results/env_speed.json]

Pinned to one core where the OS allows it. Prints the median over repeats per configuration and writes all runs to
a JSON file. Target: ≥ 5000 steps/s, so the env costs nothing next to a gradient update (~30 ms on a laptop CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from fibercouple.config import load_config
from fibercouple.env import make_env

CASES = {
    "noise 0": [],
    "noise 1 (dead zone)": ["testbed.noise_factor=1"],
    "noise 1 (backlash)": ["testbed.noise_factor=1", "testbed.actuator_model=backlash"],
    "beam, TEM00": ["testbed.model='beam'"],
    "beam, TEM00 + 5 % HG10": [
        "testbed.model='beam'",
        "testbed.beam={modes=[{hg=[0,0], weight=[0.9747, 0]}, {hg=[1,0], weight=[0.2236, 0]}]}",
    ],
    "beam, LG01": [
        "testbed.model='beam'",
        "testbed.beam={modes=[{lg=[0,1]}]}",
        "env.p_goal=0.198",
        "env.p_min=0.08",
        "env.p_fail=0.02",
        "reset.neutral_steps=[5402639.0, 5489511.0, 5526020.0, 5276659.0]",
    ],
}


def steps_per_second(overrides: list[str], steps: int, seed: int) -> tuple[float, int]:
    env = make_env(load_config(None, overrides))
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)
    resets = 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            resets += 1
    return steps / (time.perf_counter() - start), resets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/env_speed.json"))
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    results: dict[str, dict[str, object]] = {}
    for name, overrides in CASES.items():
        runs = [steps_per_second(overrides, args.steps, seed) for seed in range(args.repeats)]
        rates = [r for r, _ in runs]
        results[name] = {
            "median_steps_per_s": statistics.median(rates),
            "runs_steps_per_s": rates,
            "resets_per_run": [n for _, n in runs],
            "overrides": overrides,
        }
        runs_text = ", ".join(f"{r:.0f}" for r in rates)
        print(f"{name:>22}: median {statistics.median(rates):8.0f} steps/s  (runs: {runs_text})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "steps": args.steps,
        "repeats": args.repeats,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cases": results,
    }
    args.out.write_text(json.dumps(payload, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
