"""Commands of trained agents: ``train``, ``evaluate``, ``compare`` and ``plot``."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer

from fibercouple.agents.registry import algorithm_names
from fibercouple.cli.common import (
    AlertAfterOption,
    AlertOption,
    ConfigOption,
    GoalOption,
    SeedOption,
    SetOption,
    StrictOption,
    alerter,
    echo_event,
    fail,
    overrides,
    settings,
    stopped_by,
)

PROTOCOLS = ("episodes", "until-goal", "shift")


def train(
    config: ConfigOption = None,
    set_: SetOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "--run-dir", help="Run folder (default: runs/<algo>-<time>).", metavar="DIR"),
    ] = None,
    algo: Annotated[str | None, typer.Option(help=f"{algorithm_names()}.", metavar="NAME")] = None,
    steps: Annotated[
        int | None, typer.Option(min=1, help="Total training steps (train.total_steps).", metavar="N")
    ] = None,
    goal: GoalOption = None,
    seed: SeedOption = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue the run in this folder from its last checkpoint.", metavar="RUN")
    ] = None,
    init_from: Annotated[
        str | None,
        typer.Option(
            help="Start from the model of another run (RUN or RUN:STEP) or of the shipped agent (pretrained); its "
            "\\[agent] settings and what it observes come along unless --config, --set or --algo say otherwise.",
            metavar="RUN",
        ),
    ] = None,
    init_replay: Annotated[
        bool, typer.Option("--init-replay", help="With --init-from: also take its replay buffer.")
    ] = (False),
    demos: Annotated[
        str | None,
        typer.Option(
            help="First fill the replay buffer (train.demos): NAME:EPISODES of an aligner, or RUN[:STEP], another "
            "run's transitions.",
            metavar="SOURCE",
        ),
    ] = None,
    alert: AlertOption = None,
    alert_after: AlertAfterOption = None,
) -> None:
    """Train an agent; checkpoints let it continue after Ctrl-C or a crash (--resume)."""
    from fibercouple.agents.train import train as run_training
    from fibercouple.errors import FiberCoupleError
    from fibercouple.store.run_dir import RunDir

    flags = {"agent.algo": algo, "env.p_goal": goal, "train.demos": demos}
    alerts = alerter(alert, alert_after, f"train {resume or out or 'runs/'}")
    try:
        if resume is not None:
            if config is not None or set_ or any(v is not None for v in (algo, goal, seed, init_from, demos)):
                fail(
                    "--resume continues a run with its own saved settings (its demonstrations too); only --steps may "
                    "change"
                )
            cfg = RunDir.open(resume).config(overrides(None, {"train.total_steps": steps}))
            result = run_training(cfg, resume, resume=True, on_event=alerts.bench_event)
        else:
            base = None
            if init_from is not None:  # the agent (algorithm, networks, residual) of the run it starts from
                from fibercouple.agents.transfer import fine_tune_base

                base = fine_tune_base(init_from)
            cfg = settings(config, set_, {**flags, "train.total_steps": steps, "seed": seed}, base)
            result = run_training(cfg, out, init_from=init_from, init_replay=init_replay, on_event=alerts.bench_event)
    except FiberCoupleError as err:
        alerts.send("fault", f"the training stopped: {err}")
        raise
    finally:
        alerts.close()  # a laser pause that outlasts the training raises nothing more
    if not result.interrupted:
        alerts.send(
            "finished", f"the training of {result.run_dir} ended after {result.steps} steps", steps=result.steps
        )
        typer.echo(
            f"done: {result.steps} steps in {result.run_dir}; evaluate with: fibercouple evaluate {result.run_dir}"
        )
    else:
        raise typer.Exit(143 if result.stopped_by == "SIGTERM" else 130)


def evaluate(
    run: Annotated[
        str, typer.Argument(help="The run: RUN or RUN:STEP (default: its newest checkpoint).", metavar="RUN")
    ],
    protocol: Annotated[
        str, typer.Option(help="episodes, until-goal (the paper's lab test) or shift.", metavar="|".join(PROTOCOLS))
    ] = "until-goal",
    step: Annotated[int | None, typer.Option(help="Checkpoint step (or RUN:STEP).", metavar="N")] = None,
    tries: Annotated[int, typer.Option(min=1, help="until-goal: number of tries.", metavar="N")] = 100,
    episodes: Annotated[int, typer.Option(min=1, help="episodes/shift: episodes (per k for shift).", metavar="N")] = (
        100
    ),
    stochastic: Annotated[
        bool, typer.Option("--stochastic", help="Sample actions instead of the deterministic policy.")
    ] = False,
    goal: GoalOption = None,
    seed: SeedOption = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="The test conditions as a TOML file (default: the run's own).", metavar="FILE"
        ),
    ] = None,
    set_: SetOption = None,
    strict: StrictOption = False,
) -> None:
    """Test a trained agent with one of the paper's protocols; results go to RUN/evaluations/."""
    from fibercouple.agents.reports import evaluate_run
    from fibercouple.agents.sources import RunRef

    ref = RunRef.parse(run)
    if step is not None and ref.step is not None:
        fail(f"the step is given twice: {run} and --step {step}; give one")
    try:
        report = evaluate_run(
            ref.path,
            protocol,
            step=step if step is not None else ref.step,
            tries=tries,
            episodes=episodes,
            deterministic=not stochastic,
            seed=seed,
            config=config,
            overrides=overrides(set_, {"env.p_goal": goal}),
            on_event=echo_event,
            strict=strict,
        )
    except KeyboardInterrupt:
        fail(
            f"stopped by {stopped_by()} before the evaluation ended; nothing was written (a move in flight was "
            "stopped)",
            130,
        )
    typer.echo(report.table)
    typer.echo("written: " + ", ".join(str(f) for f in report.files))


