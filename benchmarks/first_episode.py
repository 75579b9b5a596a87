"""A lab's first episode: an agent loaded afresh, one episode from each of many starts, beside new aligners.

Usage: python benchmarks/first_episode.py [--agent pretrained|none] [--starts 40] [--tables a b c drifting beam]
                                          [--in-a-row 100] [--set-b KEY=VALUE ...] [--set-c KEY=VALUE ...]
                                          [--smoke] [--out benchmarks/results/first_episode.json]

The deployment test of lab_steps.py runs 100 starts one after another, and an agent's aligner learns the table
along them: a contender that starts badly on a new table shows little there. Here every start gets a freshly loaded
agent (and a new ``quadratic`` aligner), so each figure is what a lab sees on the first episode on its table: the
share of starts that reach P_goal 0.9 within that one episode and the median moves of those that did. Contenders:

* ``agent``: the agent as ``evaluate``/``compare``/``hold`` load it (``load_agent`` with the table).
* ``agent, saved aligner``: the same with its aligner's state from the checkpoint forced on, which ``load_agent``
  leaves out for a residual agent that learned on a family of tables (the state is of the last table drawn).
* ``agent, saved H``: the agent's new aligner with only the curvature H of the saved state (the mirrors' coupling
  as it learned it), nothing of where the last table's optimum was. (Its remembered episodes, from which H is
  identified again, would act only from a second episode on.)
* ``quadratic``, ``separable``: a new aligner, seeded by the start.

For the aligners it also counts the dithers they noted and broke, and, with ``--in-a-row N``, runs one aligner
through N starts one after another (``reset(seed=k)``, k = 0 … N−1), keeping what it learns, as on a table used
every day: the first-episode success and moves once it knows the table.

Tables (a), (b), (c) are lab_steps.py's, ``drifting`` and ``beam`` the examples of those names; ``--set-b``/``--set-c``
tell the table what it is told there (the mounts' play, ``aligner.play_steps``), for the aligners and the agent alike.
``--agent none`` measures the aligners alone. ``--smoke`` runs 2 starts on (a), and 3 in a row.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

TABLES = {
    "a": "examples/testbed-paper-noisy.toml",
    "b": "examples/testbed-coupled-rho9.toml",
    "c": "examples/testbed-harsh.toml",
    "drifting": "examples/testbed-drifting.toml",
    "beam": "examples/testbed-beam.toml",
}
ALIGNERS = ("quadratic", "separable")
#: Starts of this benchmark: reset(seed=FIRST_START + k), apart from lab_steps.py's deployment starts.
FIRST_START = 1000


def _first_episode(policy: Any, cfg: Any, start: int) -> tuple[bool, int, int]:
    from fibercouple.env import make_env
    from fibercouple.env.fiber_env import fiber_env
    from fibercouple.episodes.evaluation import evaluate_common_starts

    env = make_env(cfg)
    try:
        fiber_env(env).set_goal(cfg.env.p_goal)
        record = evaluate_common_starts(env, policy, 1, start, 1).tries[0]
    finally:
        env.close()
    aligner = getattr(getattr(policy, "residual", None), "aligner", policy)  # a residual agent's own aligner
    return bool(record.reached), int(record.steps_in_final_episode), len(getattr(aligner, "dithers", ()))


def _in_a_row(cfg: Any, method: str, starts: int) -> dict[str, float]:
    """One aligner through ``starts`` starts one after another, learning the table as it goes."""
    import numpy as np

    from fibercouple.aligners import make_aligner
    from fibercouple.env import make_env
    from fibercouple.env.fiber_env import fiber_env
    from fibercouple.episodes.evaluation import evaluate_common_starts

    env = make_env(cfg)
    aligner = make_aligner(cfg, np.random.default_rng(0), method)
    try:
        fiber_env(env).set_goal(cfg.env.p_goal)
        tries = evaluate_common_starts(env, aligner, starts, 0, 1).tries
    finally:
        env.close()
    return _figures([(bool(t.reached), int(t.steps_in_final_episode), 0) for t in tries]) | {
        "dithers": len(getattr(aligner, "dithers", ()))
    }


def _figures(runs: list[tuple[bool, int, int]]) -> dict[str, float]:
    import numpy as np

    steps = [s for reached, s, _ in runs if reached]
    return {
        "first_episode_success": sum(reached for reached, _, _ in runs) / len(runs),
        "steps_median": float(np.median(steps)) if steps else float("nan"),
        "steps_p90": float(np.percentile(steps, 90)) if steps else float("nan"),
        "dithers": sum(d for _, _, d in runs),
        "starts": len(runs),
    }


def contenders(agent: str, cfg: Any, start: int) -> dict[str, Any]:
    """Every contender, loaded afresh for this start."""
    import numpy as np

    from fibercouple.agents.checkpoint import PREFIX
    from fibercouple.agents.residual import ALIGNER_STATE_FILE, ResidualPolicy
    from fibercouple.agents.sources import RunRef, load_agent
    from fibercouple.aligners import make_aligner
    from fibercouple.aligners.align import load_state

    aligners = {name: make_aligner(cfg, np.random.default_rng(start), name) for name in ALIGNERS}
    if agent == "none":
        return aligners
    loaded = load_agent(agent, table=cfg)
    forced = load_agent(agent, table=cfg)
    out: dict[str, Any] = {"agent": loaded}
    if isinstance(forced, ResidualPolicy) and forced.step is not None:
        path = RunRef.parse(agent).path / "checkpoints" / f"{PREFIX}{forced.step:09d}" / ALIGNER_STATE_FILE
        load_state(forced.residual.aligner, path, f"{agent}:")
        out["agent, saved aligner"] = forced
        kept = load_agent(agent, table=cfg)
        assert isinstance(kept, ResidualPolicy)
        h = forced.residual.aligner.state_dict().get("h")
        if h is not None:  # the model's curvature only (the coupling it learned), nothing of a table's place
            kept.residual.aligner.h = np.array(h, dtype=np.float64)  # type: ignore[attr-defined]
            out["agent, saved H"] = kept
    return out | aligners


def main() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    from fibercouple.config import load_config

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--agent", default="pretrained", help="a run folder (RUN or RUN:STEP), a shipped agent, or none"
    )
    parser.add_argument("--in-a-row", type=int, default=0, metavar="N", help="also N starts in a row per aligner")
    parser.add_argument("--starts", type=int, default=40)
    parser.add_argument("--tables", nargs="*", default=list(TABLES), choices=list(TABLES))
    for key in ("b", "c"):
        parser.add_argument(f"--set-{key}", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/first_episode.json"))
    parser.add_argument("--smoke", action="store_true", help="2 starts on (a): that it runs")
    args = parser.parse_args()
    if args.smoke:
        args.starts, args.tables, args.in_a_row = 2, ["a"], 3
    told = {"b": args.set_b, "c": args.set_c}
    t0 = time.monotonic()
    results: dict[str, dict[str, Any]] = {}
    print(f"first episode at P_goal 0.9 from {args.starts} starts, each contender loaded afresh for each")
    for table in args.tables:
        cfg = load_config(TABLES[table], ["env.p_goal=0.9", *told.get(table, [])])
        outcomes: dict[str, list[tuple[bool, int, int]]] = {}
        for k in range(args.starts):
            start = FIRST_START + k
            for name, policy in contenders(args.agent, cfg, start).items():
                outcomes.setdefault(name, []).append(_first_episode(policy, cfg, start))
        results[table] = {}
        rows = {name: _figures(runs) for name, runs in outcomes.items()}
        if args.in_a_row:
            rows |= {f"{name}, {args.in_a_row} in a row": _in_a_row(cfg, name, args.in_a_row) for name in ALIGNERS}
        for name, f in rows.items():
            results[table][name] = f
            print(
                f"  ({table}) {name:<26} {f['first_episode_success']:6.0%}  median {f['steps_median']:4.1f}, "
                f"p90 {f['steps_p90']:4.1f} moves; {f['dithers']} dithers broken"
            )
    wall = time.monotonic() - t0
    print(f"wall time {wall / 60:.1f} min")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record = {"args": {k: str(v) for k, v in vars(args).items()}, "results": results, "wall_s": wall}
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
