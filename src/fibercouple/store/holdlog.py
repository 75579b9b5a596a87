"""The log of ``fibercouple hold``: every power reading, every re-coupling and every event, in SQLite.

Readings are many (one per period, for days), so they are committed in batches of a few seconds of wall time; a
re-coupling and an event are committed as they end. A crash loses at most the last batch of readings.

Every axis's counter is logged as it changes: at the start, at every step and at the start and end of every
re-coupling, and at a reading when the counters moved since the last row (``counters``): the counters at any
reading are the last row at or before its time.

The writer also keeps a summary of every :data:`BLOCK_READINGS` readings (``reading_blocks``: their times, lowest,
highest and last power, and how long they held at or above the session's threshold), in the same transactions as
the readings, so ``fibercouple serve`` draws a month of readings from a few ten thousand rows instead of millions.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fibercouple.errors import RunDirError

_SCHEMA = """
CREATE TABLE IF NOT EXISTS readings (
    time_s REAL NOT NULL,        -- the bench's clock (s; simulated on the testbed)
    power REAL NOT NULL,         -- coupling efficiency
    phase TEXT NOT NULL          -- "watch": a periodic reading; "recouple": a step of a re-coupling
);
CREATE TABLE IF NOT EXISTS recouplings (
    id INTEGER PRIMARY KEY,
    start_time_s REAL, end_time_s REAL, seconds REAL,
    start_power REAL, end_power REAL,
    steps INTEGER, episodes INTEGER, reset_moves INTEGER,
    reached INTEGER              -- 1: the re-coupling goal was reached
);
CREATE TABLE IF NOT EXISTS events (wall_time TEXT, time_s REAL, kind TEXT, message TEXT);
CREATE TABLE IF NOT EXISTS reading_blocks (
    block INTEGER PRIMARY KEY,   -- readings with rowid in [block * BLOCK_READINGS + 1, (block + 1) * BLOCK_READINGS]
    n INTEGER NOT NULL,          -- readings in it so far
    first_time_s REAL, last_time_s REAL,
    low REAL, high REAL, last_power REAL,
    span_s REAL NOT NULL,        -- how long its readings held: each until the next reading (the last one too)
    above_s REAL                 -- the part of span_s at or above the threshold (NULL: no threshold)
);
CREATE TABLE IF NOT EXISTS log_meta (key TEXT PRIMARY KEY, value);
CREATE TABLE IF NOT EXISTS counters (
    time_s REAL NOT NULL,        -- the bench's clock (s)
    what TEXT NOT NULL,          -- "start", "reading", "recouple-start", "step", "recouple-end", "moved"
    steps TEXT NOT NULL          -- JSON list: every axis's counter (steps), in the order of log_meta's axis_names
);
"""
#: Readings a row of ``reading_blocks`` summarises.
BLOCK_READINGS = 100


@dataclass
class _Block:
    """The summary of one block of readings while it is written (a row of ``reading_blocks``)."""

    index: int
    n: int = 0
    first_time_s: float = 0.0
    last_time_s: float = 0.0
    low: float = float("inf")
    high: float = float("-inf")
    last_power: float = 0.0
    span_s: float = 0.0
    above_s: float = 0.0

    def row(self, counts_above: bool) -> tuple[object, ...]:
        above = self.above_s if counts_above else None
        return (self.index, self.n, self.first_time_s, self.last_time_s, self.low, self.high, self.last_power,
                self.span_s, above)  # fmt: skip


@dataclass(frozen=True)
class Recoupling:
    """One re-coupling: from the reading below the threshold to the goal (or giving up)."""

    start_time_s: float
    end_time_s: float
    start_power: float
    end_power: float
    steps: int
    episodes: int
    reset_moves: int
    reached: bool

    @property
    def seconds(self) -> float:
        """How long it took on the bench's clock (s)."""
        return self.end_time_s - self.start_time_s


