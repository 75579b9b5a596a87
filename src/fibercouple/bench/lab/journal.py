"""The table's journal: one line per command a person ran by hand that moved the mirrors.

Training, holding and commissioning keep their own logs in their folders; a ``lab move``, ``lab neutral``,
``lab find-light``, ``lab scan`` or ``lab dead-zone`` would otherwise leave no trace, and the next person at the table
could not tell why the counters are where they are. Each entry is a JSON line: when, who (user and process), the
command, the counters before and after, the power after, and whether it ended as planned.

The file is ``$FIBERCOUPLE_JOURNAL``, or ``table-journal.jsonl`` in the user's state folder (``$XDG_STATE_HOME``,
``~/.local/state`` by default; ``%LOCALAPPDATA%`` on Windows) under ``fibercouple``.
"""

from __future__ import annotations

import contextlib
import getpass
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any


def journal_path() -> Path:
    """Where the journal is (see the module docstring)."""
    given = os.environ.get("FIBERCOUPLE_JOURNAL")
    if given:
        return Path(given)
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local"))
    else:
        base = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state"))
    return base / "fibercouple" / "table-journal.jsonl"


def record(
    command: str,
    axis_names: Sequence[str],
    before_steps: Sequence[int],
    after_steps: Sequence[int] | None,
    power: float | None,
    outcome: str = "done",
    note: str = "",
) -> Path:
    """Append one entry; a journal that cannot be written is said on stderr, never fails the command."""
    entry: dict[str, Any] = {
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "user": _user(),
        "pid": os.getpid(),
        "command": command,
        "axes": list(axis_names),
        "before_steps": [int(x) for x in before_steps],
        "after_steps": None if after_steps is None else [int(x) for x in after_steps],
        "power": None if power is None else round(float(power), 6),
        "outcome": outcome,
    }
    if note:
        entry["note"] = note
    path = journal_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(entry, ensure_ascii=False) + "\n")
    except OSError as err:
        print(f"note: the table's journal {path} cannot be written ({err.strerror or err})", file=sys.stderr)
    return path


def read(last: int | None = None) -> list[dict[str, Any]]:
    """The journal's entries, oldest first (the ``last`` ones only); a damaged line is skipped."""
    path = journal_path()
    if not path.is_file():
        return []
    entries = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict):
            entries.append(value)
    return entries[-last:] if last else entries


def describe(entry: dict[str, Any]) -> str:
    """One entry in one line: when, who, what, where the axes went, the power after."""
    before, after = entry.get("before_steps") or [], entry.get("after_steps")
    moved = [
        f"{name} {b}→{a}" for name, b, a in zip(entry.get("axes", []), before, after or before, strict=False) if a != b
    ]
    where = ", ".join(moved) if moved else "no axis moved"
    power = entry.get("power")
    tail = f"; P {power:.4f}" if isinstance(power, int | float) else ""
    note = f" ({entry['note']})" if entry.get("note") else ""
    return (
        f"{entry.get('time', '?')} {entry.get('user', '?')} {entry.get('command', '?')}: {entry.get('outcome', '?')}, "
        f"{where}{tail}{note}"
    )


def _user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # no user name in the environment (a service): the process is named instead
        return "unknown"


@contextlib.contextmanager
def journaled(command: str, bench: Any) -> Iterator[dict[str, Any]]:
    """Record a command that moves in the table's journal: the counters before and after, how it ended.

    The body may put ``power`` (the reading after) and ``note`` into the dict it is given.
    """
    before = bench.positions_steps()
    told: dict[str, Any] = {}
    outcome = "failed"
    try:
        yield told
        outcome = "done"
    except KeyboardInterrupt:
        outcome = "stopped"
        raise
    finally:
        try:
            after = bench.positions_steps()
        except Exception:  # the table is gone: the journal says so rather than failing
            after = None
        record(command, bench.axis_names, before, after, told.get("power"), outcome, told.get("note", ""))
