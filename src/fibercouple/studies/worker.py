"""One run of a study, start to end, in the process (or Ray task) that executes it.

:func:`execute_run` trains the run in its folder (a new run, or the interrupted one resumed from its checkpoint),
then tests the final model with the until-goal protocol, and writes ``study_run.json`` beside the run's own files:
``{"status": "done" | "failed" | "interrupted", ...}``. Its output (progress lines, warnings) goes to the run's
``train.log``, so runs in parallel do not garble the terminal. It never raises: a failure is a status, so one run
that crashes does not stop the others.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import traceback
from pathlib import Path
from typing import Any

from fibercouple.errors import ConfigError
from fibercouple.store import layout
from fibercouple.store.jsonfile import write_json

STATUS_FILE = layout.STUDY_RUN
LOG_FILE = "train.log"
PRETRAIN_DIR = "pretrain"


def limit_threads() -> None:
    """One torch thread per run: runs in parallel on a few cores would otherwise spin against each other."""
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[key] = "1"
    import torch

    torch.set_num_threads(1)


def detach_from_terminal() -> None:
    """Leave the terminal's process group, and take one torch thread.

    A Ctrl-C at the terminal then reaches the study runner only, which stops each run once (a second signal in a
    run would end it without its last checkpoint).
    """
    with contextlib.suppress(OSError):
        os.setpgrp()
    limit_threads()


def read_status(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``study_run.json``, or None when it has none (never started, or killed before it ended)."""
    path = run_dir / STATUS_FILE
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return None


def execute_run(plan: dict[str, Any], study_dir: str, attempt: int = 1) -> dict[str, Any]:
    """Train and test one run of a study (see the module docstring); returns what it wrote to ``study_run.json``."""
    limit_threads()
    run_dir = Path(study_dir) / "runs" / plan["name"]
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    status: dict[str, Any] = {"name": plan["name"], "group": plan["group"], "attempt": attempt}
    with (run_dir / LOG_FILE).open("a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        print(f"--- attempt {attempt}, {time.strftime('%Y-%m-%d %H:%M:%S')}", flush=True)
        try:
            status.update(_train_and_test(plan, Path(study_dir), run_dir, log))
        except BaseException as err:
            traceback.print_exc(file=log)
            status.update(status="failed", error=f"{type(err).__name__}: {err}")
            status["retry"] = not isinstance(err, ConfigError)  # a setting fails the same way again
            if isinstance(err, KeyboardInterrupt):
                status["status"] = "interrupted"
    status["wall_s"] = round(time.monotonic() - started, 1)
    write_json(run_dir / STATUS_FILE, status)
    return status


def _train_and_test(plan: dict[str, Any], study_dir: Path, run_dir: Path, log: Any) -> dict[str, Any]:
    from fibercouple.agents.checkpoint import list_checkpoints
    from fibercouple.agents.reports import evaluate_run

    init: dict[str, Any] = {}
    pretrain = plan.get("pretrain")
    if pretrain and not list_checkpoints(run_dir / "checkpoints"):  # a run that has started has its start already
        folder = study_dir / PRETRAIN_DIR / plan["name"]
        print(f"pretraining {pretrain['steps']} steps in {folder}", flush=True)
        if _train_to(folder, pretrain["steps"], plan["overrides"] + pretrain["set"], log):
            return {"status": "interrupted"}
        init = {"init_from": str(folder), "init_replay": bool(pretrain["replay"])}
    if _train_to(run_dir, plan["steps"], plan["overrides"], log, **init):
        return {"status": "interrupted"}
    out: dict[str, Any] = {"status": "done", "steps": plan["steps"]}
    if plan["until_goal_tries"] > 0:
        report = evaluate_run(run_dir, "until-goal", tries=plan["until_goal_tries"])
        out["until_goal"] = {k: report.summary[k] for k in ("tries", "reached", "first_episode_success")}
        out["until_goal"]["median_steps"] = report.summary["steps_to_goal"].get("median")
    return out


def _train_to(folder: Path, steps: int, overrides: list[str], log: Any, **start: Any) -> bool:
    """Train the run in ``folder`` to ``steps``; return whether it was interrupted.

    A run with a checkpoint continues from it with its saved configuration; a new one starts from ``overrides``
    (and ``start``: ``init_from``, ``init_replay``).
    """
    from fibercouple.agents.checkpoint import list_checkpoints
    from fibercouple.agents.progress import Reporter
    from fibercouple.agents.train import train
    from fibercouple.config import config_from_dict
    from fibercouple.store.run_dir import RunDir

    done = list_checkpoints(folder / "checkpoints")
    if done and done[-1].step >= steps:
        return False
    reporter = Reporter(steps, done[-1].step if done else 0, 60.0, stream=log, live=False)
    total = [f"train.total_steps={steps}"]
    if done:  # interrupted: it continues as it began
        result = train(RunDir.open(folder).config(total), folder, resume=True, reporter=reporter)
    else:
        result = train(config_from_dict({}, overrides + total), folder, reporter=reporter, **start)
    return result.interrupted
