"""Training steps per second of each algorithm on the virtual testbed, one torch thread: what a study costs.

Usage: python benchmarks/train_speed.py [--repeats 3] [--out benchmarks/results/train_speed.json]

Each algorithm trains with the paper's hyperparameters (sb3-contrib's defaults for CrossQ) through
``fibercouple.agents.train`` — env steps, gradient updates, the step log, checkpoints — on the default testbed, with
``learning_starts`` 0 so that every step pays for its update. The rate is steps over wall time from the first step
to the last (the model's construction and the final checkpoint left out). Prints the median over repeats with its
range and writes every figure to a JSON file; ``fibercouple.studies.estimate`` quotes the medians to size a study
before it starts.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import train
from fibercouple.config import load_config

#: Steps per measurement: long enough for a stable rate, short enough for CrossQ (about 6 steps/s).
STEPS = {"sac": 600, "td3": 600, "ddpg": 600, "tqc": 400, "crossq": 150, "ppo": 4096, "a2c": 2000}


def steps_per_second(algo: str, steps: int, root: Path) -> float:
    hyper = "{}" if algo in ("ppo", "a2c") else "{learning_starts=0}"
    cfg = load_config(
        None,
        [
            f"agent.algo='{algo}'",
            "agent.device='cpu'",
            f"agent.hyperparameters={hyper}",
            f"train.total_steps={steps}",
            "train.eval_every_steps=0",
            f"train.checkpoint_every_steps={10 * steps}",
            "train.tensorboard=false",
        ],
    )
    clock = _Clock(steps)
    train(cfg, root / algo, reporter=clock)
    (first_step, first_s), (last_step, last_s) = clock.seen[0], clock.seen[-1]
    return (last_step - first_step) / (last_s - first_s)


class _Clock(Reporter):
    """A silent progress display that notes the wall time of every step."""

    def __init__(self, steps: int) -> None:
        super().__init__(steps, stream=io.StringIO(), live=False)
        self.seen: list[tuple[int, float]] = []

    def update(self, step: int, *args: object) -> None:
        self.seen.append((step, time.perf_counter()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algos", nargs="*", default=list(STEPS))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train_speed.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    figures: dict[str, list[float]] = {}
    for algo in args.algos:
        rates = []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                rates.append(steps_per_second(algo, STEPS[algo], Path(tmp)))
        figures[algo] = rates
        print(
            f"{algo:<7} {statistics.median(rates):7.1f} steps/s (range {min(rates):.1f}–{max(rates):.1f}, "
            f"{args.repeats} runs of {STEPS[algo]} steps)",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "machine": platform.processor() or platform.machine(),
                "torch_threads": 1,
                "when": time.strftime("%Y-%m-%d"),
                "steps_per_s": figures,
                "median_steps_per_s": {a: statistics.median(r) for a, r in figures.items()},
            },
            indent=2,
        )
    )
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
