"""Mode-matching a cavity (``examples/testbed-cavity.toml``): every aligner from the same misaligned starts.

Usage: python benchmarks/cavity.py [--starts 100] [--aligners quadratic,separable,hill,spsa] [--seed 0]
                                   [--agents sac,sac-trace,residual] [--agent-steps 20000] [--reading 200]
                                   [--out benchmarks/results/cavity.json]

The starts are drawn once, seeded: the six axes (two lenses, two mirrors' tilts) moved off the matched position by
up to ±2 of their 1-D widths until the cavity's HG00 share lies between 5 % and 40 %. From each start, each aligner
is made afresh (nothing learned before) and runs one episode of the env (``env.max_episode_steps`` moves) towards a
goal of 90 % in HG00, on two testbeds: noise-free, and with the paper's actuator imprecision (its dead zones at
N = 1, the lens stages given the paper's m1x and m2x distributions, 1 % meter noise). Printed and saved: the share
reaching the goal within that first episode, the moves and the table time of those that did (median, p90).
``--reading N`` (200 by default; 0: none) also checks the share a scope's trace gives against the optics' at N
random positions, by how matched they are; ``--aligners ''`` runs no aligner.

``--agents`` also trains SAC agents on the testbed with the paper's imprecision (``--agent-steps`` each, two at a time,
one torch thread each), then runs each from the same starts on both testbeds: ``sac`` observes the scalar readings
(the paper's observation), ``sac-trace`` the cavity's trace besides (``env.obs_trace_bins = 64``), ``residual`` is a
residual agent over the quadratic aligner.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "testbed-cavity.toml"
#: The paper's dead-zone distributions given to the six axes: lens 1 and 2 take m1x's and m2x's.
PLAY_OF_AXIS = ("m1x", "m2x", "m1x", "m1y", "m2x", "m2y")
#: The agents ``--agents`` can train: each one's settings besides the testbed's.
AGENTS = {"sac": [], "sac-trace": ["env.obs_trace_bins=64"], "residual": ["agent.residual='quadratic'"]}


def _starts(cfg: Any, count: int, seed: int) -> np.ndarray:
    """Counters whose HG00 share is in [0.05, 0.40], drawn around the matched position (seeded)."""
    coupling = cfg.testbed.coupling()
    width = np.asarray(cfg.testbed.width_steps)
    rng = np.random.default_rng(seed)
    found: list[np.ndarray] = []
    while len(found) < count:
        candidate = np.rint(coupling.optimum_steps() + rng.uniform(-2, 2, 6) * width)
        if 0.05 <= float(coupling.efficiency(candidate)) <= 0.40:
            found.append(candidate)
    return np.asarray(found)


def _noisy_overrides(folder: Path) -> list[str]:
    """The paper's actuator imprecision on six axes: a dead-zone CSV per axis from its embedded distributions."""
    from fibercouple.bench.lab.calibration import write_dead_zone_csv
    from fibercouple.optics import paper_data
    from fibercouple.optics.actuators import paper_dead_zones

    by_name = dict(zip(paper_data.AXIS_NAMES, paper_dead_zones(), strict=True))
    rng = np.random.default_rng(1)
    files = []
    for k, name in enumerate(PLAY_OF_AXIS):
        files.append(str(write_dead_zone_csv(folder / f"play_{k}.csv", by_name[name].sample(rng, 2000))))
    return ["testbed.noise_factor=1.0", f"testbed.dead_zone_files={files}", "testbed.meter_noise_relative=0.01"]


def _reading_bias(cfg: Any, count: int, seed: int) -> list[dict[str, Any]]:
    """The HG00 share read off a trace against the optics' share, at ``count`` random positions (seeded).

    The trace as the emulated scope gives it: 1 200 samples over one free spectral range, the detector's noise and
    the converter's 8-bit steps; read as ``lab.scope`` reads it (floor 0.01, tolerance 0.01 FSR).
    """
    from fibercouple.bench.emulators.scope import VOLTS_PER_CODE
    from fibercouple.optics.cavity import SCAN_START_FSR, matching_from_trace

    coupling = cfg.testbed.coupling()
    width = np.asarray(cfg.testbed.width_steps)
    noise = cfg.testbed.cavity.detector_noise
    rng = np.random.default_rng(seed)
    detuning = SCAN_START_FSR + np.arange(1200) / 1200
    pairs: list[tuple[float, float]] = []
    while len(pairs) < count:
        x = coupling.optimum_steps() + rng.uniform(-2, 2, 6) * width
        truth = float(coupling.efficiency(x))
        if truth < 0.03:
            continue
        volts = coupling.transmission_at(x, detuning) + rng.normal(0.0, noise, detuning.size)
        volts = np.rint(volts / VOLTS_PER_CODE) * VOLTS_PER_CODE
        pairs.append((truth, matching_from_trace(detuning, volts, coupling.optics.cavity.finesse, 0.01, 0.01) - truth))
    rows = []
    for low, high in ((0.03, 0.2), (0.2, 0.4), (0.4, 0.7), (0.7, 1.01)):
        bias = [b for t, b in pairs if low <= t < high]
        if bias:
            rows.append({"from": low, "to": high, "positions": len(bias), "median": float(np.median(bias)),
                         "worst": float(np.max(np.abs(bias)))})  # fmt: skip
    return rows


