"""The agent and deploy stages: an agent for this table (optional), and the deployment test on the table.

The deployment test is the project's: the until-goal protocol at ``env.p_goal`` from ``--tries`` starts on the table,
passed when the goal is reached within the first episode so often that the 95 % Wilson interval of that share lies
at or above :data:`PASS_FIRST_EPISODE` (with the default 30 tries: 28 of 30 or more; 10 of 10 would not say it).
The agent stage starts from the shipped agent (``--agent pretrained``) or pre-trains a residual agent of the named
algorithm over the ``quadratic`` aligner on this table's calibrated testbed, randomised around it; then it
fine-tunes on the table in chunks of ``--chunk-steps``, testing after each, until the test passes or
``--table-steps`` are spent. Every chunk resumes the run from its checkpoint, so a stopped stage continues where it
stopped.
"""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np

from fibercouple.agents.progress import Reporter
from fibercouple.agents.registry import ALGORITHMS
from fibercouple.agents.sources import load_agent_under_test
from fibercouple.agents.train import train
from fibercouple.agents.transfer import fine_tune_base
from fibercouple.aligners import make_aligner
from fibercouple.aligners.align import load_state, save_state
from fibercouple.commission.context import CommissionError, StageContext
from fibercouple.commission.measure import ALIGNER_STATE
from fibercouple.commission.testbed import TABLE_FILE, TESTBED_FILE
from fibercouple.config import Config, load_config
from fibercouple.env import make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.episodes import Policy
from fibercouple.episodes.evaluation import evaluate_until_goal, wilson_interval
from fibercouple.store import layout
from fibercouple.store.run_dir import RunDir

#: The deployment test passes when the 95 % lower bound of its first-episode success is at or above this.
PASS_FIRST_EPISODE = 0.75
#: Episodes of one try of the deployment test before it counts as not reached.
EPISODES_PER_TRY = 10
#: The algorithms the agent stage can pre-train (residual over quadratic), besides the shipped agent.
PRETRAIN_ALGOS = tuple(name for name, spec in ALGORITHMS.items() if spec.in_commission)
#: The family a pre-training randomises over, around this table's calibration.
RANDOMIZE_AROUND_TABLE = {
    "width_scale": [0.8, 1.25],
    "meter_noise": [0.0, 0.02],
    "offset_sigma": 0.3,
}


def check_agent_name(name: str) -> str:
    """``name`` if the agent stage knows it: none, pretrained or an algorithm it can pre-train."""
    if name not in ("none", "pretrained", *PRETRAIN_ALGOS):
        raise CommissionError(f"--agent {name!r}: expected none, pretrained or one of {', '.join(PRETRAIN_ALGOS)}")
    return name


def table_config(ctx: StageContext) -> Config:
    """This table's configuration as the testbed stage wrote it (the goal of this command on top)."""
    return load_config(ctx.folder.path / TABLE_FILE, [f"env.p_goal={ctx.cfg.env.p_goal!r}"])


def _test(ctx: StageContext, cfg: Config, policy: Policy) -> dict[str, Any]:
    """The deployment test of ``policy`` on the table of ``cfg``."""
    env = make_env(cfg, on_event=ctx.bench_event)
    bench: Any = fiber_env(env).guard.bench
    try:
        result = evaluate_until_goal(env, policy, ctx.options.tries, EPISODES_PER_TRY)
    finally:
        ctx.table_s += bench.time_s() - bench.laser.paused_s
        env.close()
    summary = result.summary()
    tries = len(result.tries)
    firsts = sum(t.reached and t.resets == 0 for t in result.tries)
    low, high = wilson_interval(firsts, tries)
    summary["first_episode"] = {"successes": firsts, "tries": tries, "low95": low, "high95": high}
    summary["passed"] = low >= PASS_FIRST_EPISODE
    # A row per move, and one per reset (the first of each try and each one after); the resets' own moves aside.
    summary["moves"] = len(result.rows) - sum(1 + t.resets for t in result.tries)
    ctx.moves += summary["moves"]
    ctx.echo(
        f"  {policy.name}: reached {summary['reached']:.0%}, first episode {firsts}/{tries} (95 % interval "
        f"{low:.0%}–{high:.0%}), median steps {summary['steps_to_goal']['median']:.0f} — "
        f"{'passed' if summary['passed'] else 'not passed'} (lower bound ≥ {PASS_FIRST_EPISODE:.0%})"
    )
    return summary