class HoldLog:
    """The SQLite file of one ``hold`` session.

    :param path: the file; created if missing. A file of an earlier session is refused: each session has its own.
    :param commit_every_s: wall-clock seconds between commits of readings.
    :param threshold: the session's threshold (coupling efficiency): the blocks count the time at or above it.
    """

    def __init__(
        self,
        path: Path,
        commit_every_s: float = 5.0,
        threshold: float | None = None,
        axis_names: Sequence[str] = (),
    ) -> None:
        if path.exists():
            raise RunDirError(f"{path} exists: each hold session writes a folder of its own (choose another --out)")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        # The table's controllers report retries from their worker threads: one connection, one lock.
        self._db = sqlite3.connect(path, check_same_thread=False)
        self._lock = threading.RLock()
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(_SCHEMA)
        self.threshold = None if threshold is None else float(threshold)
        meta = {
            "block_readings": BLOCK_READINGS,
            "threshold": self.threshold,
            "axis_names": json.dumps(list(axis_names)),
        }
        self._db.executemany("INSERT INTO log_meta VALUES (?, ?)", meta.items())
        self._db.commit()
        self.commit_every_s = commit_every_s
        self._last_commit = time.monotonic()
        self._count = 0
        self._last: tuple[float, float] | None = None  # the previous reading (time_s, power)
        self._blocks: dict[int, _Block] = {}  # the blocks changed since the last commit
        self._last_counters: list[int] | None = None

    def reading(self, time_s: float, power: float, phase: str = "watch") -> None:
        """Log one reading (committed within ``commit_every_s``)."""
        time_s, power = float(time_s), float(power)
        with self._lock:
            self._db.execute("INSERT INTO readings VALUES (?, ?, ?)", (time_s, power, phase))
            self._summarise(time_s, power)
            if time.monotonic() - self._last_commit >= self.commit_every_s:
                self.commit()

    def _summarise(self, time_s: float, power: float) -> None:
        """Add a reading to its block; the previous reading held until now, in its own block."""
        index = self._count // BLOCK_READINGS
        self._count += 1
        if self._last is not None:
            previous = self._block((self._count - 2) // BLOCK_READINGS)
            held = time_s - self._last[0]
            previous.span_s += held
            if self.threshold is not None and self._last[1] >= self.threshold:
                previous.above_s += held
        block = self._block(index)
        if block.n == 0:
            block.first_time_s = time_s
        block.n += 1
        block.last_time_s, block.last_power = time_s, power
        block.low, block.high = min(block.low, power), max(block.high, power)
        self._last = (time_s, power)

    def counters(self, time_s: float, what: str, steps: ArrayLike, *, if_changed: bool = False) -> None:
        """Log every axis's counter (committed with the next batch; ``if_changed``: only if they moved)."""
        values = [int(v) for v in np.asarray(steps).ravel()]
        with self._lock:
            if if_changed and values == self._last_counters:
                return
            self._db.execute("INSERT INTO counters VALUES (?, ?, ?)", (float(time_s), what, json.dumps(values)))
            self._last_counters = values

    def _block(self, index: int) -> _Block:
        # A commit keeps the block that grows; the one before it is never needed again, so none is read back.
        return self._blocks.setdefault(index, _Block(index))

    def recoupling(self, rec: Recoupling) -> None:
        """Log a finished re-coupling (committed now, with the readings before it)."""
        with self._lock:
            self._insert_recoupling(rec)
            self.commit()

    def _insert_recoupling(self, rec: Recoupling) -> None:
        self._db.execute(
            "INSERT INTO recouplings (start_time_s, end_time_s, seconds, start_power, end_power, steps, episodes, "
            "reset_moves, reached) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                rec.start_time_s,
                rec.end_time_s,
                rec.seconds,
                rec.start_power,
                rec.end_power,
                rec.steps,
                rec.episodes,
                rec.reset_moves,
                int(rec.reached),
            ),
        )

    def event(self, time_s: float, kind: str, message: str) -> None:
        """Log an event (a laser pause, a device error, the stop), committed now."""
        wall = datetime.now(UTC).isoformat(timespec="seconds")
        with self._lock:
            self._db.execute("INSERT INTO events VALUES (?, ?, ?, ?)", (wall, float(time_s), kind, message))
            self.commit()

    def commit(self) -> None:
        """Write what is pending to the file: the readings and their blocks in one transaction."""
        with self._lock:
            if self._blocks:
                rows = [block.row(self.threshold is not None) for block in self._blocks.values()]
                self._db.executemany("INSERT OR REPLACE INTO reading_blocks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
                current = self._blocks.get((self._count - 1) // BLOCK_READINGS)
                self._blocks = {} if current is None else {current.index: current}  # the only one that grows
            self._db.commit()
            self._last_commit = time.monotonic()

    def close(self) -> None:
        """Commit and close the file."""
        with self._lock:
            self.commit()
            self._db.close()

    # -- reading back ------------------------------------------------------------------------------------------
    def readings(self) -> NDArray[np.float64]:
        """(time_s, power) of every reading, in order."""
        rows = self._db.execute("SELECT time_s, power FROM readings ORDER BY rowid").fetchall()
        return np.asarray(rows, dtype=np.float64).reshape(-1, 2)


def counter_rows(db: sqlite3.Connection) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The times (s) and counters (rows × axes) of a hold log's ``counters`` (empty for a log from before them)."""
    try:
        rows = db.execute("SELECT time_s, steps FROM counters ORDER BY rowid").fetchall()
    except sqlite3.OperationalError:  # a log written before the counters were
        rows = []
    times = np.asarray([r[0] for r in rows], dtype=np.float64)
    steps = [json.loads(r[1]) for r in rows]
    width = len(steps[0]) if steps else 0
    return times, np.asarray(steps, dtype=np.int64).reshape(len(steps), width)


def fraction_above(
    readings: NDArray[np.float64],
    threshold: float,
    end_time_s: float | None = None,
    dark_s: Sequence[tuple[float, float]] = (),
) -> float:
    """The share of time the power was at or above ``threshold``: each reading holds until the next one.

    :param readings: (time_s, power) rows in time order.
    :param end_time_s: when the last reading stops holding (default: its own time, so it does not count).
    :param dark_s: (start, end) of the spans the laser was off: they count neither way (no light to couple).
    """
    if len(readings) == 0:
        return float("nan")
    times = np.append(readings[:, 0], readings[-1, 0] if end_time_s is None else end_time_s)
    spans = np.diff(times) - dark_overlap_s(times[:-1], times[1:], dark_s)
    total = spans.sum()
    if total <= 0:
        return float(readings[0, 1] >= threshold)
    return float(spans[readings[:, 1] >= threshold].sum() / total)


def dark_overlap_s(
    starts: NDArray[np.float64], ends: NDArray[np.float64], dark_s: Sequence[tuple[float, float]]
) -> NDArray[np.float64]:
    """For each span [start, end]: the seconds of it that fall in one of the ``dark_s`` spans (disjoint)."""
    overlap = np.zeros(np.shape(starts), dtype=np.float64)
    for a, b in dark_s:
        overlap += np.clip(np.minimum(ends, b) - np.maximum(starts, a), 0.0, None)
    return overlap
