"""A hold's readings as the page shows them, reduced in SQLite and never loaded whole.

A log written by :class:`fibercouple.store.holdlog.HoldLog` carries a summary row per block of readings
(``reading_blocks``); when those blocks account for every reading, the figures and the plotted buckets are read
from them (a month of readings at one per second is 26 000 blocks). A log without them (an older one, or one whose
blocks do not add up) is reduced from its readings, which takes seconds at millions of rows.
"""

from __future__ import annotations

import math
import sqlite3
from dataclasses import dataclass
from typing import Any

import numpy as np

from fibercouple.serve import files

#: The most readings a block of an untrusted log may claim to hold.
_MAX_BLOCK_READINGS = 1_000_000


@dataclass(frozen=True)
class Blocks:
    """The blocks of a log that account for all of its readings."""

    size: int  # readings per block
    threshold: float | None  # the threshold their ``above_s`` counts (None: not counted)


def finite(value: Any) -> float | None:
    """A finite float of an untrusted value, else None."""
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer beyond any float (10**400)
        return None
    return number if math.isfinite(number) else None


def blocks_of(db: sqlite3.Connection) -> Blocks | None:
    """The log's blocks if they summarise every reading it holds, else None."""
    if not {"readings", "reading_blocks", "log_meta"} <= files.tables(db):
        return None
    meta = dict(db.execute("SELECT key, value FROM log_meta LIMIT 16").fetchall())
    size = meta.get("block_readings")
    if not isinstance(size, int) or not 1 <= size <= _MAX_BLOCK_READINGS:
        return None
    (last_row,) = db.execute("SELECT MAX(rowid) FROM readings").fetchone()
    (counted,) = db.execute("SELECT SUM(n) FROM reading_blocks").fetchone()
    if not isinstance(last_row, int) or counted != last_row:
        return None  # readings the blocks do not know of (or blocks without readings): reduce the readings
    return Blocks(size, finite(meta.get("threshold")))


def hold_figures(db: sqlite3.Connection, threshold: float | None) -> dict[str, Any]:
    """Count, first and last time, last power and share of time at or above ``threshold`` of a hold's readings.

    Each reading holds until the next, as :func:`fibercouple.store.holdlog.fraction_above` counts it.
    """
    blocks = blocks_of(db)
    th = finite(threshold)
    if blocks is None:
        count, first_s, last_s = db.execute("SELECT COUNT(*), MIN(time_s), MAX(time_s) FROM readings").fetchone()
    else:
        count, first_s, last_s, span, above = db.execute(
            "SELECT SUM(n), MIN(first_time_s), MAX(last_time_s), SUM(span_s), SUM(above_s) FROM reading_blocks"
        ).fetchone()
    out: dict[str, Any] = {"count": int(count or 0), "first_s": first_s, "last_s": last_s}
    if not out["count"]:
        return out
    out["last_power"] = db.execute("SELECT power FROM readings ORDER BY rowid DESC LIMIT 1").fetchone()[0]
    out["fraction_above"] = None
    if th is None:
        return out
    if blocks is None or blocks.threshold != th or above is None:
        above, span = db.execute(
            "SELECT SUM(CASE WHEN power >= ? THEN span ELSE 0 END), SUM(span) FROM (SELECT power, "
            "COALESCE(LEAD(time_s) OVER (ORDER BY rowid), time_s) - time_s AS span FROM readings)",
            (th,),
        ).fetchone()
    if isinstance(span, int | float) and span > 0:
        out["fraction_above"] = finite(above / span)
    else:
        first = db.execute("SELECT power FROM readings ORDER BY rowid LIMIT 1").fetchone()[0]
        out["fraction_above"] = float(first is not None and first >= th)
    return out


def hold_buckets(db: sqlite3.Connection, max_points: int) -> dict[str, Any]:
    """The readings in at most ``max_points`` buckets: hours since the first, lowest and highest power.

    ``per_point`` is how many readings a bucket holds (the last one fewer).
    """
    blocks = blocks_of(db)
    if blocks is None:
        count, first = db.execute("SELECT COUNT(*), MIN(rowid) FROM readings").fetchone()
    else:
        count, first = db.execute("SELECT SUM(n), 1 FROM reading_blocks").fetchone()
    if not count:
        return {"hours": [], "low": [], "high": [], "readings": 0, "start_s": None}
    per_point = max(1, math.ceil(int(count) / max_points))
    start_s = db.execute("SELECT time_s FROM readings ORDER BY rowid LIMIT 1").fetchone()[0]
    if blocks is not None and per_point >= blocks.size:
        per_bucket = math.ceil(per_point / blocks.size)
        per_point = per_bucket * blocks.size
        rows = db.execute(
            "SELECT MIN(first_time_s), MIN(low), MAX(high) FROM reading_blocks GROUP BY block / ? ORDER BY MIN(block)",
            (per_bucket,),
        ).fetchall()
    else:
        rows = db.execute(
            "SELECT MIN(time_s), MIN(power), MAX(power) FROM readings GROUP BY (rowid - ?) / ? ORDER BY MIN(rowid)",
            (first, per_point),
        ).fetchall()
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return {
        "hours": clean((data[:, 0] - start_s) / 3600),
        "low": clean(data[:, 1]),
        "high": clean(data[:, 2]),
        "readings": int(count),
        "per_point": per_point,
        "start_s": float(start_s),
    }


def clean(values: Any) -> list[float | None]:
    """Numbers for JSON: NaN and infinities become None (JSON has neither)."""
    return [float(v) if v is not None and math.isfinite(float(v)) else None for v in values]
