"""``fibercouple lab``: the real optical table.

The table's commands: check, scan, dead-zone, find-light, read, status, move, neutral, journal and emulate (an
emulated table on this computer); ``calibrate`` is :mod:`fibercouple.cli.calibrate_cmd`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, cast, get_args

import numpy as np
import typer

from fibercouple.cli.common import (
    ConfigOption,
    SetOption,
    echo_event,
    fail,
    overrides,
    settings,
    stopped_by,
    sub_app,
)
from fibercouple.config import Config

lab_app = sub_app("The real optical table: check it, or emulate it on this computer.")


@lab_app.command("emulate")
def lab_emulate(
    config: ConfigOption = None,
    set_: SetOption = None,
    velocity: Annotated[
        float | None,
        typer.Option(
            help="Every controller's step rate (steps/s); default each kind's own: 10000 for a KST101, 2000 for a "
            "KIM101 and an 8742 (their highest)."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the emulated optics.")] = 0,
    port_base: Annotated[
        int | None,
        typer.Option(
            min=1024,
            max=65000,
            help="Listen on consecutive ports from this one (the controllers, then the two meters), so that two "
            "emulators on one computer do not collide.",
            metavar="PORT",
        ),
    ] = None,
    kind: Annotated[
        str,
        typer.Option(
            help="The controllers when the config's lab.actuators names none: kst101 (one per axis), kim101 or "
            "picomotor8742 (one per four axes, channels 1–4).",
            metavar="kst101|kim101|picomotor8742",
        ),
    ] = "kst101",
    fault: Annotated[
        list[str] | None,
        typer.Option(
            help="A fault to rehearse, KIND\\[@TARGET]\\[:T\\[+D]\\[xN]] (repeatable): drop, freeze, laser-off, nan, "
            "over-range or vanish, T seconds after the first connection to the table, for D seconds; e.g. "
            "nan@fiber:20+5, vanish:60."
        ),
    ] = None,
) -> None:
    """Run emulated KST101, KIM101 or 8742 controllers and PM160 meters on loopback until Ctrl-C, driven by the testbed.

    With a lab config (examples/lab-emulated.toml) they listen on its ports, with --port-base on consecutive ports
    from that one, otherwise on free ones; the lab section that reaches them is printed. --fault rehearses what the
    table and its meters can do to a run (docs/lab.md).
    """
    import signal
    import time

    import tomli_w

    from fibercouple.bench.emulators import EmulatedLab
    from fibercouple.bench.emulators.faults import FaultSchedule, parse_fault
    from fibercouple.bench.emulators.lab import EmulatedKind

    if kind not in get_args(EmulatedKind):
        fail(f"--kind {kind!r} is not a controller the emulator has: {', '.join(get_args(EmulatedKind))}", code=2)
    if velocity is not None and not 0 < velocity < float("inf"):
        fail(f"--velocity {velocity:g} is not a step rate: give a positive number of steps/s", code=2)
    cfg = settings(config, set_)
    faults = [parse_fault(text, tuple(cfg.testbed.axis_names)) for text in fault or []]
    lab = EmulatedLab(
        cfg,
        velocity_steps_per_s=velocity,
        ports=cfg.bench.kind == "lab",
        seed=seed,
        port_base=port_base,
        actuator_kind=cast(EmulatedKind, kind),
    )
    try:
        lab_cfg = lab.start()
    except OSError as err:
        fail(
            f"cannot open the emulator ports ({err}); is another emulator running? Give it other ports with "
            "--port-base, or none at all (without a lab config it takes free ones)",
            code=1,
        )

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)  # a service manager stops it with SIGTERM
    typer.echo("emulated table running (Ctrl-C stops it); the lab section that reaches it:\n")
    typer.echo(tomli_w.dumps({"bench": {"kind": "lab"}, "lab": lab_cfg.model_dump(mode="json", exclude_none=True)}))
    schedule = FaultSchedule(lab, faults, report=typer.echo)
    for planned in faults:
        typer.echo(f"fault planned: {planned.describe()}")
    schedule.start(after=lab.connected)  # the times count from the client's first connection, not from now
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        typer.echo("emulated table stopped")
    finally:
        schedule.cancel()
        lab.close()


@lab_app.command("check")
def lab_check(
    config: ConfigOption = None,
    set_: SetOption = None,
    wiggle: Annotated[int, typer.Option(min=1, help="Steps of the wiggle test per axis.")] = 2000,
) -> None:
    """Find every device, compare it with the config, read back its settings and wiggle each axis. Never homes."""
    from fibercouple.bench.lab.check import run_lab_check

    cfg = _lab_settings(config, set_)
    try:
        report = run_lab_check(cfg, wiggle, echo=typer.echo)
    except KeyboardInterrupt:
        fail(f"lab check stopped by {stopped_by()}; the axis in motion was stopped and the devices closed", code=130)
    if not report.ok:
        raise typer.Exit(1)


@contextlib.contextmanager
def _on_the_table(config: Path | None, set_: list[str] | None, what: str) -> Iterator[tuple[Config, Any, Any]]:
    """The table's bench and guard for one command; errors and Ctrl-C end it with a sentence, the devices closed."""
    from fibercouple.bench.factory import make_guard
    from fibercouple.bench.lab import open_lab_bench

    cfg = _lab_settings(config, set_)
    bench = open_lab_bench(cfg.lab, on_event=echo_event)
    try:
        yield cfg, bench, make_guard(cfg, bench)
    except KeyboardInterrupt:
        # The move in flight was stopped by the bench; the procedure then took its axis back to the start.
        fail(f"{what} stopped by {stopped_by()}, nothing written; {_counters(bench)}", code=130)
    finally:
        bench.close()


