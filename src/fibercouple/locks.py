"""Locks that keep a second process off a run folder or off the table, released by the OS when a process dies.

A lock is an OS file lock (``fcntl.flock`` on POSIX, ``msvcrt.locking`` on Windows) on a small file that also holds
the holder's PID and command line, so that a refused process can say who holds it. A crash, ``kill -9`` or a power
cut releases it: no stale lock ever needs deleting by hand. Like :mod:`fibercouple.errors`, this module imports
nothing of the package's layers, so every layer may use it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import IO

from fibercouple.errors import InUseError, LockFileError

if sys.platform == "win32":  # pragma: no cover - the lab PCs that run Windows
    import msvcrt

    def _try_lock(fh: IO[str]) -> bool:
        try:
            fh.seek(0)
            msvcrt.locking(fh.fileno(), msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True

    def _unlock(fh: IO[str]) -> None:
        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_UNLCK, 1)

else:
    import fcntl

    def _try_lock(fh: IO[str]) -> bool:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        return True

    def _unlock(fh: IO[str]) -> None:
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def this_process() -> str:
    """``PID <n> (<command line>)``: how a lock names its holder."""
    return f"PID {os.getpid()} ({' '.join(sys.argv) or sys.executable})"


class ProcessLock:
    """An exclusive lock on ``path`` for the life of this process (or until :meth:`release`).

    :param what: what the lock protects, for the message of a refused process (e.g. ``"the run runs/sac-1"``).
    """

    def __init__(self, path: str | Path, what: str) -> None:
        """Take the lock at once, or raise :class:`~fibercouple.errors.InUseError` naming its holder."""
        self.path = Path(path)
        self.what = what
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fh = self.path.open("a+", encoding="utf-8")
        except OSError as err:
            hint = " (the folder of FIBERCOUPLE_LOCK_DIR)" if os.environ.get("FIBERCOUPLE_LOCK_DIR") else ""
            raise LockFileError(
                f"the lock of {what} cannot be made at {self.path}{hint}: {err.strerror or err}; choose a folder "
                "this user can write"
            ) from None
        if not _try_lock(fh):
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise InUseError(f"{what} is in use by {holder}; wait for it to end or stop it first")
        fh.seek(0)
        fh.truncate()
        fh.write(this_process() + "\n")
        fh.flush()
        self._fh: IO[str] | None = fh

    @property
    def held(self) -> bool:
        """Whether this object still holds the lock."""
        return self._fh is not None

    def release(self) -> None:
        """Let another process take the lock (a second call does nothing)."""
        if self._fh is None:
            return
        fh, self._fh = self._fh, None
        try:
            fh.seek(0)
            fh.truncate()
            _unlock(fh)
        finally:
            fh.close()

    def __enter__(self) -> ProcessLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def in_use(path: str | Path) -> bool:
    """Whether a process holds the lock at ``path`` (a probe: the holder's line in the file is left as it is)."""
    path = Path(path)
    if not path.is_file():
        return False
    with path.open("a+", encoding="utf-8") as fh:
        if not _try_lock(fh):
            return True
        _unlock(fh)
    return False


def lock_dir() -> Path:
    """Where the table's locks live: ``$FIBERCOUPLE_LOCK_DIR``, or a folder in the system's temporary folder."""
    env = os.environ.get("FIBERCOUPLE_LOCK_DIR")
    if env:
        return Path(env)
    import tempfile

    return Path(tempfile.gettempdir()) / "fibercouple-locks"
