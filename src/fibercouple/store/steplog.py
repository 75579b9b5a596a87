"""A crash-safe log of every step, episode and evaluation of a run, in SQLite.

Rows are committed as they happen (SQLite in WAL mode), so a crash or a killed process loses nothing that was
logged. When a run resumes from a checkpoint, :meth:`StepLog.truncate_after` drops the rows of the steps that the
checkpoint does not cover, so the log always describes one consistent history.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

_SCHEMA = """
CREATE TABLE IF NOT EXISTS steps (
    step INTEGER PRIMARY KEY,          -- training step, 1-based
    episode INTEGER NOT NULL,
    t INTEGER NOT NULL,                -- step within the episode, 1-based
    goal REAL, power REAL, reward REAL,
    p_ave REAL, p_max REAL, x_max REAL, -- in-motion statistics of the move
    action_steps TEXT,                  -- JSON list, the command sent (steps)
    positions_steps TEXT,               -- JSON list, counters after the move (steps)
    clipped_axes INTEGER, time_s REAL, outcome TEXT
);
CREATE TABLE IF NOT EXISTS episodes (
    episode INTEGER PRIMARY KEY,
    start_step INTEGER, end_step INTEGER, steps INTEGER,
    start_power REAL, end_power REAL, outcome TEXT, goal REAL,
    return REAL, normalized_return REAL,
    reset_moves INTEGER, reset_s REAL, reset_phases TEXT, time_s REAL
);
CREATE TABLE IF NOT EXISTS evaluations (
    step INTEGER, goal REAL, episodes INTEGER, p_goal REAL, p_fail REAL,
    mean_final_power REAL, mean_return REAL, median_steps_to_goal REAL, wall_s REAL
);
CREATE TABLE IF NOT EXISTS events (wall_time TEXT, step INTEGER, kind TEXT, message TEXT);
"""


class StepLog:
    """The SQLite log of one run (``steps.sqlite`` in the run folder)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    def log_step(
        self,
        step: int,
        episode: int,
        t: int,
        goal: float,
        power: float,
        reward: float,
        p_ave: float,
        p_max: float,
        x_max: float,
        action_steps: Sequence[int],
        positions_steps: Sequence[int],
        clipped_axes: int,
        time_s: float,
        outcome: str | None,
    ) -> None:
        self._db.execute(
            "INSERT OR REPLACE INTO steps VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (
                step,
                episode,
                t,
                goal,
                power,
                reward,
                p_ave,
                p_max,
                x_max,
                json.dumps([int(a) for a in action_steps]),
                json.dumps([int(p) for p in positions_steps]),
                clipped_axes,
                time_s,
                outcome,
            ),
        )

    def log_episode(self, **row: Any) -> None:
        columns = (
            "episode",
            "start_step",
            "end_step",
            "steps",
            "start_power",
            "end_power",
            "outcome",
            "goal",
            "return",
            "normalized_return",
            "reset_moves",
            "reset_s",
            "reset_phases",
            "time_s",
        )
        values = [row[c] if c != "reset_phases" else json.dumps(list(row[c])) for c in columns]
        self._db.execute(f"INSERT OR REPLACE INTO episodes VALUES ({','.join('?' * len(columns))})", values)

    def log_evaluation(self, **row: Any) -> None:
        columns = (
            "step",
            "goal",
            "episodes",
            "p_goal",
            "p_fail",
            "mean_final_power",
            "mean_return",
            "median_steps_to_goal",
            "wall_s",
        )
        self._db.execute(f"INSERT INTO evaluations VALUES ({','.join('?' * len(columns))})", [row[c] for c in columns])

    def log_event(self, step: int, kind: str, message: str) -> None:
        now = datetime.now(UTC).isoformat(timespec="seconds")
        self._db.execute("INSERT INTO events VALUES (?,?,?,?)", (now, step, kind, message))

    def truncate_after(self, step: int) -> None:
        """Forget what happened after training step ``step`` (a resume from the checkpoint at ``step``)."""
        with self._db:
            self._db.execute("DELETE FROM steps WHERE step > ?", (step,))
            self._db.execute("DELETE FROM episodes WHERE end_step > ?", (step,))
            self._db.execute("DELETE FROM evaluations WHERE step > ?", (step,))

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        return list(self._db.execute(sql, params))

    def close(self) -> None:
        self._db.close()
