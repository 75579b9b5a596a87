"""``fibercouple commission``: from a new table to held coupling in one command, resumable stage by stage."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from fibercouple.agents.registry import algorithm_names
from fibercouple.cli.common import (
    AlertAfterOption,
    AlertOption,
    ConfigOption,
    GoalOption,
    SetOption,
    alerter,
    fail,
    settings,
    stopped_by,
)


def commission(
    config: ConfigOption = None,
    set_: SetOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="The commissioning folder (default: commission/<date>).", metavar="DIR"),
    ] = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask before the scans and the play.")] = False,
    start: Annotated[
        str | None, typer.Option("--from", help="Run this stage and every one after it again.", metavar="STAGE")
    ] = None,
    until: Annotated[str | None, typer.Option(help="Stop after this stage.", metavar="STAGE")] = None,
    redo: Annotated[
        str | None,
        typer.Option(help="Run this stage again, then the ones that have not finished.", metavar="STAGE"),
    ] = None,
    goal: GoalOption = None,
    wiggle: Annotated[int, typer.Option(min=1, help="Steps of the check's wiggle per axis.", metavar="N")] = 2000,
    scan_range: Annotated[int, typer.Option(min=1, help="Width of each scan (steps).", metavar="N")] = 150_000,
    scan_points: Annotated[int, typer.Option(min=5, help="Points of each scan.", metavar="N")] = 41,
    play_repeats: Annotated[int, typer.Option(min=1, help="Dead-zone measurements per axis.", metavar="N")] = 20,
    play_far: Annotated[
        int, typer.Option(min=1, help="How far the dead-zone procedure moves out first (steps).", metavar="N")
    ] = 20_000,
    tries: Annotated[
        int,
        typer.Option(
            min=1,
            help="Starts of the deployment test; passed when 95 % sure of ≥ 75 % first-episode success (30: at most "
            "2 misses).",
            metavar="N",
        ),
    ] = 30,
    agent: Annotated[
        str,
        typer.Option(
            help=f"none, pretrained (the shipped agent) or {algorithm_names(commission_only=True)} (pre-trained on "
            "the calibrated testbed), fine-tuned on the table until the deployment test passes.",
            metavar="NAME",
        ),
    ] = "none",
    table_steps: Annotated[
        int, typer.Option(min=1, help="The agent's budget of fine-tuning steps on the table.", metavar="N")
    ] = 2000,
    chunk_steps: Annotated[
        int, typer.Option(min=1, help="Fine-tuning steps between two deployment tests.", metavar="N")
    ] = 250,
    pretrain_steps: Annotated[
        int, typer.Option(min=1, help="Steps of pre-training on the calibrated testbed (--agent ALGO).", metavar="N")
    ] = 20_000,
    alert: AlertOption = None,
    alert_after: AlertAfterOption = None,
) -> None:
    """Commission a table: check, first light, scans, play, couple, testbed, agent, deploy test, report.

    Each stage writes into the folder and records that it finished; Ctrl-C, a crash or a fault stops every axis,
    and the same command continues at the stage it stopped on. The scans and the play print their plan and ask
    first (--yes does not ask). The folder ends with my-table.toml (the table's configuration for every later
    command), testbed.toml (its virtual testbed), aligner.json, report.md and report.html.
    """
    from fibercouple.commission import CommissionError, CommissionOptions
    from fibercouple.commission import commission as run_commission

    cfg = settings(config, set_, {"env.p_goal": goal})
    folder = out or Path("commission") / time.strftime("%Y-%m-%d")
    alerts = alerter(alert, alert_after, f"commission {folder}")
    try:
        options = CommissionOptions(
            wiggle_steps=wiggle, scan_range_steps=scan_range, scan_points=scan_points, play_repeats=play_repeats,
            play_far_steps=play_far, tries=tries, agent=agent, table_steps=table_steps, chunk_steps=chunk_steps,
            pretrain_steps=pretrain_steps, yes=yes,
        )  # fmt: skip
    except CommissionError as err:
        fail(str(err))
    try:
        done = run_commission(
            cfg, folder, options, echo=typer.echo, confirm=lambda q: typer.confirm(q, default=False), start=start,
            until=until, redo=redo, config_file=str(config) if config else "", alerter=alerts,
        )  # fmt: skip
    except KeyboardInterrupt:
        fail(
            f"commission stopped by {stopped_by()}: every axis was stopped; what was measured is in {folder}, and the "
            "same command continues at the stage it stopped on",
            code=130,
        )
    report = done.path / "report.html"
    if report.is_file() and done.done("report"):
        typer.echo(f"commissioned: {done.path / 'my-table.toml'}; the report: {report}")


__all__ = ["commission"]
