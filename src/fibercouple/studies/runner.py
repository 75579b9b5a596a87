"""Run a study: every run of its plan, in parallel, each in its own folder under the study folder.

The study folder holds ``study.toml`` (the study, its scale and the extra overrides: what ``study run`` on the
folder again must match), ``runs/<name>/`` (ordinary run folders: ``evaluate``, ``compare``, TensorBoard and
``train --resume`` work on them) and, after ``study report``, the report. Running a study on an existing folder
skips its finished runs and resumes the interrupted ones from their checkpoints. A run that fails is reported and
tried once more (from its last checkpoint); it never stops the others.

Executors: ``local``, a process of its own per run (one torch thread each; ``jobs`` at a time, by default the
cores), and ``ray``,
Ray core tasks of one CPU each (``ray.init()`` joins the cluster of ``RAY_ADDRESS`` when it is set, else starts
Ray on this machine); with Ray the study folder must be on a path every node sees.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any

import tomli_w

from fibercouple.errors import ConfigError
from fibercouple.store import layout
from fibercouple.store.run_dir import RunDir
from fibercouple.studies.spec import RunPlan, ScaledStudy, parse_study, plan_runs, study_text
from fibercouple.studies.worker import STATUS_FILE, detach_from_terminal, execute_run, read_status

STUDY_FILE = layout.STUDY
EXECUTORS = ("local", "ray")
#: A failed run is tried this many times in all.
ATTEMPTS = 2


@dataclass
class StudyRun:
    """What :func:`run_study` did: the folder, the runs by status, the wall time."""

    folder: Path
    done: list[str]
    skipped: list[str]
    failed: dict[str, str]
    interrupted: list[str]
    wall_s: float
    not_started: list[str] = field(default_factory=list)
    elsewhere: list[str] = field(default_factory=list)  # being trained by another process


# -- the study folder ---------------------------------------------------------------------------------------------
def open_study(
    name_or_path: str | Path, folder: Path, scale: str = "full", extra: list[str] | None = None
) -> ScaledStudy:
    """The study's plan, with its folder created (or checked against the study it already holds)."""
    text, source = study_text(name_or_path)
    spec = parse_study(text, source)
    scaled = plan_runs(spec, scale, extra)
    record = {"study": tomllib.loads(text), "source": source, "scale": scale, "set": list(extra or [])}
    # The names of the planned runs, for readers that do not plan (the page of ``fibercouple serve``).
    record["runs"] = [run.name for run in scaled.runs]
    path = folder / STUDY_FILE
    if path.is_file():
        held = tomllib.loads(path.read_text())
        if (held.get("study"), held.get("scale"), held.get("set")) != (record["study"], scale, record["set"]):
            raise ConfigError(
                f"{folder} holds the study {held.get('study', {}).get('name')!r} at scale {held.get('scale')!r} "
                f"with --set {held.get('set')}; this is {spec.name!r} at scale {scale!r} with --set {record['set']}. "
                "Give another --out, or the same study, scale and settings to continue it"
            )
    else:
        folder.mkdir(parents=True, exist_ok=True)
        path.write_text(tomli_w.dumps(record))
    return scaled


def load_study_folder(folder: Path) -> ScaledStudy:
    """The plan of the study a folder holds (from its ``study.toml``)."""
    path = folder / STUDY_FILE
    if not path.is_file():
        raise ConfigError(f"{folder} is not a study folder: it has no {STUDY_FILE} (start one with `study run`)")
    held = tomllib.loads(path.read_text())
    spec = parse_study(tomli_w.dumps(held["study"]), str(path))
    return plan_runs(spec, held["scale"], held.get("set", []))


