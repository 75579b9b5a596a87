"""Days on a drifting table without a person: training that survives its resets, holding the coupling for 24 h, and
a month's hold that runs out of travel.

Usage: python benchmarks/unattended.py [--steps 10000] [--seeds 1] [--hours 24] [--days 30] [--jobs 2]
                                       [--parts train,hold,travel] [--out benchmarks/results/unattended.json]

The table is ``examples/testbed-drifting.toml``: the paper's testbed (dead zones N = 1, 1 % meter noise) whose
optimum drifts (2.4, −1.6, 2.0, −1.2 steps/s plus a random walk of 10 steps/√s) and whose steppers lose 2 % of
their steps at random.

1. SAC trains for ``--steps`` steps (one torch thread per run, two runs at a time) with three reset settings:
   ``follow`` (the default there: neutral follows the goal states, first-light search on), ``fixed`` with the
   first-light search, and ``fixed`` without it (the behaviour before both existed). For each: whether it finished,
   and if not the step, the simulated hours and the reset at which the ``ResetError`` ended it.
2. ``hold`` holds the coupling for ``--hours`` simulated hours with the quadratic aligner and with the agent of the
   ``follow`` run: the share of time at or above the threshold, the re-couplings and their durations. The agent
   was trained for P_goal 0.85, so both re-couple to 0.85 with threshold 0.80; the aligner also to 0.9 with 0.85.
3. ``hold`` for ``--days`` simulated days with the quadratic aligner (goal 0.9, threshold 0.85) and the default
   safety window, which m1x's drift uses up in about a week: when the session ended and why, how long before it the
   first travel warning and the 24-hour warning came, and the share of time at or above the threshold until then.
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing as mp
import os
import re
import sqlite3
import time
from pathlib import Path
from typing import Any

TABLE = "examples/testbed-drifting.toml"
VARIANTS = {
    "follow": ["reset.neutral='follow'"],
    "fixed + search": ["reset.neutral='fixed'"],
    "fixed, no search": ["reset.neutral='fixed'", "reset.search_radius_steps=0"],
}


def _train(job: tuple[str, int, int, str]) -> dict[str, Any]:
    """One training run in its own process (one torch thread)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import load_config
    from fibercouple.errors import FiberCoupleError

    variant, seed, steps, root = job
    run_dir = Path(root) / f"{re.sub(r'[^a-z]+', '-', variant)}-seed{seed}"
    cfg = load_config(
        TABLE,
        [
            *VARIANTS[variant],
            "agent.algo='sac'",
            "agent.device='cpu'",
            f"seed={seed}",
            f"train.total_steps={steps}",
            "train.eval_every_steps=0",
            "train.checkpoint_every_steps=1000",
        ],
    )
    t0 = time.monotonic()
    error = None
    try:
        train(cfg, run_dir, reporter=Reporter(steps, stream=io.StringIO(), live=False))
    except FiberCoupleError as err:
        error = str(err).splitlines()[0]
    with sqlite3.connect(run_dir / "steps.sqlite") as db:
        row = db.execute("SELECT MAX(step), MAX(time_s), MAX(episode) FROM steps").fetchone()
    return {
        "variant": variant,
        "seed": seed,
        "finished": error is None,
        "steps": int(row[0] or 0),
        "simulated_h": float(row[1] or 0.0) / 3600.0,
        "episodes": int(row[2] or 0),
        "error": error,
        "wall_s": time.monotonic() - t0,
        "run_dir": str(run_dir),
    }


def _hold(coupler: str, run_dir: str | None, goal: float, threshold: float, hours: float, out: Path) -> dict:
    from fibercouple.agents.sources import load_policy
    from fibercouple.config import load_config
    from fibercouple.env import make_env
    from fibercouple.holding import HoldSettings, hold_coupling
    from fibercouple.store.run_dir import RunDir

    cfg = load_config(TABLE) if run_dir is None else RunDir.open(run_dir).config()
    agent = load_policy(coupler if run_dir is None else run_dir, cfg, seed=0)
    settings = HoldSettings(threshold=threshold, recouple_goal=goal, period_s=10.0, duration_s=hours * 3600.0)
    folder = out / f"hold-{coupler}-{goal:g}"
    if folder.exists():
        import shutil

        shutil.rmtree(folder)
    t0 = time.monotonic()
    env = make_env(cfg)
    summary = hold_coupling(env, agent, settings, folder, name=coupler, seed=0, stream=io.StringIO())
    env.close()
    return {
        "coupler": coupler,
        "goal": goal,
        "threshold": threshold,
        "hours": summary.hours,
        "fraction_above": summary.fraction_above,
        "recouplings": summary.recouplings,
        "reached": summary.recouplings_reached,
        "median_s": summary.recoupling_seconds["median"],
        "p90_s": summary.recoupling_seconds["p90"],
        "median_steps": summary.recoupling_steps["median"],
        "wall_s": time.monotonic() - t0,
        "plot": str(folder / "power.png"),
    }


