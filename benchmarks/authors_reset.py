"""Start powers of ``reset.method = "authors"`` against SPEC §1.5 (≥ 0.184; median 0.21–0.24 in the authors' file).

Usage: python benchmarks/authors_reset.py [--resets 500] [--goal 0.85] [--out benchmarks/results/authors_reset.json]

Runs the authors' reset procedure on the paper's testbed (N = 0), reset after reset, and prints the distribution of
the power it leaves: with their reset study's radius (±24 000 steps; to neutral every 10 resets, method A, or every
reset, method B) and with the radius of their training scripts (±109 227 steps); method C (a uniform random box of
±21 000 steps) beside them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fibercouple.bench import make_guard, make_virtual_bench
from fibercouple.config import load_config
from fibercouple.env import ResetProcedure

AUTHORS = "reset.method='authors'"
SETTINGS = {
    "authors A, ±24000": [AUTHORS, "reset.authors_radius_steps=24000"],
    "authors B, ±24000": [AUTHORS, "reset.authors_radius_steps=24000", "reset.neutral_every_episodes=1"],
    "authors A, ±109227": [AUTHORS, "reset.authors_radius_steps=109227"],
    "random box C, ±21000": ["reset.method='random_box'", "reset.box_half_width_steps=21000"],
}


def start_powers(overrides: list[str], resets: int, goal: float, seed: int) -> np.ndarray:
    cfg = load_config(None, [*overrides, f"env.p_goal={goal}"])
    guard = make_guard(cfg, make_virtual_bench(cfg, np.random.default_rng(seed)))
    procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(seed + 1))
    return np.array([procedure.run(guard, goal=goal).power for _ in range(resets)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=500)
    parser.add_argument("--goal", type=float, default=0.85)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/authors_reset.json"))
    args = parser.parse_args()
    results = []
    print(f"{args.resets} resets at P_goal {args.goal}")
    print(f"{'setting':<22} {'median':>7} {'min':>7} {'p25':>7} {'p75':>7}")
    for name, overrides in SETTINGS.items():
        p = start_powers(overrides, args.resets, args.goal, args.seed)
        row = {"setting": name, "median": float(np.median(p)), "min": float(p.min())}
        row.update(p25=float(np.percentile(p, 25)), p75=float(np.percentile(p, 75)))
        results.append(row)
        print(f"{name:<22} {row['median']:>7.3f} {row['min']:>7.3f} {row['p25']:>7.3f} {row['p75']:>7.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"resets": args.resets, "goal": args.goal, "results": results}, indent=2))
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
