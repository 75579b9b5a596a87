"""``fibercouple study``: the paper's studies (and your own), run and reported."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fibercouple.cli.common import SetOption, fail, sub_app

study_app = sub_app("The paper's studies (and your own): grids of settings × seeds, run and reported.")

StudyArgument = Annotated[str, typer.Argument(help="A shipped study's name or a study TOML file.", metavar="STUDY")]
FolderArgument = Annotated[Path, typer.Argument(help="The study folder.", metavar="FOLDER")]
SCALES = "full|reduced|smoke"


@study_app.command("list")
def study_list() -> None:
    """The studies shipped with fibercouple, with their runs at each scale."""
    from fibercouple.studies.spec import catalog_names, load_study, plan_runs

    for name in catalog_names():
        spec = load_study(name)
        counts = "/".join(str(len(plan_runs(spec, scale).runs)) for scale in ("full", "reduced", "smoke"))
        typer.echo(f"{name:<28} {counts:>11} runs  {spec.title}")
    typer.echo("(runs at the full / reduced / smoke scale; `fibercouple study show NAME` for the details)")


@study_app.command("show")
def study_show(
    study: StudyArgument,
    scale: Annotated[str, typer.Option(help="full, reduced or smoke.", metavar=SCALES)] = "full",
    set_: SetOption = None,
) -> None:
    """What a study varies and fixes, where it differs from the authors' code, and its runs at a scale."""
    from fibercouple.studies.report import describe_study

    typer.echo(describe_study(study, _scale(scale), list(set_ or [])))


@study_app.command("run")
def study_run(
    study: StudyArgument,
    scale: Annotated[str, typer.Option(help="full (the paper's), reduced or smoke.", metavar=SCALES)] = "full",
    executor: Annotated[str, typer.Option(help="local (a process pool) or ray.", metavar="local|ray")] = "local",
    jobs: Annotated[int | None, typer.Option(min=1, help="Runs at a time (default: the cores).", metavar="N")] = None,
    out: Annotated[
        Path | None, typer.Option(help="The study folder (default: studies/<name>-<scale>).", metavar="DIR")
    ] = None,
    set_: SetOption = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="Every run starts from this config file (a cavity, your table's testbed).",
            metavar="FILE",
        ),
    ] = None,
    report: Annotated[bool, typer.Option(help="Write the report when every run is done.")] = True,
    yes: Annotated[
        bool, typer.Option("--yes", "-y", help="Start a full-scale study without asking (its cost is still shown).")
    ] = False,
) -> None:
    """Run every run of a study that is not done yet (again on the same folder: finish or resume it).

    Before a full-scale study of more than a core-hour it shows the runs and the core-hours they take, and asks
    (--yes does not ask; without a terminal, --yes is needed).
    """
    import os
    import sys

    from fibercouple.studies.estimate import CONFIRM_ABOVE_CORE_HOURS, estimate
    from fibercouple.studies.runner import open_study, run_status, run_study
    from fibercouple.studies.spec import config_overrides, load_study, plan_runs

    if executor not in ("local", "ray"):
        fail(f"--executor {executor!r}: expected local or ray")
    set_ = [*(config_overrides(config) if config is not None else []), *(set_ or [])]
    spec = load_study(study)
    folder = out or Path("studies") / f"{spec.name}-{_scale(scale)}"
    planned = plan_runs(spec, scale, list(set_ or []))
    todo = [r for r in planned.runs if run_status(folder, r)[0] != "done"]
    cost = estimate([r.cost for r in todo], jobs or os.cpu_count() or 1)
    typer.echo(f"to run: {cost.sentence()}")
    if scale == "full" and cost.core_hours > CONFIRM_ABOVE_CORE_HOURS and not yes:
        if not sys.stdin.isatty():
            fail(
                f"a full-scale study of about {cost.core_hours:.0f} core-hours: add --yes to start it, or try "
                "--scale reduced (a tenth of the steps, at most 3 seeds) first",
                code=2,
            )
        if not typer.confirm("start it?", default=False):
            fail("not started: nothing was written", code=1)
    scaled = open_study(study, folder, scale, list(set_ or []))
    result = run_study(scaled, folder, executor, jobs, echo=typer.echo)
    typer.echo(
        f"{len(result.done)} runs done now, {len(result.skipped)} before, {len(result.failed)} failed, "
        f"{len(result.interrupted)} interrupted, {len(result.not_started)} not started; {result.wall_s / 60:.1f} min"
    )
    if result.interrupted or result.not_started:
        raise typer.Exit(130)
    if result.elsewhere:
        typer.echo(f"{len(result.elsewhere)} runs are being trained by another process; report when they are done")
    elif report and not result.failed:
        from fibercouple.studies.report import write_report

        written = write_report(folder)
        typer.echo(f"report: {written.markdown}")
    if result.failed:
        fail(f"{len(result.failed)} runs failed: {', '.join(result.failed)}; `fibercouple study status {folder}`", 1)


@study_app.command("status")
def study_status(folder: FolderArgument) -> None:
    """Each run of a study folder: done, running, interrupted, failed or pending, and its steps."""
    from fibercouple.studies.runner import status_table

    typer.echo(status_table(folder))


@study_app.command("report")
def study_report(
    folder: FolderArgument,
    reps: Annotated[
        int, typer.Option(min=100, help="Bootstrap resamples of the IQM's confidence intervals.", metavar="N")
    ] = 5000,
) -> None:
    """Tables and figures of a study folder (the paper's metric, IQM with 95 % CIs, p_goal, until-goal) in report.md."""
    from fibercouple.studies.report import write_report

    written = write_report(folder, reps=reps)
    typer.echo(written.table)
    typer.echo("written: " + ", ".join(str(f) for f in written.files))


def _scale(scale: str) -> str:
    if scale not in SCALES.split("|"):
        fail(f"--scale {scale!r}: expected full, reduced or smoke")
    return scale