def _lab_settings(config: Path | None, set_: list[str] | None) -> Config:
    """The configuration of a command on the table; refused with a sentence when it is not a lab configuration."""
    cfg = settings(config, set_)
    if cfg.bench.kind != "lab":
        fail("this command needs a lab configuration (bench.kind = 'lab'; see examples/lab-emulated.toml)")
    return cfg


def _counters(bench: Any) -> str:
    try:
        positions = bench.positions_steps()
    except Exception:  # the reason it cannot be read is already on the screen
        return "the counters could not be read back"
    return "counters now " + ", ".join(f"{n} {int(p)}" for n, p in zip(bench.axis_names, positions, strict=True))


@lab_app.command("scan")
def lab_scan(
    axis: Annotated[str, typer.Option(help="The axis to scan, e.g. m1x.")],
    config: ConfigOption = None,
    set_: SetOption = None,
    range_steps: Annotated[int, typer.Option("--range", min=1, help="Scan width (steps), centred here.")] = 150_000,
    points: Annotated[int, typer.Option(min=4, help="Number of points.")] = 41,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="CSV file to write.", metavar="FILE")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan; move nothing.")] = False,
) -> None:
    """A 1-D scan of one axis through the peak (the others stay); writes Position, Power as the paper's data."""
    from fibercouple.bench.lab.calibration import plan_scan, scan_axis, write_scan_csv
    from fibercouple.bench.lab.journal import journaled

    with _on_the_table(config, set_, "the scan") as (_, bench, guard):
        if dry_run:
            typer.echo(plan_scan(guard, bench, axis, range_steps, points).describe())
            typer.echo("dry run: nothing was moved")
            return
        with journaled(f"lab scan --axis {axis}", bench) as told:
            readings = scan_axis(guard, bench, axis, range_steps, points, echo=typer.echo)
            told["note"] = f"{points} points over {range_steps} steps, back at the start"
    path = write_scan_csv(out or Path(f"scan_{axis}.csv"), *readings)
    typer.echo(f"written: {path}")


@lab_app.command("dead-zone")
def lab_dead_zone(
    axis: Annotated[str, typer.Option(help="The axis to measure, e.g. m1x.")],
    config: ConfigOption = None,
    set_: SetOption = None,
    repeats: Annotated[int, typer.Option(min=1, help="Number of measurements.")] = 100,
    far_steps: Annotated[int, typer.Option(min=1, help="How far to move out first (steps).")] = 20_000,
    min_change: Annotated[float, typer.Option(help="Efficiency change that counts as a response.")] = 0.002,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="CSV file to write.", metavar="FILE")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan; move nothing.")] = False,
) -> None:
    """The paper's dead-zone procedure (appendix B). Start on the slope of the peak, not on top of it."""
    from fibercouple.bench.lab.calibration import measure_dead_zone, plan_dead_zone, write_dead_zone_csv
    from fibercouple.bench.lab.journal import journaled

    with _on_the_table(config, set_, "the dead-zone measurement") as (_, bench, guard):
        if dry_run:
            typer.echo(plan_dead_zone(guard, bench, axis, repeats, far_steps).describe())
            typer.echo("dry run: nothing was moved")
            return
        with journaled(f"lab dead-zone --axis {axis}", bench) as told:
            zones = measure_dead_zone(guard, bench, axis, repeats, far_steps, min_change=min_change, echo=typer.echo)
            told["note"] = f"{repeats} measurements, median {np.median(zones):.0f} steps, back at the start"
    path = write_dead_zone_csv(out or Path(f"dead_zone_{axis}.csv"), zones)
    typer.echo(f"dead zone of {axis}: median {np.median(zones):.0f} steps, max {zones.max()}; written: {path}")
    typer.echo(
        f"on a stepper this is its play: {axis}'s entry of aligner.play_steps, at most {np.median(zones):.0f} steps "
        "(the count includes the steps the slope needs to show --min-change; commission takes those off)"
    )


