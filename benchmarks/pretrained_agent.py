"""The shipped agent: train it on the randomised testbed family, test it zero-shot, and write it into the package.

Usage: python benchmarks/pretrained_agent.py [--steps 60000] [--chunk 5000] [--tries 100] [--seed 0]
                                             [--run benchmarks/results/pretrained-run] [--export] [--smoke]
                                             [--out benchmarks/results/pretrained_agent.json]

The agent is a residual SAC over the quadratic aligner (``agent.residual = "quadratic"``): at zero training it is
the aligner, so it never starts below the best training-free method, and what it learns are the corrections the
aligner's model cannot make. It trains on a family of tables ([testbed.randomize]): widths ×0.6–1.6, the mirrors'
coupling |ρ| ≤ 0.95, each mount's x–y cross-talk up to ±0.15, dead zones or backlash play (half of the tables each)
with N 0–3, and on a quarter of the tables piezo-inertia steps instead, whose backward size is 0.8–1.2 of a forward
one per axis; the play of half the backlash tables told to the aligner, the other half's not; step loss 0–5 %, meter
noise 0–2 %, an optimum offset of up to 0.3 σ, a random-walk drift of up to 10 steps/√s and a peak of 0.91–0.95.
Each table is held for 5 episodes, and the aligner starts new on each (``episodes_per_table = 5``), so that the
agent learns to correct an aligner that does not know its table yet, as on a lab's first episodes, as well as one
that does.
Training runs in resumable chunks of ``--chunk`` steps (a killed run goes on from its last checkpoint when the script
is started again; the wall time is summed over the calls). Then the deployment test of
lab_steps.py (until-goal at P_goal 0.9, ``--tries`` seeded starts, first-episode success) on the tables (a) the
paper's noisy testbed, (b) coupled |ρ| 0.9 with backlash, (c) the harsh table, beside the quadratic aligner on the
same starts. ``--export`` writes the last checkpoint, its config and the record (this command, wall time, figures)
to ``src/fibercouple/agents/shipped/pretrained/``. ``--smoke`` runs it in seconds (tiny networks, 60 steps, 3
tries, no export unless asked).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TABLES = {
    "a": "examples/testbed-paper-noisy.toml",
    "b": "examples/testbed-coupled-rho9.toml",
    "c": "examples/testbed-harsh.toml",
}
FAMILY = [
    "agent.algo='sac'",
    "agent.residual='quadratic'",
    "agent.device='cpu'",
    "env.p_goal=0.9",
    "train.eval_every_steps=0",
    "train.tensorboard=false",
    "testbed.noise_factor=1",
    "testbed.meter_noise_relative=0.01",
    "train.watch_every_episodes=0",  # a family is no one table to watch: every episode explores
    "testbed.randomize={width_scale=[0.6, 1.6], rho=[-0.95, 0.95], amplitude=[0.91, 0.95], noise_factor=[0.0, 3.0], "
    "backlash_share=0.5, step_loss=[0.0, 0.05], meter_noise=[0.0, 0.02], drift_random_walk=[0.0, 10.0], "
    "offset_sigma=0.3, episodes_per_table=5, crosstalk=[-0.15, 0.15], step_size_share=0.25, "
    "step_backward_ratio=[0.8, 1.2], told_play_share=0.5}",
]
SMOKE = ["agent.net_arch=[16]", "agent.hyperparameters={buffer_size=1000}"]
DEPLOY_SEED = 7_000_003
EXPORT = ROOT / "src" / "fibercouple" / "agents" / "shipped" / "pretrained"


def _threads() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def train_in_chunks(run: Path, steps: int, chunk: int, seed: int, extra: list[str]) -> float:
    """Train ``run`` to ``steps`` in chunks (each resumed from the last checkpoint); the wall time of this call (s)."""
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import load_config
    from fibercouple.store.run_dir import RunDir

    t0 = time.monotonic()
    done = _trained(run)
    while done < steps:
        target = min(steps, done + chunk)
        quiet = Reporter(target, stream=io.StringIO(), live=False)
        if done == 0:
            every = f"train.checkpoint_every_steps={chunk}"
            cfg = load_config(None, [*FAMILY, *extra, f"seed={seed}", f"train.total_steps={target}", every])
            train(cfg, run, reporter=quiet)
        else:
            train(RunDir.open(run).config([f"train.total_steps={target}"]), run, resume=True, reporter=quiet)
        done = _trained(run)
        _add_wall(run, time.monotonic() - t0)
        t0 = time.monotonic()
        print(f"  trained {done}/{steps} steps ({_add_wall(run, 0.0) / 60:.1f} min in all)", flush=True)
    return _add_wall(run, 0.0)


def _add_wall(run: Path, seconds: float) -> float:
    """The training's wall time over every call (kept beside the run), after adding ``seconds``."""
    file = run / "train_wall_s.json"
    total = (json.loads(file.read_text()) if file.is_file() else 0.0) + seconds
    if run.is_dir():
        file.write_text(json.dumps(total))
    return float(total)


