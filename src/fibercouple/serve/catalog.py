"""What the page shows: the folders under the served roots, each recognised by the files it holds.

| kind | recognised by | running while it holds |
|---|---|---|
| ``commission`` | ``commission.json`` | its ``.lock`` |
| ``study`` | ``study.toml`` | (one of its runs) the run's ``.lock`` |
| ``hold`` | ``hold.sqlite`` | its ``.lock`` |
| ``run`` | ``manifest.json`` and ``config.toml`` (``train``) | its ``.lock`` |
| ``episodes`` | ``steps.sqlite`` and ``config.toml`` (``align --out``, ``rollout --out``) | its ``.lock`` |

An entry's id is ``<root number>/<path under the root>``; :func:`resolve` turns an id back into a folder only if it
lies under that root through real folders (no ``..``, no links) and is an entry, so a request cannot name any other
path. A folder that is an entry is not searched further: the runs of a study and the agents of a commissioning are
reached from their parent's page.
"""

from __future__ import annotations

import os
import stat
import threading
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fibercouple.serve import files
from fibercouple.serve.files import (
    UnreadableFileError,
    field_of,
    lock_held,
    open_log,
    read_json,
    read_toml,
    regular_file,
)
from fibercouple.serve.hold_series import finite, hold_figures
from fibercouple.store import layout

KINDS = ("commission", "study", "hold", "run", "episodes")
STATES = ("running", "finished", "stopped", "failed")
#: How deep under a root folders are searched, and how many at most (a served disk is not walked whole).
SEARCH_DEPTH = 3
SEARCH_LIMIT = 5000
#: The threads that read entries for the list, and how long the server's list waits for them (s).
WORKERS = 4
LIST_WAIT_S = 2.0
#: Folders that hold a run's internals, never entries.
_SKIP = {"checkpoints", "tb", "evaluations", "__pycache__", "node_modules"}


def kind_of(folder: Path) -> str | None:
    """The kind of entry ``folder`` is (see the module docstring), or None."""
    has = lambda name: regular_file(folder, name) is not None  # noqa: E731
    if has(layout.COMMISSION):
        return "commission"
    if has(layout.STUDY):
        return "study"
    if has(layout.HOLD_LOG):
        return "hold"
    if has(layout.CONFIG) and has(layout.MANIFEST):
        return "run"
    if has(layout.CONFIG) and has(layout.STEPLOG):
        return "episodes"
    return None


@dataclass
class Entry:
    """One folder the page shows."""

    id: str
    kind: str
    folder: Path
    name: str
    state: str = "stopped"
    updated: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    problem: str | None = None

    def public(self) -> dict[str, Any]:
        """What the page gets (no absolute paths of this machine)."""
        return {
            "id": self.id,
            "kind": self.kind,
            "name": self.name,
            "state": self.state,
            "updated": self.updated,
            "summary": self.summary,
            "figures": self.figures,
            "problem": self.problem,
        }


def signature(folder: Path) -> tuple[tuple[str, int, int], ...]:
    """The names, modification times and sizes of a folder's files: what changes when it is written."""
    out = []
    try:
        with os.scandir(folder) as it:
            for item in it:
                try:
                    st = item.stat(follow_symlinks=False)
                except OSError:
                    continue
                if stat.S_ISREG(st.st_mode):
                    out.append((item.name, st.st_mtime_ns, st.st_size))
    except OSError:
        return ()
    return tuple(sorted(out))