@lab_app.command("find-light")
def lab_find_light(
    config: ConfigOption = None,
    set_: SetOption = None,
    here: Annotated[
        bool, typer.Option("--here", help="Search around the counters as they are, not reset.neutral_steps.")
    ] = False,
    radius: Annotated[
        int | None, typer.Option(min=1, help="Search out to ± this many steps per axis (reset.search_radius_steps).")
    ] = None,
    spacing: Annotated[int | None, typer.Option(min=1, help="Grid spacing (reset.search_spacing_steps).")] = None,
    threshold: Annotated[
        float | None, typer.Option(help="A reading above this is light (reset.search_threshold).")
    ] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan; move nothing.")] = False,
) -> None:
    """Find light again after the table was knocked: an expanding square over every axis, then a climb.

    Stops at the first reading above the threshold and climbs, one axis after the other, to
    reset.neutral_below_power; every move passes through the safety guard and stays in its window.
    """
    from fibercouple.bench.lab.journal import journaled
    from fibercouple.env.resets import ResetProcedure

    extra = overrides(
        set_,
        {
            "reset.search_radius_steps": radius,
            "reset.search_spacing_steps": spacing,
            "reset.search_threshold": threshold,
        },
    )
    with _on_the_table(config, extra, "the first-light search") as (cfg, bench, guard):
        procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(cfg.seed))
        centre = bench.positions_steps() if here else None
        where = "the counters as they are" if here else f"reset.neutral_steps {procedure.neutral_steps.tolist()}"
        if dry_run:
            _print_search_plan(procedure.search_grid(guard, centre), bench, guard, where)
            return
        typer.echo(f"find-light: P {guard.read_power():.4f} here; searching around {where}, that first")
        with journaled("lab find-light", bench) as told:
            report = procedure.find_light(guard, centre, echo=typer.echo)
            told["power"] = report.power
        counters = bench.positions_steps()
    centre_power = report.power if report.centre_power is None else report.centre_power
    if report.power <= centre_power:
        at = "here" if here else "at neutral"
        typer.echo(f"light {at}: P {report.power:.4f} ≥ reset.neutral_below_power; nothing else to do")
        return
    found = (
        f"light found: P {report.power:.4f} after {report.moves} moves ({report.duration_s:.0f} s); counters "
        f"{counters.tolist()}"
    )
    if here:
        typer.echo(found)
        return
    # A new neutral is suggested only when it is better than the old one (it always is here: neutral was dark).
    typer.echo(
        f"{found}, better than neutral's P {centre_power:.4f}. To make them neutral: "
        f"--set 'reset.neutral_steps={counters.tolist()}'"
    )


@lab_app.command("read")
def lab_read(config: ConfigOption = None, set_: SetOption = None) -> None:
    """One reading of the fiber and the reference meters, and the efficiency they give. Nothing moves."""
    with _on_the_table(config, set_, "the reading") as (_, bench, _guard):
        fiber_w, reference_w, efficiency = bench.read_efficiency()
    if getattr(bench.fiber, "gives_efficiency", False):  # a cavity's scope: the share read off its trace
        typer.echo(f"mode-matching {efficiency:.4f} (from the scope's trace), reference {reference_w:.4g} W")
    else:
        typer.echo(f"fiber {fiber_w:.4g} W, reference {reference_w:.4g} W: efficiency {efficiency:.4f}")


def _print_search_plan(grid: Any, bench: Any, guard: Any, where: str) -> None:
    """The first-light search at its longest (:func:`~fibercouple.env.first_light.plan_search`), as a dry run."""
    from fibercouple.env.first_light import plan_search

    velocities = np.array([a.settings().max_velocity_steps_per_s for a in bench.actuators])
    plan = plan_search(grid, bench.positions_steps(), velocities, guard.max_reset_step_steps)
    typer.echo(f"find-light plan: {where} first, then up to {grid.describe()}")
    for name, low, high in zip(bench.axis_names, plan.low_steps, plan.high_steps, strict=True):
        typer.echo(f"  {name}: between {int(low)} and {int(high)} steps")
    typer.echo(
        f"  at most {plan.moves} move(s), about {plan.seconds:.0f} s before the climb; every point inside the safety "
        "window"
    )
    typer.echo("dry run: nothing was moved")