def _train_agents(names: list[str], steps: int, overrides: list[str], folder: Path) -> dict[str, Path]:
    """Train each agent on the testbed of ``overrides``, two processes at a time, one torch thread each."""
    runs = {name: folder / f"run-{name}" for name in names}
    command = [sys.executable, "-m", "fibercouple.cli", "train", "--config", str(EXAMPLE), "--algo", "sac"]
    waiting = list(names)
    running: list[tuple[str, subprocess.Popen[bytes]]] = []
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    while waiting or running:
        while waiting and len(running) < 2:
            name = waiting.pop(0)
            sets = [s for o in (*overrides, *AGENTS[name], "train.eval_every_steps=0") for s in ("--set", o)]
            args = [*command, "--steps", str(steps), "--out", str(runs[name]), *sets]
            log = (folder / f"train-{name}.log").open("wb")
            running.append((name, subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=environment)))
        time.sleep(2)
        for name, process in list(running):
            if process.poll() is not None:
                running.remove((name, process))
                if process.returncode != 0:
                    raise SystemExit(f"training {name} failed: see {folder / f'train-{name}.log'}")
                print(f"trained {name}: {runs[name]}", flush=True)
    return runs


def _run(
    cfg: Any, name: str, starts: np.ndarray, seed: int, policy: Callable[[int], Any] | None = None
) -> dict[str, Any]:
    """One first episode of a fresh ``name`` aligner from each start (or of ``policy(k)``, an agent's)."""
    from fibercouple.aligners import make_aligner
    from fibercouple.env import make_env
    from fibercouple.env.fiber_env import fiber_env
    from fibercouple.episodes import run_episode

    env = make_env(cfg)
    inner = fiber_env(env)
    env.reset(seed=seed)
    reached, moves, seconds = [], [], []
    for k, start in enumerate(starts):
        inner.guard.move_to(start)
        aligner = policy(k) if policy is not None else make_aligner(cfg, np.random.default_rng(seed + k), name)
        obs, info = env.reset(options={"start_here": True})
        record = run_episode(env, aligner, obs, info)
        reached.append(record.outcome == "goal")
        if reached[-1]:
            moves.append(record.steps)
            seconds.append(record.end_time_s - record.start_time_s)
    env.close()

    def spread(values: list[float]) -> dict[str, float | None]:
        if not values:
            return {"median": None, "p90": None}
        return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}

    return {
        "aligner": name,
        "first_episode": float(np.mean(reached)),
        "moves": spread(moves),
        "seconds": spread(seconds),
    }


def main() -> None:
    """Run the benchmark (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--starts", type=int, default=100)
    parser.add_argument("--aligners", default="quadratic,separable,hill,spsa")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--agents", default="", help=f"comma-separated, of {', '.join(AGENTS)}; none by default")
    parser.add_argument("--agent-steps", type=int, default=20_000)
    parser.add_argument("--reading", type=int, default=200, help="positions of the trace-reading check (0: none)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "cavity.json")
    args = parser.parse_args()

    from fibercouple.config import load_config

    t0 = time.monotonic()
    results: dict[str, Any] = {"options": {k: str(v) for k, v in vars(args).items()}, "testbeds": {}}
    unknown = [a for a in args.agents.split(",") if a and a not in AGENTS]
    if unknown:
        parser.error(f"--agents {unknown[0]!r}: expected some of {', '.join(AGENTS)}")
    with tempfile.TemporaryDirectory() as tmp:
        testbeds = {"noise-free": [], "paper's imprecision": _noisy_overrides(Path(tmp))}
        starts = _starts(load_config(EXAMPLE), args.starts, args.seed)
        shares = load_config(EXAMPLE).testbed.coupling().efficiency(starts)
        results["start_share"] = {"min": float(shares.min()), "median": float(np.median(shares)),
                                  "max": float(shares.max())}  # fmt: skip
        if args.reading:
            results["reading_bias"] = _reading_bias(load_config(EXAMPLE), args.reading, args.seed)
        agents = [a for a in args.agents.split(",") if a]
        runs = _train_agents(agents, args.agent_steps, testbeds["paper's imprecision"], Path(tmp)) if agents else {}
        for testbed, overrides in testbeds.items():
            cfg = load_config(EXAMPLE, overrides)
            rows = [_run(cfg, name, starts, args.seed) for name in args.aligners.split(",") if name]
            for agent, run in runs.items():
                from fibercouple.agents.sources import load_policy

                agent_cfg = load_config(EXAMPLE, [*overrides, *AGENTS[agent]])
                trained = load_policy(str(run), agent_cfg)
                rows.append(_run(agent_cfg, agent, starts, args.seed, policy=lambda k, trained=trained: trained))
            results["testbeds"][testbed] = rows
    results["wall_s"] = time.monotonic() - t0
    s = results["start_share"]
    print(f"{args.starts} starts, HG00 share {s['min']:.0%}–{s['max']:.0%} (median {s['median']:.0%}); goal 90 %")
    if results.get("reading_bias"):
        print(f"\nthe share read off a trace, less the optics' share, at {args.reading} positions:")
        for b in results["reading_bias"]:
            print(f"  matched {b['from']:.0%}–{min(b['to'], 1):.0%} ({b['positions']:>3}): median {b['median']:+.4f}, "
                  f"worst {b['worst']:.4f}")  # fmt: skip
    for testbed, rows in results["testbeds"].items():
        if not rows:
            continue
        print(f"\n{testbed}")
        print(f"  {'aligner':<10} {'1st ep.':>8} {'moves median':>13} {'p90':>5} {'table s median':>15}")
        for r in rows:
            moves, seconds = r["moves"], r["seconds"]
            median = "–" if moves["median"] is None else f"{moves['median']:.0f}"
            p90 = "–" if moves["p90"] is None else f"{moves['p90']:.0f}"
            table = "–" if seconds["median"] is None else f"{seconds['median']:.1f}"
            print(f"  {r['aligner']:<10} {r['first_episode']:>8.0%} {median:>13} {p90:>5} {table:>15}")
    print(f"\n{results['wall_s']:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