def run_status(folder: Path, run: RunPlan) -> tuple[str, int]:
    """(``done`` | ``failed`` | ``interrupted`` | ``running`` | ``pending``, steps trained) of one run."""
    from fibercouple.agents.checkpoint import list_checkpoints

    run_dir = folder / "runs" / run.name
    checkpoints = list_checkpoints(run_dir / "checkpoints")
    steps = checkpoints[-1].step if checkpoints else 0
    status = read_status(run_dir)
    if status is not None and status.get("status") == "done":
        return "done", steps
    if RunDir(run_dir).in_use():
        return "running", steps
    if status is not None:
        return str(status["status"]), steps
    return ("interrupted" if steps else "pending"), steps


# -- running ------------------------------------------------------------------------------------------------------
def run_study(
    scaled: ScaledStudy,
    folder: Path,
    executor: str = "local",
    jobs: int | None = None,
    echo: Callable[[str], None] = print,
) -> StudyRun:
    """Run every run of ``scaled`` that is not done yet; see the module docstring."""
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor {executor!r}: expected one of {', '.join(EXECUTORS)}")
    jobs = jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ConfigError(f"--jobs {jobs}: expected at least 1")
    started = time.monotonic()
    todo: list[RunPlan] = []
    skipped: list[RunPlan] = []
    elsewhere: list[RunPlan] = []
    for run in scaled.runs:
        status = run_status(folder, run)[0]
        (skipped if status == "done" else elsewhere if status == "running" else todo).append(run)
    todo.sort(key=lambda r: -r.cost)  # the longest first: the pool ends sooner
    echo(
        f"study {scaled.spec.name} ({scaled.scale}): {len(scaled.runs)} runs of {scaled.steps} steps, "
        f"{len(skipped)} done already, {len(todo)} to run on {executor} with {jobs} at a time; folder {folder}"
    )
    if elsewhere:
        echo(f"  left to the process that is training them: {', '.join(r.name for r in elsewhere)}")
    result = StudyRun(folder, [], [r.name for r in skipped], {}, [], 0.0, elsewhere=[r.name for r in elsewhere])
    run_all = _run_ray if executor == "ray" else _run_local
    try:
        for outcome in run_all(todo, folder, jobs, echo):
            _record(outcome, result, echo, len(scaled.runs))
    except KeyboardInterrupt:
        echo("stopped: the runs in progress wrote their checkpoints; run the same command again to continue")
        for run in todo:
            if run.name not in result.done and run.name not in result.failed and run.name not in result.interrupted:
                status, steps = run_status(folder, run)
                (result.interrupted if steps or status == "interrupted" else result.not_started).append(run.name)
    result.wall_s = time.monotonic() - started
    return result


def _record(status: dict[str, Any], result: StudyRun, echo: Callable[[str], None], total: int) -> None:
    name = status["name"]
    if status["status"] == "done":
        result.done.append(name)
        tested = status.get("until_goal")
        test = f", until-goal reached {tested['reached']:.0%}" if tested else ""
        echo(f"  done {name} in {status['wall_s']:.0f} s{test} ({len(result.done) + len(result.skipped)}/{total})")
    elif status["status"] == "interrupted":
        result.interrupted.append(name)
        echo(f"  interrupted {name}")
    else:
        result.failed[name] = status.get("error", "")
        echo(f"  FAILED {name}: {status.get('error')} (see {result.folder / 'runs' / name / 'train.log'})")


def _run_local(todo: list[RunPlan], folder: Path, jobs: int, echo: Callable[[str], None]) -> Iterator[dict[str, Any]]:
    """Each run in a process of its own (spawned: a fresh interpreter, no forked torch threads), ``jobs`` at a time.

    A process of its own per run, rather than a pool: a run killed from outside (out of memory) fails alone, where
    it would break a pool and every run waiting in it.
    """
    context = multiprocessing.get_context("spawn")
    queue = [(run, 1) for run in todo]
    running: dict[Any, tuple[Any, RunPlan, int]] = {}
    try:
        while queue or running:
            while queue and len(running) < jobs:
                run, attempt = queue.pop(0)
                status_file = folder / "runs" / run.name / STATUS_FILE
                with contextlib.suppress(OSError):
                    status_file.unlink()  # what a process leaves there is this attempt's
                process = context.Process(
                    target=_run_in_process, args=(run.as_dict(), str(folder), attempt), name=run.name
                )
                process.start()
                running[process.sentinel] = (process, run, attempt)
            for sentinel in mp_connection.wait(list(running)):
                process, run, attempt = running.pop(sentinel)
                process.join()
                status = _status_after(process.exitcode, folder, run, attempt)
                if _retry(status, attempt):
                    echo(f"  {run.name} failed ({status.get('error')}); trying it once more")
                    queue.insert(0, (run, attempt + 1))
                    continue
                yield status
    except KeyboardInterrupt:
        # The runs left the terminal's process group: each gets one SIGTERM, which a run treats like Ctrl-C (its
        # axes stop, it writes a checkpoint and ends).
        for process, _, _ in running.values():
            with contextlib.suppress(OSError):
                os.kill(process.pid, signal.SIGTERM)
        for process, _, _ in running.values():
            process.join()
        raise