@lab_app.command("status")
def lab_status(config: ConfigOption = None, set_: SetOption = None) -> None:
    """The counters, whether each axis is moving, and who holds the table (when another process does)."""
    from fibercouple.errors import InUseError

    try:
        with _on_the_table(config, set_, "the status") as (cfg, bench, guard):
            counters = guard.poll_positions()
            moving = [a.is_moving() for a in bench.actuators]
            low, high = cfg.window_steps()
    except InUseError as err:
        typer.echo(f"in use: {err}")
        return
    for name, counter, move, lo, hi in zip(guard.axis_names, counters, moving, low, high, strict=True):
        state = "moving" if move else "still"
        typer.echo(f"{name}: counter {int(counter)} ({state}; window {lo:.0f} to {hi:.0f})")


@lab_app.command("move")
def lab_move(
    axis: Annotated[str, typer.Option(help="The axis to move, e.g. m1x.")],
    by: Annotated[int | None, typer.Option(help="Move by this many steps (relative).", metavar="N")] = None,
    to: Annotated[int | None, typer.Option(help="Move to this counter position (absolute).", metavar="N")] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan; move nothing.")] = False,
) -> None:
    """Move one axis by hand, through the safety guard (in moves of at most safety.max_reset_step_steps)."""
    from fibercouple.bench.lab.manual import plan_move, target_of

    with _on_the_table(config, set_, "the move") as (_, bench, guard):
        target = target_of(guard, axis, by, to)
        how = f"--by {by}" if by is not None else f"--to {to}"
        _move_as_planned(
            bench, guard, plan_move(guard, bench, target), dry_run, "done", f"lab move --axis {axis} {how}"
        )


@lab_app.command("neutral")
def lab_neutral(
    config: ConfigOption = None,
    set_: SetOption = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan; move nothing.")] = False,
) -> None:
    """Go to reset.neutral_steps, through the safety guard, and read the power there."""
    from fibercouple.bench.lab.manual import plan_move

    with _on_the_table(config, set_, "the move to neutral") as (cfg, bench, guard):
        plan = plan_move(guard, bench, np.rint(cfg.reset.neutral_steps).astype(np.int64))
        _move_as_planned(bench, guard, plan, dry_run, "at neutral", "lab neutral")


def _move_as_planned(bench: Any, guard: Any, plan: Any, dry_run: bool, done: str, command: str) -> None:
    """Print the plan; unless a dry run, move through the guard and say where the axes are and the power there."""
    from fibercouple.bench.lab.journal import journaled

    typer.echo(plan.describe(guard.axis_names))
    if dry_run:
        typer.echo("dry run: nothing was moved")
        return
    with journaled(command, bench) as told:
        guard.move_to(plan.target_steps)
        told["power"] = guard.read_power()
    typer.echo(f"{done}: {_counters(bench)}; P {told['power']:.4f}")


@lab_app.command("journal")
def lab_journal(
    last: Annotated[int, typer.Option(min=1, help="Show the last N entries.", metavar="N")] = 20,
) -> None:
    """What was done to the table by hand: each lab move, neutral, find-light, scan and dead-zone, newest last."""
    from fibercouple.bench.lab.journal import describe, journal_path, read

    entries = read(last)
    if not entries:
        typer.echo(f"the table's journal {journal_path()} has no entries yet")
        return
    for entry in entries:
        typer.echo(describe(entry))
    typer.echo(f"({len(entries)} entries of {journal_path()})")


def doctor() -> None:
    """What this computer has for the table: versions, serial ports, VISA resources, FTDI latency, udev, locks.

    Nothing is opened or moved. A note or a problem says what to do about it.
    """
    from fibercouple.bench.lab.doctor import diagnose

    topic = None
    problems = 0
    for finding in diagnose():
        if finding.topic != topic:
            topic = finding.topic
            typer.echo(f"{topic}:")
        mark = {"ok": " ", "note": "!", "problem": "✗"}[finding.level]
        typer.echo(f"  {mark} {finding.text}")
        problems += finding.level == "problem"
    typer.echo(f"{problems} problem(s)" if problems else "no problems found")
