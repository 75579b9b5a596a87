"""P1, the table steps to a deployable agent: every learner configuration, from scratch and after pre-training.

Usage: python benchmarks/lab_steps.py [--budget 20000] [--seeds 3] [--eval-every 500] [--tries 100] [--utd 8]
                                      [--pretrain-steps 20000] [--reuse-pretrained] [--contenders ...]
                                      [--tables a b c d e f g] [--defer RULE ...] [--jobs 2]
                                      [--stop-at-pass] [--smoke]
                                      [--out benchmarks/results/lab_steps.json]

Tables (f) and (g) (``TABLE_SETTINGS``) add mount cross-talk and direction-dependent steps, play untold.
``--defer agree q-filter off`` tests a residual agent under each deferring rule (``agent.residual_defer``).

The "table" is (a) the paper's testbed with its dead zones (N = 1) and 1 % meter noise, (b) the coupled testbed
of the aligners benchmark (|ρ| 0.9, backlash play), or (c) the harsh table (examples/testbed-harsh.toml: |ρ| 0.9,
backlash at N = 3, 5 % step loss, 1 % meter noise, a random-walk drift), (d) Picomotor mounts or (e) piezo-inertia
mounts (steps of unequal size, examples/testbed-picomotor.toml and testbed-inertia.toml); P_goal 0.9. Every step on
it counts (demonstrations included; the reset's moves are reported apart). Every ``--eval-every`` steps the
deterministic policy takes the deployment test on a separate env: the until-goal protocol at P_goal 0.9 from
``--tries`` seeded starts, and it passes when it reaches the goal within the first episode in ≥ 90 % of them. P1 is
the step count at the first pass ("> budget" when it never passes); every contender trains to the budget (unless
``--stop-at-pass``), so that the curve of first-episode success against table steps is whole. Training runs in
chunks of ``--eval-every`` steps, each resumed from the previous one's checkpoint, so the test always sees a saved
model.

Contenders: ``sac`` and ``crossq`` (the paper's, one update per step, from scratch); ``sac-droq-highutd``
(SAC with DroQ critics, LayerNorm and dropout 0.01, at ``--utd`` updates per step, from scratch); ``pretrained``
(the same after ``--pretrain-steps`` steps on the separable testbed with the paper's fitted widths, which is what
1-D scans give, under domain randomisation of the widths, the coupling, the amplitude, the noise and the offset;
fine-tuned with ``--init-from``); ``pretrained+prior`` (the same with 10 episodes of the quadratic aligner on the
table and the pre-training's replay buffer as prior data, half of every batch); ``residual`` (SAC correcting the
quadratic aligner's proposals, ``agent.residual = "quadratic"``, from zero: at step 0 it is the aligner) and
``residual-droq-highutd`` (the same with DroQ critics at ``--utd`` updates per step);
``shipped`` (the agent that comes with the package, zero-shot at step 0, then fine-tuned as ``train --init-from
pretrained`` does, with its defaults: critic warm-up, a slower actor) and ``shipped-plain`` (the same fine-tune with
Stable-Baselines3's own updates: no warm-up, the actor at the critics' rate). Beside
each deployed agent: the model-based aligners on the same starts. ``--smoke`` runs it in seconds (tiny networks,
40 steps, 3 tries), to check that it runs.
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing as mp
import os
import shutil
import time
from pathlib import Path
from typing import Any

TABLES = {
    "a": "examples/testbed-paper-noisy.toml",
    "b": "examples/testbed-coupled-rho9.toml",
    "c": "examples/testbed-harsh.toml",
    "d": "examples/testbed-picomotor.toml",
    "e": "examples/testbed-inertia.toml",
    "f": "examples/testbed-coupled-rho9.toml",
    "g": "examples/testbed-inertia.toml",
}
#: What tables (f) and (g) add to their file: kinds of table the shipped agent's family covers and the examples do
#: not show. (f): each mount's x and y cross-talk 0.1 over the coupled |ρ| 0.9 table (the precision Mᵀ Λ M with
#: M = 1 + 0.1 on each mount's off-diagonal, normalised to unit diagonal), play untold; (g): piezo-inertia steps whose
#: backward size differs by axis (0.8, 1.2, 0.85, 1.15 of a forward one) on a coupled |ρ| 0.6 table.
TABLE_SETTINGS: dict[str, list[str]] = {
    "f": [
        "testbed.precision=[[1.0, 0.19802, -0.9, -0.178218], [0.19802, 1.0, -0.178218, -0.9], "
        "[-0.9, -0.178218, 1.0, 0.19802], [-0.178218, -0.9, 0.19802, 1.0]]"
    ],
    "g": [
        "testbed.step_backward_ratio=[0.8, 1.2, 0.85, 1.15]",
        "testbed.precision=[[1.0, 0.0, -0.6, 0.0], [0.0, 1.0, 0.0, -0.6], [-0.6, 0.0, 1.0, 0.0], "
        "[0.0, -0.6, 0.0, 1.0]]",
    ],
}
COMMON = [
    "agent.algo='sac'",
    "agent.device='cpu'",
    "env.p_goal=0.9",
    "train.eval_every_steps=0",
    "train.tensorboard=false",
]
DROQ = ["agent.critic_layer_norm=true", "agent.critic_dropout=0.01"]
CONTENDERS: dict[str, list[str]] = {
    "sac": [],
    "crossq": ["agent.algo='crossq'"],
    "sac-droq-highutd": [*DROQ],
    "pretrained": [*DROQ],
    "pretrained+prior": [*DROQ, "train.prior_fraction=0.5"],
    "residual": ["agent.residual='quadratic'"],
    "residual-droq-highutd": ["agent.residual='quadratic'", *DROQ],
    "shipped": [],
    "shipped-plain": ["train.actor_warmup_updates=0", "train.actor_lr_factor=1"],
}
#: The smoke mode's settings: tiny networks, a few steps and tries; it checks that the benchmark runs, not learning.
SMOKE = ["agent.net_arch=[16]", "agent.hyperparameters={buffer_size=1000}"]
HIGH_UTD = ("sac-droq-highutd", "pretrained", "pretrained+prior", "residual-droq-highutd")
PRETRAIN = [
    *DROQ,
    "testbed.noise_factor=2",
    "testbed.meter_noise_relative=0.01",
    "testbed.randomize={width_scale=[0.8, 1.25], rho=[-0.9, 0.9], amplitude=[0.91, 0.94], "
    "noise_factor=[0.0, 2.0], offset_sigma=0.3}",
]
DEPLOY_SEED = 7_000_003


def _threads() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def _deployment_test(
    run: Path,
    table: str,
    tries: int,
    init: Path | None = None,
    settings: tuple[str, ...] = (),
    rules: tuple[str, ...] = (),
) -> dict[str, Any]:
    from fibercouple.agents.sources import load_agent
    from fibercouple.config import load_config
    from fibercouple.env import make_env
    from fibercouple.episodes.evaluation import evaluate_common_starts

    out: dict[str, Any] = {}
    for rule in rules or (None,):  # the deferring rules of a residual agent (--defer); the first is the figure
        defer = [] if rule is None else [f"agent.residual_defer='{rule}'"]
        conditions = load_config(table, ["env.p_goal=0.9", *settings, *defer])  # --set: what the table is told
        # A residual agent comes with its aligner; the mounts' play it follows is the table's (when the table says).
        agent = load_agent(str(init if init is not None else run), table=conditions)
        env = make_env(conditions)
        result = evaluate_common_starts(env, agent, tries, seed=DEPLOY_SEED, max_episodes_per_try=1)
        figures = _figures(result)
        out = out or dict(figures)
        if rule is not None:
            out.setdefault("by_rule", {})[rule] = figures
    return out


def _figures(result: Any) -> dict[str, float]:
    import numpy as np

    summary = result.summary()
    steps = [t.steps_in_final_episode for t in result.tries if t.reached]
    return {
        "first_episode_success": float(summary["first_episode_success"]),
        "steps_median": float(np.median(steps)) if steps else float("nan"),
        "steps_p75": float(np.percentile(steps, 75)) if steps else float("nan"),
        "deferred": summary.get("deferred"),
    }


def pretrain(job: tuple[int, int, str, bool]) -> str:
    _threads()
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import load_config

    seed, steps, root, reuse = job
    run = Path(root) / f"pretrain-seed{seed}"
    if reuse and (run / "checkpoints" / f"step_{steps:09d}" / "meta.json").is_file():
        return str(run)  # a finished pre-training of an earlier call
    shutil.rmtree(run, ignore_errors=True)
    cfg = load_config(None, [*COMMON, *PRETRAIN, f"seed={seed}", f"train.total_steps={steps}"])
    train(cfg, run, reporter=Reporter(steps, stream=io.StringIO(), live=False))
    return str(run)


def contend(job: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    _threads()

    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import load_config
    from fibercouple.errors import RunAbortedError
    from fibercouple.store.run_dir import RunDir
    from fibercouple.store.steplog import StepLog

    table_key, name, seed, opt = job
    table = TABLES[table_key]
    told = [*TABLE_SETTINGS.get(table_key, []), *opt["set"]]
    rules = tuple(opt["defer"])
    root = Path(opt["root"])
    run = root / f"{table_key}-{name}{opt['tag']}-seed{seed}"
    shutil.rmtree(run, ignore_errors=True)
    pre = Path(opt["pretrained"][seed]) if name.startswith("pretrained") else None
    base = None
    if name.startswith("shipped"):  # the agent of the package, fine-tuned as train --init-from does
        from fibercouple.agents.sources import RunRef
        from fibercouple.agents.transfer import fine_tune_base

        pre = Path(opt["shipped"]) if opt["shipped"] else RunRef.parse("pretrained").path
        base = fine_tune_base(str(pre))
    extra = [*COMMON, *CONTENDERS[name], f"seed={seed}", f"train.checkpoint_every_steps={opt['eval_every']}"]
    extra += (SMOKE if opt["smoke"] else []) + told
    if name in HIGH_UTD:
        extra.append(f"train.updates_per_step={opt['utd']}")
    if name == "pretrained+prior":
        extra.append(f"train.prior=['quadratic:10', '{pre}']")
    history: list[dict[str, Any]] = []
    t0 = time.monotonic()
    p1: int | None = None
    if pre is not None:
        test = _deployment_test(run, table, opt["tries"], init=pre, settings=tuple(told), rules=rules)
        history.append({"step": 0, **test})
        if test["first_episode_success"] >= 0.9 and name in ("pretrained", "shipped", "shipped-plain"):
            p1 = 0
    step = 0
    aborted = None
    while (p1 is None or opt["curve"]) and step < opt["budget"]:
        step = min(opt["budget"], step + opt["eval_every"])
        cfg = load_config(table, [*extra, f"train.total_steps={step}"], base)
        quiet = Reporter(step, stream=io.StringIO(), live=False)
        try:
            if not (run / "config.toml").is_file():
                train(cfg, run, init_from=None if pre is None else str(pre), reporter=quiet)
            else:
                train(RunDir.open(run).config([f"train.total_steps={step}"]), run, resume=True, reporter=quiet)
        except RunAbortedError as err:  # the table lost (a reset found no light): the curve ends there, said so
            aborted = f"at step {step}: {err}"
            break
        done = int(StepLog(run / "steps.sqlite").query("SELECT MAX(step) FROM steps")[0][0] or step)
        test = _deployment_test(run, table, opt["tries"], settings=tuple(told), rules=rules)
        history.append({"step": done, **test})
        if test["first_episode_success"] >= 0.9 and p1 is None:
            p1 = done
        step = max(step, done)
    reset_moves = 0
    if (run / "steps.sqlite").is_file():
        reset_moves = int(StepLog(run / "steps.sqlite").query("SELECT SUM(reset_moves) FROM episodes")[0][0] or 0)
    return {
        "table": table_key,
        "contender": name,
        "seed": seed,
        "p1": p1,
        "budget": opt["budget"],
        "reset_moves": reset_moves,
        "history": history,
        "deployed": history[-1] if history else None,
        "aborted": aborted,
        "wall_s": time.monotonic() - t0,
    }


def aligner_figures(table_key: str, tries: int, settings: list[str]) -> dict[str, dict[str, float]]:
    """The model-based aligners on the deployment test's starts; with ``settings`` (``--set``) also under those."""
    import numpy as np

    from fibercouple.aligners import make_aligner
    from fibercouple.config import load_config
    from fibercouple.env import make_env
    from fibercouple.episodes.evaluation import evaluate_common_starts

    out = {}
    own = TABLE_SETTINGS.get(table_key, [])
    for label, extra in (("", []), (" --set", settings)) if settings else (("", []),):
        cfg = load_config(TABLES[table_key], ["env.p_goal=0.9", *own, *extra])
        for method in ("quadratic", "separable"):
            aligner = make_aligner(cfg, np.random.default_rng(0), method)
            result = evaluate_common_starts(make_env(cfg), aligner, tries, seed=DEPLOY_SEED)
            out[method + label] = _figures(result)
    return out