def _run_in_process(plan: dict[str, Any], folder: str, attempt: int) -> None:
    detach_from_terminal()
    execute_run(plan, folder, attempt)


def _status_after(exitcode: int | None, folder: Path, run: RunPlan, attempt: int) -> dict[str, Any]:
    status = read_status(folder / "runs" / run.name)
    if status is not None:
        return status
    why = f"killed by signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit status {exitcode}"
    return _failure(run, attempt, f"its process ended ({why}) without a result")


def _failure(run: RunPlan, attempt: int, error: str) -> dict[str, Any]:
    """The status of a run whose process or task died before it could write its own."""
    return {"name": run.name, "group": run.group, "attempt": attempt, "status": "failed", "error": error}


def _retry(status: dict[str, Any], attempt: int) -> bool:
    """Whether a run gets another attempt: it failed, not on a setting (that would fail the same way), once."""
    return status["status"] == "failed" and bool(status.get("retry", True)) and attempt < ATTEMPTS


def _run_ray(todo: list[RunPlan], folder: Path, jobs: int, echo: Callable[[str], None]) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--executor ray needs Ray: pip install 'fibercouple[cluster]' (or use --executor local)"
        ) from None
    if not todo:
        return
    if not ray.is_initialized():
        ray.init(address=os.environ.get("RAY_ADDRESS") or None, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(execute_run)
    folder_text = str(folder.resolve())
    queue = list(todo)
    pending: dict[Any, tuple[RunPlan, int]] = {}

    def submit(run: RunPlan, attempt: int) -> None:
        pending[task.remote(run.as_dict(), folder_text, attempt)] = (run, attempt)

    while queue and len(pending) < jobs:
        submit(queue.pop(0), 1)
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            run, attempt = pending.pop(ready[0])
            try:
                status = ray.get(ready[0])
            except Exception as err:  # the task's worker died
                status = _failure(run, attempt, repr(err))
            if _retry(status, attempt):
                echo(f"  {run.name} failed ({status.get('error')}); trying it once more")
                submit(run, attempt + 1)
            else:
                yield status
            while queue and len(pending) < jobs:
                submit(queue.pop(0), 1)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)  # a SIGINT to the task: the run writes its checkpoint and ends
        raise


# -- status -------------------------------------------------------------------------------------------------------
def status_table(folder: Path) -> str:
    """One line per run: its group, seed, status and steps; then the counts."""
    scaled = load_study_folder(folder)
    lines = [f"study {scaled.spec.name} ({scaled.scale}) in {folder}: {len(scaled.runs)} runs of {scaled.steps} steps"]
    counts: dict[str, int] = {}
    width = max(len(r.name) for r in scaled.runs)
    for run in scaled.runs:
        status, steps = run_status(folder, run)
        counts[status] = counts.get(status, 0) + 1
        extra = ""
        if status == "failed":
            extra = f"  {(read_status(folder / 'runs' / run.name) or {}).get('error', '')}"
        lines.append(f"  {run.name:<{width}}  {status:<11} {steps:>8} steps{extra}")
    lines.append("  " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return "\n".join(lines)
