"""The page of one entry: its series, tables and events, from its files, in a size the browser draws at once.

Long series are reduced in SQLite before they reach Python: a week of hold readings (60 000 and more) becomes at
most :data:`MAX_POINTS` buckets, each with its lowest and highest power, so a dip of one reading still shows; a
training run's episodes become running rates over the last :data:`WINDOW_EPISODES` episodes at at most
:data:`MAX_POINTS` steps.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.serve import files
from fibercouple.serve.catalog import Catalog
from fibercouple.serve.entry import Entry
from fibercouple.serve.files import open_log, read_json, read_text, regular_file
from fibercouple.serve.hold_series import clean, hold_buckets
from fibercouple.serve.results import RUN_EVALUATIONS, compare_page, evaluations_in, evaluations_page
from fibercouple.serve.summaries import hold_settings, study_run_status, study_runs
from fibercouple.store import layout

#: The most points a series of the page has.
MAX_POINTS = 1500
#: The episodes a running success rate is taken over (the paper's figures use 100).
WINDOW_EPISODES = 100
#: The most events and re-couplings a page lists (the newest).
MAX_ROWS = 200


def _number(value: Any) -> float | None:
    """A finite number of an untrusted file, else None."""
    return clean([value])[0] if isinstance(value, int | float) and not isinstance(value, bool) else None


def _bucket(count: int) -> int:
    return max(1, math.ceil(count / MAX_POINTS))


def detail(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    """Everything the page of ``entry`` shows."""
    page = entry.public()
    try:
        page.update(DETAILS[entry.kind](catalog, entry))
    except (files.UnreadableFileError, sqlite3.Error, KeyError, TypeError, ValueError) as err:
        page["problem"] = f"cannot be read: {err}"
    return page


def _events(db: sqlite3.Connection, clock: str) -> list[dict[str, Any]]:
    if "events" not in files.tables(db):
        return []
    rows = db.execute(
        f"SELECT wall_time, {clock}, kind, message FROM events ORDER BY rowid DESC LIMIT {MAX_ROWS}"
    ).fetchall()
    return [
        {"wall_time": str(w), "at": a if isinstance(a, int | float) else None, "kind": str(k), "message": str(m)}
        for w, a, k, m in reversed(rows)
    ]


# -- a hold session ------------------------------------------------------------------------------------------------
def _hold(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    with open_log(entry.folder, layout.HOLD_LOG) as db:
        names = files.tables(db)
        series: dict[str, Any] = (
            hold_buckets(db, MAX_POINTS) if "readings" in names else {"hours": [], "low": [], "high": [], "readings": 0}
        )
        start = float(series.get("start_s") or 0.0)
        recouplings: list[dict[str, Any]] = []
        if "recouplings" in names:
            rows = db.execute(
                "SELECT start_time_s, end_time_s, start_power, end_power, steps, reached FROM recouplings "
                f"ORDER BY id DESC LIMIT {MAX_ROWS * 10}"
            ).fetchall()
            recouplings = [
                {
                    "start_h": (a - start) / 3600,
                    "end_h": (b - start) / 3600,
                    "start_power": p0,
                    "end_power": p1,
                    "steps": n,
                    "reached": bool(r),
                }
                for a, b, p0, p1, n, r in reversed(rows)
                if isinstance(a, int | float) and isinstance(b, int | float)
            ]
        events = _events(db, "time_s")
        counters = _counter_series(db, start)
        alert = _last_alert(db, start) if "events" in names else None
    for event in events:
        event["hours"] = None if event["at"] is None else (event["at"] - start) / 3600
    status = read_json(entry.folder, layout.HOLD_STATUS)
    summary = read_json(entry.folder, layout.HOLD_SUMMARY)
    travel = files.field_of(status, "travel", dict, None) or files.field_of(summary, "travel", dict, None)
    counters["window"] = _window(entry.folder, status, list(counters["axes"]))
    return {
        "settings": hold_settings(entry.folder),
        "series": series,
        "recouplings": recouplings,
        "dark": _dark_spans(events),
        "events": events,
        "now": _hold_now(status) if entry.state == "running" else None,
        "counters": counters,
        "travel": _travel(travel),
        "last_alert": alert,
        "trace": _trace(status),
    }


#: The most samples of a cavity's trace the page takes from a status file (the session writes 600).
MAX_TRACE_POINTS = 4096


def _trace(status: Any) -> dict[str, Any] | None:
    """A cavity table's last trace from ``status.json`` (untrusted: equal lists of numbers, peaks as pairs)."""
    trace = files.field_of(status, "trace", dict, None) if isinstance(status, dict) else None
    if trace is None:
        return None
    detuning, volts = trace.get("detuning_fsr"), trace.get("volts")
    if not (isinstance(detuning, list) and isinstance(volts, list) and 0 < len(detuning) == len(volts)):
        return None
    if len(detuning) > MAX_TRACE_POINTS:
        return None
    given = trace.get("peaks")
    peaks: list[Any] = given if isinstance(given, list) else []
    pairs = [[_number(v) for v in p] for p in peaks[:MAX_TRACE_POINTS] if isinstance(p, list) and len(p) == 2]
    return {
        "detuning_fsr": [_number(v) for v in detuning],
        "volts": [_number(v) for v in volts],
        "peaks": [p for p in pairs if None not in p],
        "matching": _number(trace.get("matching")),
    }