def _travel_month(days: float, out: Path) -> dict[str, Any]:
    """A hold of ``days`` days on the drifting table until its travel runs out (part 3)."""
    import numpy as np

    from fibercouple.aligners import make_aligner
    from fibercouple.config import load_config
    from fibercouple.env import make_env
    from fibercouple.errors import TravelExhaustedError
    from fibercouple.holding import HoldSettings, hold_coupling

    cfg = load_config(TABLE, ["env.p_goal=0.9"])
    folder = out / "hold-month"
    if folder.exists():
        import shutil

        shutil.rmtree(folder)
    settings = HoldSettings(threshold=0.85, recouple_goal=0.9, period_s=10.0, duration_s=days * 86_400.0)
    t0 = time.monotonic()
    ended = None
    try:
        aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
        hold_coupling(make_env(cfg), aligner,
                      settings, folder, name="quadratic", seed=0, stream=io.StringIO())  # fmt: skip
    except TravelExhaustedError as err:
        ended = str(err)
    summary = json.loads((folder / "summary.json").read_text())
    with sqlite3.connect(folder / "hold.sqlite") as db:
        start = db.execute("SELECT MIN(time_s) FROM readings").fetchone()[0]
        warnings = [(t - start) / 3600 for (t,) in db.execute("SELECT time_s FROM events WHERE kind = 'travel'")]
        texts = [m for (m,) in db.execute("SELECT message FROM events WHERE kind = 'travel'")]
        failed = db.execute("SELECT COUNT(*) FROM recouplings WHERE reached = 0").fetchone()[0]
    end_h = (summary["end_time_s"] - summary["start_time_s"]) / 3600
    timed = [h for h, m in zip(warnings, texts, strict=True) if "used up in about" in m]
    return {
        "days": days,
        "stopped_by": summary["stopped_by"],
        "end_h": end_h,
        "end_day": end_h / 24,
        "sentence": ended,
        "first_warning_h": warnings[0] if warnings else None,
        "first_warning_lead_h": end_h - warnings[0] if warnings else None,
        "warnings": [{"hours": h, "text": m} for h, m in zip(warnings, texts, strict=True)],
        "time_warning_lead_h": end_h - timed[0] if timed else None,
        "fraction_above": summary["fraction_above"],
        "recouplings": summary["recouplings"],
        "failed_recouplings": int(failed),
        "wall_s": time.monotonic() - t0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--days", type=float, default=30.0, help="the length of part 3's hold (simulated days)")
    parser.add_argument("--parts", default="train,hold,travel", help="which parts to run (comma-separated)")
    parser.add_argument("--jobs", type=int, default=2, help="training processes at a time (≤ the cores)")
    parser.add_argument("--runs", type=Path, default=Path("benchmarks/results/unattended-runs"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/unattended.json"))
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if args.runs.exists() and "train" in parts:
        import shutil

        shutil.rmtree(args.runs)
    args.runs.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"table": TABLE}
    if "travel" in parts:
        month = results["travel"] = _travel_month(args.days, args.runs)
        print(f"3. hold for {args.days:g} simulated days on {TABLE} (quadratic, goal 0.9, threshold 0.85)")
        print(f"  ended: {month['stopped_by']} after {month['end_h']:.1f} h (day {month['end_day']:.2f})")
        print(f"  {month['sentence']}")
        for w in month["warnings"]:
            print(f"  warning at {w['hours']:.1f} h ({month['end_h'] - w['hours']:.1f} h before the end): {w['text']}")
        print(
            f"  above the threshold {month['fraction_above']:.2%} until then; {month['recouplings']} re-couplings, "
            f"{month['failed_recouplings']} failed; {month['wall_s']:.0f} s of wall time\n"
        )
    if "train" not in parts:
        _write(args.out, results)
        return
    jobs = [(variant, seed, args.steps, str(args.runs)) for seed in range(args.seeds) for variant in VARIANTS]
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        training = pool.map(_train, jobs)
    results["training"] = training
    print(f"1. SAC, {args.steps} steps on {TABLE}")
    print(f"{'reset':<18} {'seed':>4} {'finished':>8} {'steps':>6} {'sim h':>6} {'episodes':>8}  error")
    for r in training:
        error = (r["error"] or "")[:90]
        print(
            f"{r['variant']:<18} {r['seed']:>4} {r['finished']!s:>8} {r['steps']:>6} {r['simulated_h']:>6.1f} "
            f"{r['episodes']:>8}  {error}"
        )
    agent_run = next((r["run_dir"] for r in training if r["variant"] == "follow" and r["finished"]), None)
    holds = [
        _hold("quadratic", None, 0.85, 0.80, args.hours, args.runs),
        _hold("quadratic", None, 0.90, 0.85, args.hours, args.runs),
    ]
    if agent_run is not None:
        holds.append(_hold("sac-follow", agent_run, 0.85, 0.80, args.hours, args.runs))
    print(f"\n2. hold for {args.hours:g} simulated hours on {TABLE}")
    print(
        f"{'coupler':<12} {'goal':>5} {'thresh':>6} {'above':>8} {'re-couplings':>12} {'median s':>8} {'p90 s':>6} "
        f"{'wall s':>6}"
    )
    for g in holds:
        print(
            f"{g['coupler']:<12} {g['goal']:>5.2f} {g['threshold']:>6.2f} {g['fraction_above']:>8.2%} "
            f"{g['recouplings']:>12} {g['median_s']:>8.1f} {g['p90_s']:>6.1f} {g['wall_s']:>6.1f}"
        )
    results["hold"] = holds
    _write(args.out, results)


def _write(path: Path, results: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwritten: {path}")


if __name__ == "__main__":
    main()
