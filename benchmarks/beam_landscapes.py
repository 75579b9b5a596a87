"""The aligners (and, with --train-steps, a SAC agent trained on each) on the beam testbeds of examples/.

Usage: python benchmarks/beam_landscapes.py [--tries 100] [--train-steps 20000] [--agent-seeds 0 1 2]
                                            [--aligners quadratic,separable,...]
                                            [--out benchmarks/results/beam_landscapes.json]

Each example is a testbed computed from the optics (``testbed.model = "beam"``): a TEM00 beam, the same with 5 % of
its power in HG10, an HG10 beam (two lobes) and an LG01 beam (a ring). Its goal is 95 % of its global maximum. Every
contender runs the until-goal protocol from the same ``--tries`` seeded starts (``fibercouple compare``); printed and
saved: reached, first-episode success, median steps of the successful episode, median seconds of the whole try.
Also printed: each landscape's peak, its efficiency at ``testbed.centre_steps`` (the axis) and the env's steps per
second with a random policy (target ≥ 5000 per core). With several ``--agent-seeds`` a SAC agent is trained per seed
(``sac-seed<N>``); ``--aligners ""`` leaves the aligners out (their figures do not depend on the agents' seeds).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from fibercouple.agents.progress import Reporter
from fibercouple.agents.sources import load_agent, load_aligner
from fibercouple.agents.train import train
from fibercouple.config import Config, load_config
from fibercouple.env import make_env
from fibercouple.episodes import Policy
from fibercouple.studies import compare

EXAMPLES = ("testbed-beam", "testbed-beam-hg10-5pct", "testbed-beam-hg10", "testbed-beam-lg01")


def env_speed(cfg: Config, seconds: float = 3.0) -> float:
    env = make_env(cfg)
    env.reset(seed=0)
    env.action_space.seed(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            env.reset()
    env.close()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tries", type=int, default=100)
    parser.add_argument("--train-steps", type=int, default=0, help="train SAC for this many steps on each (0: none)")
    parser.add_argument("--aligners", default="quadratic,separable,nelder-mead,spsa,hill")
    parser.add_argument("--examples", nargs="*", default=list(EXAMPLES))
    parser.add_argument("--agent-seeds", nargs="*", type=int, default=[0], help="one SAC agent per seed")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/beam_landscapes.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    results: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory(prefix="fibercouple-beams-") as root:
        for name in args.examples:
            cfg = load_config(Path("examples") / f"{name}.toml")
            coupling = cfg.testbed.coupling()
            peak = float(coupling.efficiency(coupling.optimum_steps()))
            on_axis = float(coupling.efficiency(np.asarray(cfg.testbed.centre_steps)))
            speed = env_speed(cfg)
            print(
                f"{name}: peak {peak:.3f}, on the axis {on_axis:.3f}, goal {cfg.env.p_goal:g}; {speed:.0f} env steps/s"
            )
            contenders: list[Policy] = [load_aligner(a, cfg) for a in args.aligners.split(",") if a]
            for seed in args.agent_seeds if args.train_steps else []:
                run = Path(root) / name / f"sac-seed{seed}"
                started = time.monotonic()
                train(
                    load_config(
                        Path("examples") / f"{name}.toml",
                        ["agent.algo=sac", f"train.total_steps={args.train_steps}", "train.eval_every_steps=0",
                         f"seed={seed}"],
                    ),
                    run,
                    reporter=Reporter(1, stream=io.StringIO(), live=False),
                )  # fmt: skip
                print(f"  SAC seed {seed} trained {args.train_steps} steps in {time.monotonic() - started:.0f} s")
                contenders.append(load_agent(str(run)))
            out = Path(root) / f"{name}-compare"
            result = compare(cfg, contenders, out, tries=args.tries, seed=0)
            print(result.table, flush=True)
            results[name] = {
                "peak": peak,
                "on_axis": on_axis,
                "goal": cfg.env.p_goal,
                "env_steps_per_s": speed,
                "contenders": result.summaries,
            }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, default=float))
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
