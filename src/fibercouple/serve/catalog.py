"""What the page shows: the folders under the served roots, each recognised by the files it holds.

| kind | recognised by | running while it holds |
|---|---|---|
| ``commission`` | ``commission.json`` | its ``.lock`` |
| ``study`` | ``study.toml`` | (one of its runs) the run's ``.lock`` |
| ``hold`` | ``hold.sqlite`` | its ``.lock`` |
| ``run`` | ``manifest.json`` and ``config.toml`` (``train``) | its ``.lock`` |
| ``episodes`` | ``steps.sqlite`` and ``config.toml`` (``align --out``, ``rollout --out``) | its ``.lock`` |
| ``compare`` | ``compare.json`` (``compare``) | (written at its end) |
| ``evaluations`` | ``<protocol>-step<N>.json`` (``evaluate`` of a shipped agent) | (written at its end) |

A running entry shows the PID its lock names and the command that stops it safely (``kill -TERM PID``); a failed
one, why it failed (its error, or its last error event).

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
from pathlib import Path
from typing import Any

from fibercouple.serve import results
from fibercouple.serve.entry import Entry
from fibercouple.serve.files import (
    UnreadableFileError,
    lock_held,
    lock_pid,
    regular_file,
)
from fibercouple.serve.summaries import SUMMARIES
from fibercouple.store import layout

KINDS = ("commission", "study", "hold", "run", "episodes", "compare", "evaluations")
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
    if has("compare.json"):
        return "compare"
    if results.is_evaluations(folder):
        return "evaluations"
    return None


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
            entry.pid = lock_pid(folder) if entry.state == "running" else None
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