def deploy(ctx: StageContext) -> dict[str, Any]:
    """The deployment test of the aligner (its state from the couple stage) and, if trained, the agent."""
    cfg = table_config(ctx)
    aligner = make_aligner(cfg, np.random.default_rng(cfg.seed), "quadratic")
    state = ctx.folder.path / ALIGNER_STATE
    load_state(aligner, state, "the couple stage's aligner state")
    contenders: dict[str, Any] = {"quadratic": _test(ctx, cfg, aligner)}
    save_state(aligner, state)  # what it learned during the test is kept for later commands
    agent = ctx.folder.results("agent").get("agent")
    if agent:
        loaded, conditions = load_agent_under_test(agent, ctx.folder.path / TABLE_FILE)
        contenders[agent] = _test(ctx, conditions, loaded)
    chosen = max(contenders, key=lambda k: (contenders[k]["first_episode_success"], k == "quadratic"))
    return {"tries": ctx.options.tries, "contenders": contenders, "chosen": chosen}


def agent(ctx: StageContext) -> dict[str, Any]:
    """See the module docstring; ``--agent none`` skips it."""
    name = check_agent_name(ctx.options.agent)
    if name == "none":
        ctx.echo("  no agent asked for (--agent none): the aligner is the coupler")
        return {"agent": None}
    results: dict[str, Any] = ctx.folder.stages["agent"].results
    if results.get("name") != name:  # another agent than the stopped stage's: its own folders, its own tests
        results.clear()
        results["name"] = name
    start = "pretrained" if name == "pretrained" else _pretrain(ctx, name)
    run = ctx.folder.path / "agent" / name / "fine-tune"
    tests: list[dict[str, Any]] = results.setdefault("tests", [])
    if not tests:
        loaded, cfg = load_agent_under_test(start, ctx.folder.path / TABLE_FILE, [f"env.p_goal={ctx.cfg.env.p_goal!r}"])
        tests.append({"table_steps": 0, **_test(ctx, cfg, loaded)})
        ctx.folder.save()
        if tests[-1]["passed"]:
            return {**results, "agent": start, "table_steps": 0, "passed": True}
    base = fine_tune_base(start)
    steps = tests[-1]["table_steps"]
    while steps < ctx.options.table_steps:
        steps = min(ctx.options.table_steps, steps + ctx.options.chunk_steps)
        quiet = Reporter(steps, stream=io.StringIO(), live=False)
        ctx.echo(f"  fine-tuning on the table to {steps} steps")
        began = time.monotonic()
        if (run / layout.CONFIG).is_file():
            train(RunDir.open(run).config([f"train.total_steps={steps}"]), run, resume=True, reporter=quiet)
        else:
            extra = [f"train.total_steps={steps}", f"env.p_goal={ctx.cfg.env.p_goal!r}",
                     f"train.checkpoint_every_steps={ctx.options.chunk_steps}"]  # fmt: skip
            cfg = load_config(ctx.folder.path / TABLE_FILE, extra, base)
            train(cfg, run, init_from=start, reporter=quiet)
        ctx.table_s += time.monotonic() - began  # the training holds the table from its start to its end
        ctx.moves += ctx.options.chunk_steps
        loaded, cfg = load_agent_under_test(str(run), ctx.folder.path / TABLE_FILE)
        tests.append({"table_steps": steps, **_test(ctx, cfg, loaded)})
        ctx.folder.save()
        if tests[-1]["passed"]:
            break
    return {**results, "agent": str(run), "table_steps": steps, "passed": bool(tests[-1]["passed"])}


def _pretrain(ctx: StageContext, algo: str) -> str:
    """A residual agent of ``algo`` over quadratic, trained on this table's testbed randomised around it."""
    run = ctx.folder.path / "agent" / algo / "pretrain"
    steps = ctx.options.pretrain_steps
    quiet = Reporter(steps, stream=io.StringIO(), live=False)
    ctx.echo(f"  pre-training {algo} (residual over quadratic) on {TESTBED_FILE} for {steps} steps")
    if (run / layout.CONFIG).is_file():
        train(RunDir.open(run).config([f"train.total_steps={steps}"]), run, resume=True, reporter=quiet)
    else:
        extra = [f"agent.algo={algo!r}", "agent.residual='quadratic'", f"train.total_steps={steps}"]
        extra += [f"testbed.randomize.{k}={v!r}" for k, v in RANDOMIZE_AROUND_TABLE.items()]
        cfg = load_config(ctx.folder.path / TESTBED_FILE, [*extra, f"env.p_goal={ctx.cfg.env.p_goal!r}"])
        train(cfg, run, reporter=quiet)
    return str(run)