def _trained(run: Path) -> int:
    checkpoints = sorted((run / "checkpoints").glob("step_*")) if run.is_dir() else []
    return int(checkpoints[-1].name.split("_")[1]) if checkpoints else 0


def deployment_figures(policy: Any, table: str, tries: int) -> dict[str, float]:
    """First-episode success and steps to the goal at P_goal 0.9 from ``tries`` seeded starts."""
    import numpy as np

    from fibercouple.config import load_config
    from fibercouple.env import make_env
    from fibercouple.episodes.evaluation import evaluate_common_starts

    env = make_env(load_config(ROOT / table, ["env.p_goal=0.9"]))
    result = evaluate_common_starts(env, policy, tries, seed=DEPLOY_SEED, max_episodes_per_try=1)
    steps = [t.steps_in_final_episode for t in result.tries if t.reached]
    return {
        "first_episode_success": float(result.summary()["first_episode_success"]),
        "steps_median": float(np.median(steps)) if steps else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--chunk", type=int, default=5_000)
    parser.add_argument("--tries", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", type=Path, default=ROOT / "benchmarks" / "results" / "pretrained-run")
    parser.add_argument("--export", action="store_true", help="write the agent into the package")
    parser.add_argument("--export-to", type=Path, default=EXPORT)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the training on top of the family (e.g. testbed.randomize.episodes_per_table=5)",
    )
    parser.add_argument("--smoke", action="store_true", help="seconds: tiny networks, 60 steps, 3 tries")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pretrained_agent.json")
    args = parser.parse_args()
    if args.smoke:
        args.steps, args.chunk, args.tries = 60, 30, 3
    _threads()
    import numpy as np

    from fibercouple.agents.export import export_agent
    from fibercouple.agents.sources import load_agent
    from fibercouple.aligners import make_aligner
    from fibercouple.config import load_config

    extra = (SMOKE if args.smoke else []) + list(args.set)
    print(f"training the residual agent on the testbed family to {args.steps} steps in {args.run}", flush=True)
    train_s = train_in_chunks(args.run, args.steps, args.chunk, args.seed, extra)
    figures: dict[str, Any] = {}
    for key, table in TABLES.items():
        agent = load_agent(str(args.run))
        aligner = make_aligner(load_config(ROOT / table, ["env.p_goal=0.9"]), np.random.default_rng(0), "quadratic")
        figures[key] = {
            "table": table,
            "agent": deployment_figures(agent, table, args.tries),
            "quadratic": deployment_figures(aligner, table, args.tries),
        }
        a, q = figures[key]["agent"], figures[key]["quadratic"]
        print(
            f"  ({key}) {table}: agent {a['first_episode_success']:.0%} in the first episode, median "
            f"{a['steps_median']:.0f} steps; quadratic {q['first_episode_success']:.0%}, {q['steps_median']:.0f}"
        )
    record = {
        "command": "python benchmarks/pretrained_agent.py " + " ".join(sys.argv[1:]),
        "steps": _trained(args.run),
        "train_wall_s": train_s,
        "family": [*FAMILY, *args.set],
        "deployment_test": {"goal": 0.9, "tries": args.tries, "seed": DEPLOY_SEED, "figures": figures},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"written: {args.out}")
    if args.export:
        dest = export_agent(args.run, _trained(args.run), args.export_to, record)
        size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
        print(f"exported: {dest} ({size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
