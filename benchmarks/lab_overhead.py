"""Software time per env step on the emulated table, outside the emulated motion, and the in-motion sample rate.

Usage: python benchmarks/lab_overhead.py [--steps 60] [--velocity STEPS_PER_S] [--kind kst101|kim101|picomotor8742]
                                         [--out benchmarks/results/lab_overhead.json]

The real drivers (pylablib over pyserial, pyvisa-py) talk to the wire-level emulators on loopback. For each step,
overhead = the wall time of ``env.step`` minus the time the emulated axes were in motion (longest move / velocity),
split into the env and guard, the meter readings around the move (including the deliberate ``lab.settle_s``), and
the move commands plus the polling until every axis reports stopped. Target: a median overhead under 20 ms.
``--kind kim101`` (or ``picomotor8742``) runs the four axes as the channels of one emulated KIM101 (or 8742), which
moves them in turn (the motion is then the sum of the axes' moves). The controllers move at ``--velocity`` or, by
default, at their kind's own step rate (a KST101 10 000 steps/s, a KIM101 and an 8742 2000).
Loopback has no USB latency: on a real table, add the FTDI latency timer (16 ms by default, 1 ms when lowered) per
query.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from _emulated import free_ports, lab_section, wait_for_port
from fibercouple.config import Config, config_from_dict, config_to_dict, save_config
from fibercouple.env import make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--velocity", type=float, default=None, help="steps/s (default: the kind's own)")
    parser.add_argument(
        "--kind", choices=["kst101", "kim101", "picomotor8742"], default="kst101", help="the emulated controllers"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/lab_overhead.json"))
    args = parser.parse_args()
    from fibercouple.bench.emulators.lab import DEFAULT_STEP_RATE

    velocity = args.velocity or DEFAULT_STEP_RATE[args.kind]

    # The emulators run in a process of their own, as real instruments would: in this process they would compete
    # with the code under test for the interpreter lock.
    axes = Config().testbed.axis_names
    ports = free_ports(len(axes) + 2)
    data = config_to_dict(Config())
    data["bench"] = {"kind": "lab"}
    data["lab"] = lab_section(list(axes), ports, args.kind)
    cfg = config_from_dict(data)
    config_path = args.out.parent / "lab_overhead.toml"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_config(cfg, config_path)
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fibercouple.cli",
            "lab",
            "emulate",
            "--config",
            str(config_path),
            "--velocity",
            str(velocity),
        ],
        stdout=subprocess.DEVNULL,
    )
    try:
        wait_for_port(ports[-1])
        env = make_env(cfg)
        env.reset(seed=0)
        bench = env.unwrapped.bench
        moves: list[tuple[float, float]] = []  # (wall time of LabBench.move, start → all axes stopped), s
        original_move = bench.move

        def timed_move(steps):
            t = time.perf_counter()
            result = original_move(steps)
            moves.append((time.perf_counter() - t, result.duration_s))
            return result

        bench.move = timed_move
        rng = np.random.default_rng(0)
        overheads, motions, totals, outside_bench, around_wait, detection = [], [], [], [], [], []
        for _ in range(args.steps):
            action = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
            moves.clear()
            t0 = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            total = time.perf_counter() - t0
            sent = np.abs(info["sent_steps"])
            motion = float(sent.max() if args.kind == "kst101" else sent.sum()) / velocity
            totals.append(total)
            motions.append(motion)
            overheads.append(total - motion)
            move_wall, until_stopped = moves[0]
            outside_bench.append(total - move_wall)  # env, guard, observation
            around_wait.append(move_wall - until_stopped)  # meter readings, settle, counters read back
            detection.append(until_stopped - motion)  # move commands, polling until every axis reports stopped
            if terminated or truncated:
                env.reset()
        rates = env.unwrapped.bench.sample_rate_hz
        env.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    result = {
        "steps": args.steps,
        "kind": args.kind,
        "velocity_steps_per_s": velocity,
        "median_overhead_ms": 1000 * statistics.median(overheads),
        "p90_overhead_ms": 1000 * float(np.percentile(overheads, 90)),
        "median_env_and_guard_ms": 1000 * statistics.median(outside_bench),
        "median_readings_and_settle_ms": 1000 * statistics.median(around_wait),
        "median_commands_and_stop_detection_ms": 1000 * statistics.median(detection),
        "settle_s": cfg.lab.settle_s,
        "poll_period_s": cfg.lab.poll_period_s,
        "median_step_ms": 1000 * statistics.median(totals),
        "median_motion_ms": 1000 * statistics.median(motions),
        "median_in_motion_samples_per_s": statistics.median(rates),
    }
    for key, value in result.items():
        print(f"{key:>38}: {value:.4g}" if isinstance(value, float) else f"{key:>38}: {value}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