def _print_curves(results: list[dict[str, Any]], tables: list[str], contenders: list[str]) -> None:
    """First-episode success at each test, median over seeds [min – max], per table and contender."""
    import numpy as np

    print("first-episode success at P_goal 0.9 by table steps: median over seeds [min – max]")
    for t in tables:
        for c in contenders:
            rows = [r for r in results if r["table"] == t and r["contender"] == c]
            steps = sorted({h["step"] for r in rows for h in r["history"]})
            cells = []
            for step in steps:
                values = [h["first_episode_success"] for r in rows for h in r["history"] if h["step"] == step]
                cells.append(f"{step}: {np.median(values):.0%} [{min(values):.0%}–{max(values):.0%}]")
            print(f"  {t} {c}: " + ", ".join(cells))
            for r in rows:
                if r.get("aborted"):
                    print(f"    seed {r['seed']} aborted {r['aborted'][:160]}")


def main() -> None:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--tries", type=int, default=100)
    parser.add_argument("--pretrain-steps", type=int, default=20_000)
    parser.add_argument("--contenders", nargs="*", default=list(CONTENDERS), choices=list(CONTENDERS))
    parser.add_argument("--tables", nargs="*", default=list(TABLES), choices=list(TABLES))
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--utd", type=int, default=8, help="updates per step of the high-UTD contenders")
    parser.add_argument("--reuse-pretrained", action="store_true", help="keep finished pre-trainings in --root")
    parser.add_argument("--jobs", type=int, default=2, help="training processes at a time (≤ the cores)")
    parser.add_argument("--root", type=Path, default=Path("benchmarks/results/lab-steps-runs"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/lab_steps.json"))
    parser.add_argument("--stop-at-pass", action="store_true", help="end a contender at its first pass (no curve)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting for every run, its deployment tests and the aligners beside them (e.g. aligner.play_steps)",
    )
    parser.add_argument("--shipped", type=Path, default=None, help="the shipped agent (default: the package's)")
    parser.add_argument(
        "--defer",
        nargs="*",
        default=[],
        choices=["agree", "q-filter", "off"],
        help="residual agents: test under each deferring rule (agent.residual_defer); the first one is the figure",
    )
    parser.add_argument("--tag", default="", help="appended to the run folders' names (with --set)")
    parser.add_argument("--smoke", action="store_true", help="seconds: tiny networks, 40 steps, 3 tries, one seed")
    args = parser.parse_args()
    if args.smoke:
        args.budget, args.eval_every, args.tries, args.seeds, args.jobs = 40, 20, 3, 1, 1
        args.pretrain_steps = 40
    args.root.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    ctx = mp.get_context("spawn")
    pretrained: dict[int, str] = {}
    with ctx.Pool(args.jobs) as pool:
        if any(c.startswith("pretrained") for c in args.contenders):
            jobs_pre = [(s, args.pretrain_steps, str(args.root), args.reuse_pretrained) for s in seeds]
            runs = pool.map(pretrain, jobs_pre)
            pretrained = dict(zip(seeds, runs, strict=True))
        opt = {
            "root": str(args.root),
            "budget": args.budget,
            "eval_every": args.eval_every,
            "tries": args.tries,
            "utd": args.utd,
            "pretrained": pretrained,
            "smoke": args.smoke,
            "set": list(args.set),
            "tag": args.tag,
            "shipped": str(args.shipped) if args.shipped else "",
            "curve": not args.stop_at_pass,
            "defer": list(args.defer),
        }
        jobs = [(t, c, s, opt) for t in args.tables for c in args.contenders for s in seeds]
        results = pool.map(contend, jobs, chunksize=1)
    aligners = {t: aligner_figures(t, args.tries, list(args.set)) for t in args.tables}
    _print_curves(results, args.tables, args.contenders)
    print(f"P1: table steps to first-episode success ≥ 90 % at P_goal 0.9 ({args.tries} tries), budget {args.budget}")
    print(f"{'table':<6} {'contender':<18} {'P1 median':>10} {'range':>16} {'1st ep.':>8} {'steps med':>9} {'p75':>5}")
    for t in args.tables:
        for c in args.contenders:
            rows = [r for r in results if r["table"] == t and r["contender"] == c]
            p1 = [r["p1"] if r["p1"] is not None else np.inf for r in rows]
            median = np.median(p1)
            text = lambda v: f"> {args.budget}" if not np.isfinite(v) else f"{v:.0f}"  # noqa: E731
            deployed = [r["deployed"] for r in rows if r["deployed"]]
            first = np.median([d["first_episode_success"] for d in deployed]) if deployed else np.nan
            steps = np.median([d["steps_median"] for d in deployed]) if deployed else np.nan
            p75 = np.median([d["steps_p75"] for d in deployed]) if deployed else np.nan
            spread = f"{text(min(p1))} – {text(max(p1))}"
            print(f"{t:<6} {c:<18} {text(median):>10} {spread:>16} {first:>8.0%} {steps:>9.1f} {p75:>5.1f}")
            for rule in args.defer:  # every rule at the last test, median over the seeds [range]
                figs = [d["by_rule"][rule] for d in deployed if rule in d.get("by_rule", {})]
                if figs:
                    success = [f["first_episode_success"] for f in figs]
                    share = np.median([f["deferred"] or 0 for f in figs])
                    print(
                        f"{t:<6} {'  ' + rule:<18} {'':>10} {f'[{min(success):.0%}–{max(success):.0%}]':>16} "
                        f"{np.median(success):>8.0%} {np.median([f['steps_median'] for f in figs]):>9.1f} "
                        f"{np.median([f['steps_p75'] for f in figs]):>5.1f}  deferred {share:.0%}"
                    )
        for method, fig in aligners[t].items():
            print(
                f"{t:<6} {'aligner ' + method:<18} {'0':>10} {'':>16} {fig['first_episode_success']:>8.0%} "
                f"{fig['steps_median']:>9.1f} {fig['steps_p75']:>5.1f}"
            )
    wall = time.monotonic() - t0
    print(f"wall time {wall / 60:.1f} min")
    args.out.write_text(
        json.dumps(
            {
                "args": {k: str(v) for k, v in vars(args).items()},
                "results": results,
                "aligners": aligners,
                "wall_s": wall,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