def _counter_series(db: sqlite3.Connection, start_s: float) -> dict[str, Any]:
    """Every axis' counter against time (hours from ``start_s``), at most :data:`MAX_POINTS` rows, and the window."""
    empty: dict[str, Any] = {"hours": [], "axes": {}, "window": {}}
    if "counters" not in files.tables(db):
        return empty
    count = int(db.execute("SELECT COUNT(*) FROM counters").fetchone()[0])
    every = _bucket(count)
    rows = db.execute(
        "SELECT time_s, steps FROM counters WHERE (rowid - 1) % ? = 0 OR rowid = (SELECT MAX(rowid) FROM counters) "
        "ORDER BY rowid",
        (every,),
    ).fetchall()
    meta = dict(db.execute("SELECT key, value FROM log_meta").fetchall()) if "log_meta" in files.tables(db) else {}
    try:
        names = [str(n) for n in json.loads(str(meta.get("axis_names") or "[]"))]
    except ValueError:
        names = []
    hours, values = [], []
    for time_s, steps in rows:
        try:
            parsed = json.loads(str(steps))
        except ValueError:
            continue
        if isinstance(time_s, int | float) and isinstance(parsed, list):
            hours.append((time_s - start_s) / 3600)
            values.append(clean(parsed))
    width = max((len(v) for v in values), default=0)
    names = names if len(names) == width else [f"axis {i + 1}" for i in range(width)]
    axes = {name: [v[i] if i < len(v) else None for v in values] for i, name in enumerate(names)}
    return {"hours": hours, "axes": axes, "window": {}}


def _last_alert(db: sqlite3.Connection, start_s: float) -> dict[str, Any] | None:
    row = db.execute("SELECT time_s, message FROM events WHERE kind = 'alert' ORDER BY rowid DESC LIMIT 1").fetchone()
    if row is None:
        return None
    kind, _, message = str(row[1]).partition(": ")
    hours = (row[0] - start_s) / 3600 if isinstance(row[0], int | float) else None
    return {"kind": kind, "message": message, "hours": hours}


#: What a running hold can be doing (its status.json).
_HOLD_STATES = ("starting", "watching", "re-coupling")


def _hold_now(status: Any) -> dict[str, Any] | None:
    """What a running hold does now, from its ``status.json`` (untrusted: only known states and numbers)."""
    if not isinstance(status, dict) or status.get("state") not in _HOLD_STATES:
        return None
    whole = {k: status.get(k) if isinstance(status.get(k), int) else None for k in ("episode", "max_episodes", "step")}
    return {
        "state": status["state"],
        **whole,
        "power": _number(status.get("power")),
        "hours": _number(status.get("hours")),
        "updated": files.field_of(status, "updated", str, None),
    }