class Catalog:
    """The entries under ``roots``, their summaries cached until their files change.

    Safe to share between the server's threads. The list summarises entries in a pool of :data:`WORKERS` threads.

    :param list_wait_s: how long :meth:`entries` waits for them (None: until all are read); an entry still being read
        then (a huge log of an older version, a slow disk) shows as it was last read, or as being read, and a later
        list has it. The server waits :data:`LIST_WAIT_S`.
    """

    def __init__(self, roots: list[Path], list_wait_s: float | None = None) -> None:
        self.roots = [Path(r) for r in roots]
        self.list_wait_s = list_wait_s
        self._cache: dict[Path, tuple[Any, Entry]] = {}
        self._reading: dict[Path, tuple[Any, Future[Entry]]] = {}
        self._lock = threading.Lock()  # the two dicts above
        self._pool = ThreadPoolExecutor(WORKERS, thread_name_prefix="fibercouple-catalog")

    def entries(self) -> list[Entry]:
        """Every entry under the roots, newest first."""
        found = list(self._walk())
        out: list[Entry | None] = []
        waiting: dict[int, Future[Entry]] = {}
        for i, folder in found:
            sig = (signature(folder), lock_held(folder))
            entry, future, claimed = self._claim(folder, sig)
            if claimed and future is not None:
                self._pool.submit(self._fill, i, folder, sig, future)
            if future is not None:
                waiting[len(out)] = future
            out.append(entry)
        done, _ = wait(waiting.values(), timeout=self.list_wait_s)
        for k, future in waiting.items():
            out[k] = future.result() if future in done else self._still_reading(*found[k])
        alive = {folder for _, folder in found}
        with self._lock:
            self._cache = {k: v for k, v in self._cache.items() if k in alive}
        return sorted((e for e in out if e is not None), key=lambda e: e.updated, reverse=True)

    def _still_reading(self, root: int, folder: Path) -> Entry:
        with self._lock:
            cached = self._cache.get(folder)
        if cached is not None:
            return cached[1]  # as last read; the next list has it anew
        entry = self._bare(root, folder)
        entry.problem = "still being read (its files are large): the list shows it once read"
        return entry

    def _bare(self, root: int, folder: Path) -> Entry:
        rel = folder.relative_to(self.roots[root]).as_posix()
        shown = self.roots[root].name if rel == "." else rel
        return Entry(f"{root}/{rel}", kind_of(folder) or "run", folder, shown)

    def _walk(self) -> Iterator[tuple[int, Path]]:
        seen = 0
        for i, root in enumerate(self.roots):
            stack = [(root, 0)]
            while stack and seen < SEARCH_LIMIT:
                folder, depth = stack.pop()
                seen += 1
                if kind_of(folder) is not None:
                    yield i, folder
                    continue
                if depth >= SEARCH_DEPTH:
                    continue
                try:
                    with os.scandir(folder) as it:
                        subs = [
                            Path(d.path)
                            for d in it
                            if d.is_dir(follow_symlinks=False) and not d.name.startswith(".") and d.name not in _SKIP
                        ]
                except OSError:
                    continue
                stack.extend((sub, depth + 1) for sub in sorted(subs, reverse=True))

    def entry(self, root: int, folder: Path) -> Entry:
        """The entry of ``folder`` (under root number ``root``), summarised.

        A file that cannot be read, whatever it holds, makes an entry that says so, never an error of the page. Two
        threads asking for the same entry read it once.
        """
        sig = (signature(folder), lock_held(folder))
        entry, future, claimed = self._claim(folder, sig)
        if entry is not None:
            return entry
        assert future is not None
        if claimed:
            self._fill(root, folder, sig, future)
        return future.result()

    def _claim(self, folder: Path, sig: Any) -> tuple[Entry | None, Future[Entry] | None, bool]:
        """The cached entry of ``folder``; else the read in flight; else a new read for the caller to fill."""
        with self._lock:
            cached = self._cache.get(folder)
            if cached is not None and cached[0] == sig:
                return cached[1], None, False
            reading = self._reading.get(folder)
            if reading is not None and reading[0] == sig:
                return None, reading[1], False
            future: Future[Entry] = Future()
            self._reading[folder] = (sig, future)
            return None, future, True

    def _fill(self, root: int, folder: Path, sig: Any, future: Future[Entry]) -> None:
        try:
            entry = self._read(root, folder, sig)
        except BaseException as err:  # whoever waits on it is told, never left waiting
            future.set_exception(err)
            raise
        finally:
            with self._lock:
                if self._reading.get(folder, (None, None))[1] is future:
                    del self._reading[folder]
        with self._lock:
            self._cache[folder] = (sig, entry)
        future.set_result(entry)

    def _read(self, root: int, folder: Path, sig: Any) -> Entry:
        entry = self._bare(root, folder)
        entry.updated = max((s[1] for s in sig[0]), default=0) / 1e9
        try:
            SUMMARIES[entry.kind](entry)
        except (UnreadableFileError, KeyError, TypeError, ValueError, AttributeError, OverflowError) as err:
            entry.problem = f"cannot be read: {err}"
        except Exception as err:  # one crafted or broken file must not take the list down
            entry.problem = f"cannot be read: {type(err).__name__}: {str(err)[:200]}"
        return entry

    def resolve(self, entry_id: str) -> Entry | None:
        """The entry of an id from the page, or None if the id names no entry under its root."""
        root_text, _, rel = entry_id.partition("/")
        if not root_text.isdigit() or int(root_text) >= len(self.roots):
            return None
        root = self.roots[int(root_text)]
        parts = [] if rel in ("", ".") else rel.split("/")
        if len(parts) > 8 or any(p in ("", ".", "..") or "\\" in p or "\x00" in p for p in parts):
            return None
        folder = root
        for part in parts:
            folder = folder / part
            try:
                if not stat.S_ISDIR(os.lstat(folder).st_mode):
                    return None
            except (OSError, ValueError):  # ValueError: a name the OS cannot hold
                return None
        if kind_of(folder) is None:
            return None
        return self.entry(int(root_text), folder)

    def child(self, parent: Entry, sub: Path) -> str | None:
        """The id of an entry inside ``parent``'s folder (a study's run, a commissioning's agent), or None."""
        if kind_of(sub) is None:
            return None
        root = int(parent.id.split("/", 1)[0])
        return f"{root}/{sub.relative_to(self.roots[root]).as_posix()}"


# -- the summary of each kind -------------------------------------------------------------------------------------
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


def _last_event(db: Any) -> str | None:
    row = (
        db.execute("SELECT kind FROM events ORDER BY rowid DESC LIMIT 1").fetchone()
        if "events" in files.tables(db)
        else None
    )
    return None if row is None else str(row[0])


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
    last_event = None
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
            last_event = _last_event(db)
    entry.figures = figures
    study = read_json(entry.folder, layout.STUDY_RUN)
    total = entry.summary.get("steps")
    if lock_held(entry.folder):
        entry.state = "running"
    elif last_event == "error" or (isinstance(study, dict) and study.get("status") == "failed"):
        entry.state = "failed"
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
        last_event = _last_event(db)
    source = entry.summary["source"] or ""
    entry.summary["command"] = source.split(":", 1)[0] if ":" in source else None
    entry.state = "running" if lock_held(entry.folder) else "failed" if last_event == "error" else "finished"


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
        entry.state = {"duration": "finished", "error": "failed"}.get(str(summary.get("stopped_by")), "stopped")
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
}
