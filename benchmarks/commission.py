"""``fibercouple commission`` on the emulated table: each stage's table and wall time, and the fit against the truth.

Usage: python benchmarks/commission.py [--example examples/lab-emulated.toml] [--velocity STEPS_PER_S]
                                       [--scan-points 41] [--play-repeats 20] [--tries 30]
                                       [--agent none|pretrained] [--table-steps 2000] [--seed 0]
                                       [--out benchmarks/results/commission.json]

The emulated table is ``--example``'s, by default ``examples/lab-emulated.toml``'s (the paper's testbed with its dead
zones as backlash play, mirrors coupled at ρ 0.6, 0.05 % meter noise; ``lab-emulated-kim101.toml`` and
``lab-emulated-picomotor.toml`` are tables of piezo-inertia and Picomotor mounts), behind the real drivers on
loopback, its controllers at ``--velocity`` steps/s or, by default, at each kind's own step rate (a KST101 10 000,
a KIM101 and an 8742 2000), so that the table times are the real instruments'. The script commissions it with the
command's defaults (or the counts given), then prints and saves the table time and wall time of every stage, and
each figure the testbed stage wrote beside the emulator's true optics: widths (relative error), the precision matrix
(largest absolute error), the amplitude, the meter noise (the efficiency's relative noise is √2 times each meter's,
fiber and reference) and the play of each axis. The command's own lines go to ``<out>.log`` and the folder to
``--keep`` (default: a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Run the benchmark (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--example", type=Path, default=ROOT / "examples" / "lab-emulated.toml")
    parser.add_argument("--velocity", type=float, default=None, help="steps/s (default: each kind's own)")
    parser.add_argument("--scan-points", type=int, default=41)
    parser.add_argument("--play-repeats", type=int, default=20)
    parser.add_argument("--tries", type=int, default=30)
    parser.add_argument("--keep", type=Path, default=None, help="where the commissioning folder stays")
    parser.add_argument("--agent", default="none")
    parser.add_argument("--table-steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "commission.json")
    args = parser.parse_args()

    from fibercouple.bench.emulators import EmulatedLab
    from fibercouple.commission import STAGES, CommissionOptions, commission
    from fibercouple.config import config_from_dict, config_to_dict, load_config

    example = load_config(args.example)
    lab = EmulatedLab(example, velocity_steps_per_s=args.velocity, seed=args.seed)
    lab.start()
    data = config_to_dict(example)
    data["lab"] = lab.lab_config().model_dump(mode="json", exclude_none=True)  # its own free ports
    cfg = config_from_dict(data)
    options = CommissionOptions(
        scan_points=args.scan_points, play_repeats=args.play_repeats, tries=args.tries, agent=args.agent,
        table_steps=args.table_steps, yes=True,
    )  # fmt: skip
    plays = [a.play_steps for a in lab.table.axes]
    t0 = time.monotonic()
    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        where = args.keep if args.keep is not None else Path(tmp) / "commission"
        try:
            folder = commission(cfg, where, options, echo=lines.append)
        finally:
            lab.close()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".log").write_text("\n".join(lines) + "\n")
        tb = load_config(folder.path / "testbed.toml").testbed
        stages = {n: {"table_s": r.table_s, "wall_s": r.wall_s, "moves": r.moves} for n, r in folder.stages.items()}
        deploy = folder.results("deploy")["contenders"]
        agent = folder.results("agent")
        couple = folder.results("couple")
        trace = (folder.path / "couple" / "align_trace.csv").read_text().splitlines()[1:]
        powers = [float(line.split(",")[2]) for line in trace if line.startswith("move")]
    truth = example.testbed
    true_precision = np.asarray(truth.precision if truth.precision is not None else np.eye(len(plays)))
    play = [folder.results("play")["axes"][a]["median_steps"] for a in truth.axis_names]
    result = {
        "options": vars(args)
        | {"out": str(args.out), "keep": None if args.keep is None else str(args.keep), "example": str(args.example)},
        "stages": stages,
        "wall_s": time.monotonic() - t0,
        "width_error": (np.asarray(tb.width_steps) / np.asarray(truth.width_steps) - 1).tolist(),
        "precision_error_max": float(np.abs(np.asarray(tb.precision) - true_precision).max()),
        "amplitude": [tb.amplitude, truth.amplitude],
        "meter_noise": [tb.meter_noise_relative, np.sqrt(2) * truth.meter_noise_relative],
        "play_steps": {"measured": play, "true": plays},
        "couple": {
            "align_moves": couple["align_moves"],
            "align_power": couple["align_power"],
            "dithers": couple["dithers"],
            "longest_without_gain": _longest_without_gain(powers),
        },
        "deploy": {
            k: {
                "reached": v["reached"],
                "first_episode_success": v["first_episode_success"],
                "first_episode": v.get("first_episode"),
                "passed": v["passed"],
                "median_steps": v["steps_to_goal"]["median"],
            }
            for k, v in deploy.items()
        },
        "correlation_sd_max": float(np.nanmax(couple["correlation_sd"])) if couple.get("correlation_sd") else None,
        "agent": {
            "agent": agent.get("agent"),
            "table_steps": agent.get("table_steps"),
            "passed": agent.get("passed"),
            "tests": [
                {k: t[k] for k in ("table_steps", "reached", "first_episode_success", "steps_to_goal")}
                for t in agent.get("tests", [])
            ],
        },
    }
    print(f"{'stage':<12} {'table s':>8} {'wall s':>8} {'moves':>6}")
    for name in STAGES:
        s = stages[name]
        print(f"{name:<12} {s['table_s']:>8.1f} {s['wall_s']:>8.1f} {s['moves']:>6}")
    print(f"in all: {result['wall_s']:.0f} s")
    print("widths, relative error: " + ", ".join(f"{e:+.2%}" for e in result["width_error"]))
    print(f"precision matrix, largest absolute error: {result['precision_error_max']:.4f}")
    print(f"amplitude {tb.amplitude:.4f} (true {truth.amplitude:.4f}); meter noise {tb.meter_noise_relative:.3%} "
          f"(expected {result['meter_noise'][1]:.3%})")  # fmt: skip
    print("play, median steps (true): " + ", ".join(f"{m:.0f} ({t:.0f})" for m, t in zip(play, plays, strict=True)))
    c = result["couple"]
    print(
        f"couple: P {c['align_power']:.3f} in {c['align_moves']} moves from the scans' best point; "
        f"{len(c['dithers'])} dithers broken; longest stretch without a gain {c['longest_without_gain']} moves"
    )
    for name, figures in result["deploy"].items():
        first = figures["first_episode"]
        print(
            f"deploy {name}: reached {figures['reached']:.0%}, first episode {first['successes']}/{first['tries']} "
            f"(95 % interval {first['low95']:.0%}–{first['high95']:.0%}), passed {figures['passed']}"
        )
    print(f"correlation, largest standard error: {result['correlation_sd_max']}")
    for test in result["agent"]["tests"]:
        print(
            f"agent after {test['table_steps']} table steps: reached {test['reached']:.0%}, first episode "
            f"{test['first_episode_success']:.0%}, median steps {test['steps_to_goal']['median']:.0f}"
        )
    if agent.get("agent"):
        print(f"agent {agent['agent']}: {agent['table_steps']} table steps, passed {agent['passed']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written: {args.out}")


def _longest_without_gain(powers: list[float]) -> int:
    """The most moves in a row of the aligner's trace that did not raise the best reading so far."""
    best, run, longest = -1.0, 0, 0
    for p in powers:
        if p > best:
            best, run = p, 0
        else:
            run += 1
            longest = max(longest, run)
    return longest


if __name__ == "__main__":
    sys.exit(main())