def _window(folder: Path, status: Any, names: list[str]) -> dict[str, list[float | None]]:
    """Each axis' safety window [low, high] (steps): the status's, else the session's config.toml's."""
    given = files.field_of(status, "window", dict, {}) if isinstance(status, dict) else {}
    if given:
        return {str(n): clean(v)[:2] for n, v in given.items() if isinstance(v, list) and len(v) == 2}
    safety = files.field_of(files.read_toml(folder, layout.CONFIG), "safety", dict, {})
    low, high = safety.get("window_min_steps"), safety.get("window_max_steps")
    per_axis = lambda v, i: v[i] if isinstance(v, list) and i < len(v) else v  # noqa: E731
    return {n: clean([per_axis(low, i), per_axis(high, i)]) for i, n in enumerate(names)}


def _travel(travel: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Each axis' travel row (counter, rooms, share left, drift and time left) from a status or a summary."""
    rows = []
    for axis in files.field_of(travel, "axes", list, []) if travel else []:
        if isinstance(axis, dict):
            keys = ("counter_steps", "room_down_steps", "room_up_steps", "share_left", "hours_left",
                    "drift_steps_per_h", "drift_sd_steps_per_h")  # fmt: skip
            rows.append({"axis": str(axis.get("axis")), **{k: _number(axis.get(k)) for k in keys}})
    return rows


def _dark_spans(events: list[dict[str, Any]]) -> list[list[float | None]]:
    """[start, end] hours of each laser pause (end None while it lasts)."""
    spans: list[list[float | None]] = []
    for event in events:
        if event["kind"] == "laser_pause":
            spans.append([event["hours"], None])
        elif event["kind"] == "laser_resume" and spans and spans[-1][1] is None:
            spans[-1][1] = event["hours"]
    return spans


# -- a training run, and the episodes of align / rollout -------------------------------------------------------------
def episode_series(db: sqlite3.Connection) -> dict[str, Any]:
    """Success and fail rates and the normalised return over the last :data:`WINDOW_EPISODES`, against steps."""
    if "episodes" not in files.tables(db):
        return episode_series_empty()
    rows = db.execute(
        "SELECT end_step, outcome = 'goal', outcome = 'fail', normalized_return FROM episodes ORDER BY episode"
    ).fetchall()
    if not rows:
        return episode_series_empty()
    data = np.asarray([[np.nan if v is None else float(v) for v in row] for row in rows], dtype=np.float64)
    window = min(WINDOW_EPISODES, len(data))
    kernel = np.ones(window)

    def rolling(column: np.ndarray) -> np.ndarray:
        valid = np.isfinite(column)
        sums = np.convolve(np.where(valid, column, 0.0), kernel)[: len(column)]
        counts = np.convolve(valid.astype(float), kernel)[: len(column)]
        with np.errstate(invalid="ignore", divide="ignore"):
            return sums / counts

    keep = np.unique(np.linspace(0, len(data) - 1, min(len(data), MAX_POINTS)).round().astype(int))
    return {
        "steps": clean(data[keep, 0]),
        "success": clean(rolling(data[:, 1])[keep]),
        "fail": clean(rolling(data[:, 2])[keep]),
        "normalized_return": clean(rolling(data[:, 3])[keep]),
        "episodes": len(data),
        "window": window,
    }


def learner_series(db: sqlite3.Connection) -> dict[str, Any]:
    """Gradient updates per table step of the asynchronous learner, in at most :data:`MAX_POINTS` buckets."""
    if "updates" not in files.columns(db, "steps"):
        return {"steps": [], "updates": []}
    count = db.execute("SELECT COUNT(*) FROM steps WHERE updates IS NOT NULL").fetchone()[0]
    if not count:
        return {"steps": [], "updates": []}
    rows = db.execute(
        "SELECT MAX(step), AVG(updates) FROM steps WHERE updates IS NOT NULL GROUP BY (step - 1) / ? ORDER BY 1",
        (_bucket(int(count)),),
    ).fetchall()
    return {"steps": clean(r[0] for r in rows), "updates": clean(r[1] for r in rows)}


def _run(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    page: dict[str, Any] = {"episodes": episode_series_empty(), "evaluations": [], "learner": {}, "events": []}
    # What `fibercouple evaluate` wrote (until-goal, episodes, shift), beside the evaluations during training.
    page["evaluation_files"] = evaluations_in(entry.folder / RUN_EVALUATIONS, prefix=f"{RUN_EVALUATIONS}/")
    if regular_file(entry.folder, layout.STEPLOG) is None:
        return page
    with open_log(entry.folder, layout.STEPLOG) as db:
        names = files.tables(db)
        page["episodes"] = episode_series(db)
        if "evaluations" in names:
            rows = db.execute(
                "SELECT step, goal, episodes, p_goal, p_fail, median_steps_to_goal FROM evaluations ORDER BY step"
            ).fetchall()
            page["evaluations"] = [
                dict(zip(("step", "goal", "episodes", "p_goal", "p_fail", "median_steps"), clean(r), strict=True))
                for r in rows[-MAX_POINTS:]
            ]
        if "steps" in names:
            page["learner"] = learner_series(db)
        page["events"] = _events(db, "step")
    return page


def episode_series_empty() -> dict[str, Any]:
    """The episode series of a run that has none yet."""
    return {"steps": [], "success": [], "fail": [], "normalized_return": [], "episodes": 0}


def _episodes(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    page = _run(catalog, entry)
    with open_log(entry.folder, layout.STEPLOG) as db:
        rows = (
            db.execute(
                "SELECT episode, steps, start_power, end_power, outcome FROM episodes ORDER BY episode DESC "
                f"LIMIT {MAX_ROWS}"
            ).fetchall()
            if "episodes" in files.tables(db)
            else []
        )
    page["episode_rows"] = [
        {"episode": e, "steps": n, "start_power": clean([p0])[0], "end_power": clean([p1])[0], "outcome": str(o)}
        for e, n, p0, p1, o in reversed(rows)
    ]
    return page


# -- a study, a commissioning ------------------------------------------------------------------------------------
def _documents(folder: Path, names: tuple[str, ...]) -> list[str]:
    return [name for name in names if regular_file(folder, name) is not None]


def _subfolders(folder: Path) -> list[Path]:
    """The real folders in ``folder`` (links left out), by name."""
    try:
        if folder.is_symlink() or not folder.is_dir():
            return []
        return sorted(p for p in folder.iterdir() if p.is_dir() and not p.is_symlink())
    except OSError:
        return []


def _study(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    runs = []
    for run in study_runs(entry.folder):
        child = catalog.child(entry, run)
        found = catalog.resolve(child) if child else None
        runs.append(
            {
                "name": run.name,
                "id": child,
                "status": study_run_status(run),
                "state": None if found is None else found.state,
            }
        )
    study = files.read_toml(entry.folder, layout.STUDY) or {}
    started = {run["name"] for run in runs}
    planned = files.field_of(study, "runs", list, [])
    runs += [{"name": str(n), "id": None, "status": "pending", "state": None} for n in planned if str(n) not in started]
    report = read_text(entry.folder, "report.md") if regular_file(entry.folder, "report.md") else None
    return {"runs": runs, "report": report, "files": _documents(entry.folder, ("curves.png", "bars.png", "curves.csv"))}


def _commission(catalog: Catalog, entry: Entry) -> dict[str, Any]:
    data = read_json(entry.folder, layout.COMMISSION)
    stages = []
    for name, stage in (data.get("stages") or {}).items():
        if isinstance(stage, dict):
            stages.append(
                {
                    "name": str(name),
                    "status": str(stage.get("status")),
                    "wall_s": _number(stage.get("wall_s")),
                    "table_s": _number(stage.get("table_s")),
                    "moves": stage.get("moves") if isinstance(stage.get("moves"), int) else None,
                    "note": str(stage.get("note") or ""),
                }
            )
    agents = []
    for name in _subfolders(entry.folder / "agent"):  # agent/<name>/pretrain and agent/<name>/fine-tune
        for run in _subfolders(name):
            child = catalog.child(entry, run)
            if child:
                agents.append({"name": f"{name.name}/{run.name}", "id": child})
    figures = _documents(
        entry.folder,
        tuple(f"figures/{n}" for n in ("scans.png", "play.png", "coupling.png", "align_trace.png")),
    )
    return {
        "stages": stages,
        "agents": agents,
        "files": _documents(entry.folder, ("report.html", "report.md", "my-table.toml", "testbed.toml")) + figures,
    }


DETAILS = {
    "hold": _hold,
    "run": _run,
    "episodes": _episodes,
    "study": _study,
    "commission": _commission,
    "compare": lambda catalog, entry: compare_page(entry),
    "evaluations": lambda catalog, entry: evaluations_page(entry),
}
