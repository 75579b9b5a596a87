"""``fibercouple commission``: the stages in order, each recorded as it finishes, continued where they stopped."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fibercouple.alerts import Alerter
from fibercouple.commission.context import CommissionError, CommissionOptions, StageContext, with_found
from fibercouple.commission.folder import STAGE_TITLES, STAGES, CommissionFolder, check_stage
from fibercouple.commission.learn import agent, check_agent_name, deploy
from fibercouple.commission.measure import check, couple, first_light, play, scans
from fibercouple.commission.report import write_report
from fibercouple.commission.testbed import write_testbed
from fibercouple.config import Config
from fibercouple.errors import ConfigError, FiberCoupleError
from fibercouple.locks import ProcessLock
from fibercouple.store import layout

STAGE_FUNCTIONS: dict[str, Callable[[StageContext], dict[str, Any]]] = {
    "check": check,
    "first-light": first_light,
    "scans": scans,
    "play": play,
    "couple": couple,
    "testbed": write_testbed,
    "agent": agent,
    "deploy": deploy,
    "report": write_report,
}


@dataclass(frozen=True)
class StagePlan:
    """Which stages run, as the folder and ``--from``, ``--until`` and ``--redo`` say."""

    stages: tuple[str, ...]
    reason: str = ""


def plan_stages(
    folder: CommissionFolder, start: str | None = None, until: str | None = None, redo: str | None = None
) -> StagePlan:
    """The stages to run (see the command's help); refused with a sentence when asked for out of order.

    Without options: from the first stage that has not finished to the end. ``--from S``: S and every stage after
    it, again. ``--redo S``: S again, then the stages that have not finished. ``--until S``: stop after S.
    """
    if start is not None and redo is not None:
        raise ConfigError("--from and --redo both say where to begin: give one of them")
    last = STAGES.index(check_stage(until, "--until")) if until is not None else len(STAGES) - 1
    begin_at = start or redo
    if begin_at is not None:
        first = STAGES.index(check_stage(begin_at, "--from" if start else "--redo"))
        missing = [s for s in STAGES[:first] if not folder.done(s)]
        if missing:
            raise ConfigError(
                f"{'--from' if start else '--redo'} {begin_at}: the stage {missing[0]} before it has not finished; "
                "run without --from/--redo to continue where the commissioning stopped"
            )
        if first > last:
            raise ConfigError(f"--until {until} comes before {begin_at}: nothing would run")
        if start:
            return StagePlan(STAGES[first : last + 1])
        rest = [s for s in STAGES[first + 1 : last + 1] if not folder.done(s)]
        return StagePlan((STAGES[first], *rest))
    todo = [s for s in STAGES[: last + 1] if not folder.done(s)]
    if not todo:
        upto = f"up to {until} " if until else ""
        return StagePlan((), f"every stage {upto}has finished; --redo STAGE or --from STAGE runs one again")
    return StagePlan(STAGES[STAGES.index(todo[0]) : last + 1])


def commission(
    cfg: Config,
    out: Path,
    options: CommissionOptions,
    echo: Callable[[str], None] = print,
    confirm: Callable[[str], bool] = lambda question: False,
    start: str | None = None,
    until: str | None = None,
    redo: str | None = None,
    config_file: str = "",
    alerter: Alerter | None = None,
) -> CommissionFolder:
    """Commission the table of ``cfg`` into the folder ``out`` (see :mod:`fibercouple.commission`).

    Everything that can be refused is refused before the first move: not a lab configuration, a folder of another
    table or one that cannot be written, a stage asked for out of order, an unknown agent.

    :param confirm: asked before each plan that moves the mirrors (``options.yes`` skips it).
    :param alerter: told of a laser off too long, a stage that failed, and the end (:mod:`fibercouple.alerts`).
    :raises CommissionError: a stage failed; the folder says which, the next call continues there.
    :raises KeyboardInterrupt: a stop (Ctrl-C, SIGTERM); the stage is marked stopped and every axis was stopped.
    """
    if cfg.bench.kind != "lab":
        raise ConfigError(
            "commission needs a lab configuration (bench.kind = 'lab' and a [lab] section; see "
            "examples/lab-emulated.toml): it measures a real or emulated table"
        )
    check_agent_name(options.agent)
    folder = CommissionFolder.open(out, cfg, config_file)
    plan = plan_stages(folder, start, until, redo)
    if not plan.stages:
        echo(plan.reason)
        return folder
    # While the lock is held the commissioning runs (``fibercouple serve`` reads it); a second one is refused.
    with ProcessLock(out / layout.LOCK, f"the commissioning {out}"):
        _run_stages(cfg, folder, plan.stages, options, echo, confirm, alerter)
    return folder


def _run_stages(
    cfg: Config,
    folder: CommissionFolder,
    stages: tuple[str, ...],
    options: CommissionOptions,
    echo: Callable[[str], None],
    confirm: Callable[[str], bool],
    alerter: Alerter | None,
) -> None:
    """Run ``stages`` in order, each recorded in ``folder`` as it starts and ends (see :func:`commission`)."""
    out = folder.path
    for name in stages:
        ctx = StageContext(with_found(cfg, folder.found), folder, options, echo, confirm, alerter=alerter)
        # Numbered as in the whole commissioning, so that a continued one counts as the first run did.
        again = " (continued where it stopped)" if folder.stages[name].status in ("stopped", "failed") else ""
        echo(f"[{STAGES.index(name) + 1}/{len(STAGES)}] {name}: {STAGE_TITLES[name]}{again}")
        folder.begin(name)
        t0 = time.monotonic()
        try:
            results = STAGE_FUNCTIONS[name](ctx)
        except KeyboardInterrupt:
            folder.interrupt(name, "stopped", "stopped by a signal", time.monotonic() - t0)
            raise
        except FiberCoupleError as err:
            folder.interrupt(name, "failed", str(err), time.monotonic() - t0)
            failed = CommissionError(
                f"stage {name} failed: {err}. What the earlier stages measured is kept in {out}; the same command "
                f"continues at {name}"
            )
            if alerter is not None:
                alerter.close()
                alerter.send("fault", f"the commissioning stopped: {failed}", stage=name)
            raise failed from err
        finally:
            if alerter is not None:
                alerter.close()  # a laser pause that outlasts the stage is not this stage's to report
        wall = time.monotonic() - t0
        folder.finish(name, results, wall, ctx.table_s, ctx.moves)
        echo(f"  {name} done: {ctx.table_s:.1f} s on the table, {wall:.1f} s in all")
    if alerter is not None:
        alerter.send("finished", f"the commissioning in {out} ran {', '.join(stages)}", stages=list(stages))
