"""Learning quality on the virtual testbed: p_goal and normalised return against training steps.

Usage:
    python benchmarks/learning.py --algos sac tqc --steps 30000 --seeds 0 1 [--jobs 2] [--goal 0.85] [--noise 0]

Each (algorithm, seed) trains in its own process with the paper's hyperparameters, evaluating every
``--eval-every`` steps on a separate env (100 episodes, deterministic policy). Writes one row per evaluation to
``benchmarks/results/learning.csv``, a summary with the wall time per 1e3 training steps to ``learning.json``, and
prints both. Evaluation time is not counted in the training wall time.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sqlite3
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any


def _run(
    algo: str,
    seed: int,
    steps: int,
    goal: float,
    noise: float,
    eval_every: int,
    eval_episodes: int,
    root: Path,
    threads: int,
) -> dict[str, Any]:
    import io

    import torch

    torch.set_num_threads(threads)
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import load_config
    from fibercouple.env.reward import normalized_return

    cfg = load_config(
        None,
        [
            f"agent.algo={algo}",
            f"seed={seed}",
            f"env.p_goal={goal}",
            f"testbed.noise_factor={noise}",
            f"train.total_steps={steps}",
            f"train.eval_every_steps={eval_every}",
            f"train.eval_episodes={eval_episodes}",
            f"train.checkpoint_every_steps={eval_every}",
            "train.log_steps=false",
            "agent.device='cpu'",
        ],
    )
    run_dir = root / f"{algo}-seed{seed}"
    t0 = time.monotonic()
    train(cfg, run_dir, reporter=Reporter(steps, stream=io.StringIO(), live=False))
    wall = time.monotonic() - t0
    with sqlite3.connect(run_dir / "steps.sqlite") as db:
        evals = db.execute(
            "SELECT step, goal, p_goal, p_fail, mean_final_power, mean_return, wall_s FROM evaluations ORDER BY step"
        ).fetchall()
    e = cfg.env
    rows = [
        {
            "algo": algo,
            "seed": seed,
            "step": s,
            "goal": g,
            "p_goal": pg,
            "p_fail": pf,
            "mean_final_power": mp,
            "normalized_return": normalized_return(
                mr, cfg.testbed.amplitude, e.max_episode_steps, e.p_fail, g, e.p_min, cfg.reward
            ),
        }
        for s, g, pg, pf, mp, mr, _ in evals
    ]
    eval_wall = sum(w for *_, w in evals)
    return {
        "algo": algo,
        "seed": seed,
        "rows": rows,
        "train_wall_s": wall - eval_wall,
        "wall_s_per_1e3_steps": (wall - eval_wall) / steps * 1000,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=["sac", "tqc", "crossq"])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--goal", type=float, default=0.85)
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    root = args.out / "learning-runs" / time.strftime("%Y%m%d-%H%M%S")
    threads = max(1, (os.cpu_count() or 1) // args.jobs)
    jobs = [(a, s) for a in args.algos for s in args.seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [
            pool.submit(
                _run, a, s, args.steps, args.goal, args.noise, args.eval_every, args.eval_episodes, root, threads
            )
            for a, s in jobs
        ]
        results = [f.result() for f in futures]

    args.out.mkdir(parents=True, exist_ok=True)
    rows = [row for r in results for row in r["rows"]]
    with (args.out / "learning.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["algo"])
        writer.writeheader()
        writer.writerows(rows)
    summary: dict[str, Any] = {"settings": vars(args) | {"out": str(args.out)}, "algorithms": {}}
    print(f"{'algo':>7} {'step':>7} {'p_goal (per seed)':>22} {'norm. return (per seed)':>26}")
    for algo in args.algos:
        mine = [r for r in results if r["algo"] == algo]
        steps = sorted({row["step"] for r in mine for row in r["rows"]})
        for step in steps:
            at = [row for r in mine for row in r["rows"] if row["step"] == step]
            pg = " ".join(f"{row['p_goal']:.2f}" for row in at)
            nr = " ".join(f"{row['normalized_return']:.2f}" for row in at)
            print(f"{algo:>7} {step:>7} {pg:>22} {nr:>26}")
        per_1e3 = [r["wall_s_per_1e3_steps"] for r in mine]
        summary["algorithms"][algo] = {
            "median_wall_s_per_1e3_steps": statistics.median(per_1e3),
            "wall_s_per_1e3_steps": per_1e3,
        }
        print(
            f"{algo:>7} wall time per 1e3 steps: median {statistics.median(per_1e3):.1f} s "
            f"({threads} torch thread(s) per run, {args.jobs} runs in parallel)"
        )
    (args.out / "learning.json").write_text(json.dumps(summary, indent=2, default=str))
    print(f"written to {args.out / 'learning.csv'} and {args.out / 'learning.json'}")


if __name__ == "__main__":
    main()
