"""Reading the files of a served folder as untrusted input, and without disturbing the process that writes them.

Every file is opened only if it is a regular file (never through a symbolic link, which could point anywhere),
directly in a folder the catalog found under a served root, and read up to a size limit. Text formats are parsed by
the standard library's parsers (JSON, TOML), which build plain data and run nothing. SQLite logs are opened read-only
(``mode=ro``: WAL readers never block the writer), with the schema untrusted (``trusted_schema=OFF``: a crafted file
cannot make a query call functions hidden in views or triggers), ``query_only`` on, and a deadline on every query.
"""

from __future__ import annotations

import json
import os
import sqlite3
import stat
import sys
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import quote

from fibercouple.store import layout

#: The most a text file (JSON, TOML, Markdown) may hold to be read (bytes).
TEXT_LIMIT_BYTES = 4_000_000
#: How long one query of a log may run before it is abandoned (s): a crafted or huge file cannot hang the page.
QUERY_DEADLINE_S = 5.0


T = TypeVar("T")


def field_of(data: Any, key: str, kind: type[T], default: T) -> T:
    """``data[key]`` of an untrusted file if ``data`` is a table and the value is a ``kind``, else ``default``."""
    value = data.get(key) if isinstance(data, dict) else None
    return value if isinstance(value, kind) else default


class UnreadableFileError(Exception):
    """A file of a served folder that is missing, not a regular file, too large or not what its name says."""


def regular_file(folder: Path, name: str) -> Path | None:
    """``folder / name`` if it is a regular file, reached through real folders only, else None.

    :param name: a file name, or ``sub/file`` one folder down (``figures/scans.png``); a link anywhere on the way, a
        ``..``, an absolute name, a folder or a device gives None.
    """
    parts = name.split("/")
    if len(parts) > 2 or "\\" in name or "\x00" in name or any(part in ("", ".", "..") for part in parts):
        return None  # (a NUL byte is no file name the OS can hold)
    path = folder
    for depth, part in enumerate(parts, 1):
        path = path / part
        try:
            mode = os.lstat(path).st_mode
        except (OSError, ValueError):
            return None
        if not (stat.S_ISREG(mode) if depth == len(parts) else stat.S_ISDIR(mode)):
            return None
    return path


def read_bytes(folder: Path, name: str, limit: int = TEXT_LIMIT_BYTES) -> bytes:
    """The bytes of a regular file in ``folder``, refused above ``limit``.

    :raises UnreadableFileError: it is not a regular file, it is too large, or it cannot be read.
    """
    path = regular_file(folder, name)
    if path is None:
        raise UnreadableFileError(f"{name}: not a regular file")
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        raise UnreadableFileError(f"{name}: {err.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise UnreadableFileError(f"{name}: larger than {limit} bytes")
    return data


def read_text(folder: Path, name: str, limit: int = TEXT_LIMIT_BYTES) -> str:
    """A text file of ``folder`` (UTF-8, undecodable bytes replaced)."""
    return read_bytes(folder, name, limit).decode("utf-8", errors="replace")


def read_json(folder: Path, name: str) -> Any:
    """A JSON file of ``folder``, or None when it is missing, unreadable or not JSON."""
    try:
        return json.loads(read_text(folder, name))
    except (UnreadableFileError, ValueError, RecursionError):
        return None


def read_toml(folder: Path, name: str) -> dict[str, Any] | None:
    """A TOML file of ``folder``, or None when it is missing, unreadable or not TOML."""
    try:
        return tomllib.loads(read_text(folder, name))
    except (UnreadableFileError, tomllib.TOMLDecodeError, RecursionError):
        return None


#: The largest process id any system gives (Linux's limit is 2**22; a pid_t is 32 bits).
_PID_MAX = 2**31 - 1


def lock_pid(folder: Path, name: str = layout.LOCK) -> int | None:
    """The PID of the process that holds the lock file ``folder / name`` while it runs (else None), untouched.

    :class:`fibercouple.locks.ProcessLock` writes ``PID <n> (<command line>)`` into its file while it holds it and
    empties it on release; the OS releases a crashed holder's lock but leaves its line. So: an empty file is free, and
    a line names a holder that runs only if that PID lives and started before the line was written. Taking the lock
    to probe it could make a process that starts at that instant fail, and would write into the folder; reading does
    neither.
    """
    try:
        line = read_text(folder, name, limit=65_536).strip()
    except UnreadableFileError:
        return None
    if not line.startswith("PID "):
        return None
    pid_text = line[4:].split(" ", 1)[0]
    try:
        pid = int(pid_text)
    except ValueError:
        return None
    if not 0 < pid <= _PID_MAX:  # no process has it: a crafted or garbled line
        return None
    if sys.platform == "win32":  # pragma: no cover - os.kill would end the process there; ask the lock itself
        from fibercouple.locks import in_use

        return pid if in_use(folder / name) else None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # it lives, as another user
    started = _process_start_s(pid)
    if started is None:
        return pid
    try:  # a PID reused by a later program started after the holder wrote its line
        return pid if started <= os.lstat(folder / name).st_mtime + 1.0 else None
    except OSError:
        return None


def lock_held(folder: Path, name: str = layout.LOCK) -> bool:
    """Whether the process that wrote the lock file ``folder / name`` still runs (:func:`lock_pid`)."""
    return lock_pid(folder, name) is not None


def _process_start_s(pid: int) -> float | None:
    """When process ``pid`` started (s since the epoch), where ``/proc`` tells (Linux), else None."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        boot = next(
            float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines() if line.startswith("btime")
        )
    except (OSError, IndexError, StopIteration, ValueError):
        return None
    return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")


@contextmanager
def open_log(folder: Path, name: str) -> Iterator[sqlite3.Connection]:
    """A read-only connection to the SQLite log ``folder / name``, closed on exit.

    While its writer has it open the log has a ``-wal`` file, and a WAL reader sees every committed row without
    blocking the writer. A log whose writer closed it has none; it is then opened ``immutable`` so that reading it
    creates no ``-wal``/``-shm`` files in the folder.

    :raises UnreadableFileError: the file is not a regular file or not an SQLite database.
    """
    path = regular_file(folder, name)
    if path is None:
        raise UnreadableFileError(f"{name}: not a regular file")
    live = regular_file(folder, f"{name}-wal") is not None
    uri = f"file:{quote(str(path.resolve()))}?mode=ro" + ("" if live else "&immutable=1")
    try:
        db = sqlite3.connect(uri, uri=True, timeout=2.0, check_same_thread=False)
    except sqlite3.Error as err:
        raise UnreadableFileError(f"{name}: {err}") from None
    try:
        deadline = time.monotonic() + QUERY_DEADLINE_S
        db.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
        db.execute("PRAGMA trusted_schema = OFF")
        db.execute("PRAGMA query_only = ON")
        yield db
    except sqlite3.Error as err:
        raise UnreadableFileError(f"{name}: {err}") from None
    finally:
        db.close()


def tables(db: sqlite3.Connection) -> set[str]:
    """The names of the real tables of a log (views, which could compute anything, are not counted)."""
    return {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def columns(db: sqlite3.Connection, table: str) -> set[str]:
    """The columns of ``table`` (one of :func:`tables`)."""
    return {row[1] for row in db.execute(f'PRAGMA table_info("{table}")')}
