"""The list's line of each kind of entry: what it is, its headline figures and its state, from its files.

Each ``_summarise_<kind>`` fills an :class:`~fibercouple.serve.entry.Entry` from the folder's files, read as
untrusted data; :data:`SUMMARIES` maps the kinds of :mod:`fibercouple.serve.catalog` to them.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from fibercouple.serve import files, results
from fibercouple.serve.entry import Entry
from fibercouple.serve.files import field_of, lock_held, open_log, read_json, read_toml, regular_file
from fibercouple.serve.hold_series import finite, hold_figures
from fibercouple.store import layout


def _config_summary(cfg: dict[str, Any] | None) -> dict[str, Any]:
    if not isinstance(cfg, dict):
        return {}

    def get(section: str, key: str) -> Any:
        value = cfg.get(section, {})
        value = value.get(key) if isinstance(value, dict) else None
        return value if isinstance(value, str | int | float | bool) else None

    testbed = field_of(cfg, "testbed", dict, {})
    return {
        "algo": get("agent", "algo"),
        "residual": get("agent", "residual"),
        "steps": get("train", "total_steps"),
        "seed": cfg.get("seed") if isinstance(cfg.get("seed"), int) else None,
        "bench": get("bench", "kind"),
        "model": field_of(testbed, "model", str, None),
        "goal": get("env", "p_goal"),
    }


def _last_event(db: Any) -> tuple[str | None, str | None]:
    """The kind and message of the newest event of a step log (None, None when it has none)."""
    row = (
        db.execute("SELECT kind, message FROM events ORDER BY rowid DESC LIMIT 1").fetchone()
        if "events" in files.tables(db)
        else None
    )
    return (None, None) if row is None else (str(row[0]), str(row[1]))


def _episode_figures(db: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if "episodes" not in files.tables(db):
        return out
    count, successes = db.execute("SELECT COUNT(*), SUM(outcome = 'goal') FROM episodes").fetchone()
    recent = db.execute(
        "SELECT AVG(outcome = 'goal'), AVG(steps) FROM (SELECT outcome, steps FROM episodes ORDER BY episode DESC "
        "LIMIT 100)"
    ).fetchone()
    out["episodes"] = int(count or 0)
    if count:
        out["success_last_100"] = finite(recent[0])
        out["success"] = finite((successes or 0) / count)
    return out


def _summarise_run(entry: Entry) -> None:
    cfg = read_toml(entry.folder, layout.CONFIG)
    entry.summary = _config_summary(cfg)
    figures: dict[str, Any] = {"steps": 0}
    last_event, last_message = None, None
    if regular_file(entry.folder, layout.STEPLOG) is not None:
        with open_log(entry.folder, layout.STEPLOG) as db:
            names = files.tables(db)
            if "steps" in names:
                figures["steps"] = int(db.execute("SELECT COALESCE(MAX(step), 0) FROM steps").fetchone()[0])
            figures.update(_episode_figures(db))
            if "evaluations" in names:
                row = db.execute("SELECT step, p_goal FROM evaluations ORDER BY rowid DESC LIMIT 1").fetchone()
                if row is not None:
                    figures["evaluation"] = {"step": row[0], "p_goal": finite(row[1])}
            last_event, last_message = _last_event(db)
    entry.figures = figures
    study = read_json(entry.folder, layout.STUDY_RUN)
    total = entry.summary.get("steps")
    if lock_held(entry.folder):
        entry.state = "running"
    elif last_event == "error" or (isinstance(study, dict) and study.get("status") == "failed"):
        entry.state = "failed"
        entry.reason = last_message if last_event == "error" else field_of(study, "error", str, None)
    elif (isinstance(total, int) and figures["steps"] >= total) or (
        isinstance(study, dict) and study.get("status") == "done"
    ):
        entry.state = "finished"
    else:
        entry.state = "stopped"


def _summarise_episodes(entry: Entry) -> None:
    entry.summary = _config_summary(read_toml(entry.folder, layout.CONFIG))
    with open_log(entry.folder, layout.STEPLOG) as db:
        names = files.tables(db)
        row = db.execute("SELECT source FROM steps LIMIT 1").fetchone() if "steps" in names else None
        entry.summary["source"] = None if row is None else row[0]
        entry.figures = _episode_figures(db)
        last_event, last_message = _last_event(db)
    source = entry.summary["source"] or ""
    entry.summary["command"] = source.split(":", 1)[0] if ":" in source else None
    entry.state = "running" if lock_held(entry.folder) else "failed" if last_event == "error" else "finished"
    entry.reason = last_message if entry.state == "failed" else None


def hold_settings(folder: Path) -> dict[str, Any]:
    """The threshold, goal and coupler of a hold session: its ``settings.json`` (else its ``summary.json``)."""
    for name in (layout.HOLD_SETTINGS, layout.HOLD_SUMMARY):
        data = read_json(folder, name)
        if isinstance(data, dict):
            return {
                "coupler": data.get("coupler") if isinstance(data.get("coupler"), str) else None,
                "threshold": finite(data.get("threshold")),
                "goal": finite(data.get("recouple_goal")),
                "period_s": finite(data.get("period_s")),
                "duration_s": finite(data.get("duration_s")),
            }
    return {}


def _summarise_hold(entry: Entry) -> None:
    entry.summary = hold_settings(entry.folder)
    summary = read_json(entry.folder, layout.HOLD_SUMMARY)
    threshold = entry.summary.get("threshold")
    with open_log(entry.folder, layout.HOLD_LOG) as db:
        names = files.tables(db)
        series = hold_figures(db, threshold) if "readings" in names else None
        recouplings = db.execute("SELECT COUNT(*) FROM recouplings").fetchone()[0] if "recouplings" in names else 0
    figures: dict[str, Any] = {"readings": series["count"] if series else 0, "recouplings": int(recouplings)}
    if series and series["count"]:
        figures["power"] = finite(series["last_power"])
        figures["hours"] = finite((series["last_s"] - series["first_s"]) / 3600)
        if isinstance(summary, dict) and finite(summary.get("fraction_above")) is not None:
            figures["fraction_above"] = finite(summary["fraction_above"])
        elif threshold is not None:
            figures["fraction_above"] = finite(series["fraction_above"])
    entry.figures = figures
    if lock_held(entry.folder):
        entry.state = "running"
    elif isinstance(summary, dict):
        stopped_by = str(summary.get("stopped_by"))
        entry.state = {"duration": "finished", "error": "failed", "travel": "failed"}.get(stopped_by, "stopped")
        entry.reason = field_of(summary, "error", str, None) if entry.state == "failed" else None
    else:
        entry.state = "stopped"  # the process ended without its summary: killed, or the machine went down


def _summarise_study(entry: Entry) -> None:
    study = read_toml(entry.folder, layout.STUDY) or {}
    entry.summary = {
        "study": field_of(field_of(study, "study", dict, {}), "name", str, None),
        "scale": field_of(study, "scale", str, None),
    }
    counts = dict.fromkeys(("done", "running", "failed", "other"), 0)
    runs = study_runs(entry.folder)
    planned = field_of(study, "runs", list, [])
    counts["other"] = len({str(name) for name in planned} - {run.name for run in runs})  # not started yet
    for run in runs:
        status = study_run_status(run)
        counts[status if status in ("done", "running", "failed") else "other"] += 1
    report = regular_file(entry.folder, "report.md") is not None
    entry.figures = {"runs": sum(counts.values()), **counts, "report": report}
    if counts["running"]:
        entry.state = "running"
    elif counts["failed"]:
        entry.state = "failed"
    elif counts["done"] and counts["done"] == entry.figures["runs"]:
        entry.state = "finished"
    else:
        entry.state = "stopped"


def study_run_status(run: Path) -> str:
    """A study run's status: ``running`` while it holds its lock, else its ``study_run.json``'s, else ``pending``."""
    if lock_held(run):
        return "running"
    return str(field_of(read_json(run, layout.STUDY_RUN), "status", str, "pending"))


def study_runs(folder: Path) -> list[Path]:
    """The run folders of a study (``runs/<name>/``), by name."""
    runs = folder / "runs"
    try:
        if not stat.S_ISDIR(os.lstat(runs).st_mode):
            return []
        with os.scandir(runs) as it:
            return sorted(Path(d.path) for d in it if d.is_dir(follow_symlinks=False) and not d.name.startswith("."))
    except OSError:
        return []


def _summarise_commission(entry: Entry) -> None:
    data = read_json(entry.folder, layout.COMMISSION)
    if not isinstance(data, dict) or not isinstance(data.get("stages"), dict):
        raise ValueError("commission.json is not the state of a commissioning")
    stages = {str(k): v for k, v in data["stages"].items() if isinstance(v, dict)}
    axes = field_of(field_of(data, "table", dict, {}), "axes", dict, {})
    entry.summary = {
        "axes": {str(k): str(v) for k, v in axes.items()} or None,
        "config": field_of(data, "config_file", str, None),
    }
    statuses = {name: str(stage.get("status")) for name, stage in stages.items()}
    done = [name for name, status in statuses.items() if status == "done"]
    entry.figures = {
        "stages": len(statuses),
        "done": len(done),
        "last": next((n for n in reversed(list(statuses)) if statuses[n] != "pending"), None),
        "report": regular_file(entry.folder, "report.html") is not None,
    }
    if lock_held(entry.folder):
        entry.state = "running"
    elif "failed" in statuses.values():
        entry.state = "failed"
        failed = next(name for name, status in statuses.items() if status == "failed")
        note = str(stages[failed].get("note") or stages[failed].get("error") or "")
        entry.reason = f"the {failed} stage failed" + (f": {note}" if note else "")
    elif statuses.get("report") == "done":
        entry.state = "finished"
    else:
        entry.state = "stopped"


SUMMARIES = {
    "run": _summarise_run,
    "episodes": _summarise_episodes,
    "hold": _summarise_hold,
    "study": _summarise_study,
    "commission": _summarise_commission,
    "compare": results.summarise_compare,
    "evaluations": results.summarise_evaluations,
}