def compare(
    runs: Annotated[
        list[str] | None, typer.Argument(help="Trained agents: RUN or RUN:STEP (default: newest).", metavar="RUN...")
    ] = None,
    aligners: Annotated[
        str | None,
        typer.Option(help="Aligners to compare, comma-separated, e.g. hill,separable,quadratic.", metavar="A,B"),
    ] = None,
    protocol: Annotated[
        str,
        typer.Option(
            help="until-goal (episodes until the goal) or episodes (one per start).", metavar="until-goal|episodes"
        ),
    ] = "until-goal",
    tries: Annotated[int, typer.Option(min=1, help="Starts (until-goal tries, or episodes).", metavar="N")] = 100,
    goal: GoalOption = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the starts: start k is reset(seed=SEED + k).")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Folder of the results (default: runs/compare-<time>).", metavar="DIR")
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="The test conditions as a TOML file (default: the first run's own, or the defaults).",
            metavar="FILE",
        ),
    ] = None,
    set_: SetOption = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="On the table: do not ask before moving the mirrors.")] = (
        False
    ),
    strict: StrictOption = False,
) -> None:
    """Compare trained agents and aligners on identical starts: one table, compare.json, a CSV each and a plot.

    The test conditions are --config (with --set), or the first run's configuration when --config is not given.
    """
    from fibercouple.agents.sources import load_agent, load_agent_under_test, load_aligner
    from fibercouple.episodes import Policy
    from fibercouple.studies import compare as run_comparison

    runs = list(runs or [])
    extra = overrides(set_, {"env.p_goal": goal})
    agents = []
    if runs:  # the first run's observation settings; the rest of the test conditions are --config's (or its own)
        first, cfg = load_agent_under_test(runs[0], config, extra, strict=strict)
        agents = [first, *(load_agent(text, strict=strict, table=cfg) for text in runs[1:])]
    else:
        cfg = settings(config, extra)
    names = [n.strip() for n in (aligners or "").split(",") if n.strip()]
    for agent in agents:
        for note in agent.notes:
            typer.echo(f"warning: {note}")
    contenders: list[Policy] = list(agents)
    contenders += [load_aligner(name, cfg) for name in names]
    if cfg.bench.kind == "lab" and not yes:
        typer.confirm(
            f"compare moves the mirrors of the table for {len(contenders)} × {tries} tries; go on?", abort=True
        )
    folder = out or Path("runs") / f"compare-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    try:
        result = run_comparison(
            cfg,
            contenders,
            folder,
            protocol=protocol,
            tries=tries,
            seed=seed,
            on_event=echo_event,
            progress=typer.echo,
        )
    except KeyboardInterrupt:
        fail(f"compare stopped by {stopped_by()} before it ended; a move in flight was stopped", code=130)
    typer.echo(result.table)
    typer.echo("written: " + ", ".join(str(f) for f in result.files))


def plot(
    paths: Annotated[list[Path], typer.Argument(help="Run folders or study folders.", metavar="FOLDER...")],
    out: Annotated[Path, typer.Option(help="The PNG to write.", metavar="FILE")] = Path("learning-curves.png"),
) -> None:
    """Learning curves in the paper's metric (normalised return, ewm-smoothed, ± 2σ over seeds) of runs or studies."""
    from fibercouple.studies.report import plot_paths

    typer.echo(f"written: {plot_paths(paths, out)}")
