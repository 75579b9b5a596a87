"""A crash-safe log of every step, episode and evaluation of a run, in SQLite.

Rows are committed as they happen (SQLite in WAL mode), so a crash or a killed process loses nothing that was
logged. When a run resumes from a checkpoint older than its last logged step, :meth:`StepLog.set_aside_after` moves
the rows that the checkpoint does not cover into tables of their own, so the log describes one consistent history and
no measured step is ever lost.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.errors import RunDirError

#: The layout of the log; ``PRAGMA user_version`` holds it. Version 1 (fibercouple 0.1.0) named the episodes'
#: return column ``return``; version 2 had no ``source`` column; version 3 no learner columns. All are migrated on open.
SCHEMA_VERSION = 4

_SCHEMA = """
CREATE TABLE IF NOT EXISTS steps (
    step INTEGER PRIMARY KEY,          -- training step, 1-based
    episode INTEGER NOT NULL,
    t INTEGER NOT NULL,                -- step within the episode, 1-based
    goal REAL, power REAL, reward REAL,
    p_ave REAL, p_max REAL, x_max REAL, -- in-motion statistics of the move
    action_steps TEXT,                  -- JSON list, the command sent (steps)
    positions_steps TEXT,               -- JSON list, counters after the move (steps)
    clipped_axes INTEGER, time_s REAL, outcome TEXT,
    source TEXT,                        -- NULL: the agent; "demo:<aligner>": a demonstration
    updates INTEGER,                    -- asynchronous learner: gradient updates during the step (NULL: sync)
    learn_s REAL, wait_s REAL           -- its wall time learning, and waiting for the bench after that (s)
);
CREATE TABLE IF NOT EXISTS episodes (
    episode INTEGER PRIMARY KEY,
    start_step INTEGER, end_step INTEGER, steps INTEGER,
    start_power REAL, end_power REAL, outcome TEXT, goal REAL,
    episode_return REAL, normalized_return REAL,
    reset_moves INTEGER, reset_s REAL, reset_phases TEXT, time_s REAL,
    source TEXT
);
CREATE TABLE IF NOT EXISTS evaluations (
    step INTEGER, goal REAL, episodes INTEGER, p_goal REAL, p_fail REAL,
    mean_final_power REAL, mean_return REAL, median_steps_to_goal REAL, wall_s REAL
);
CREATE TABLE IF NOT EXISTS events (wall_time TEXT, step INTEGER, kind TEXT, message TEXT);
"""

_EPISODE_COLUMNS = (
    "episode",
    "start_step",
    "end_step",
    "steps",
    "start_power",
    "end_power",
    "outcome",
    "goal",
    "episode_return",
    "normalized_return",
    "reset_moves",
    "reset_s",
    "reset_phases",
    "time_s",
    "source",
)
_EVALUATION_COLUMNS = (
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


def _insert(table: str, columns: Sequence[str], replace: bool = False) -> str:
    verb = "INSERT OR REPLACE" if replace else "INSERT"
    return f"{verb} INTO {table} ({', '.join(columns)}) VALUES ({', '.join(':' + c for c in columns)})"


class DamagedLogError(RunDirError):
    """A step log that SQLite cannot read (a truncated copy, a file of something else); the message says what to do."""


class StepLog:
    """The SQLite log of one run (``steps.sqlite`` in the run folder)."""

    def __init__(self, path: str | Path) -> None:
        """Open (or create) the log at ``path``, migrating a log of an older layout."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        try:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._open_schema()
            self._db.execute("SELECT COUNT(*) FROM steps").fetchone()  # a half-written file fails here
        except sqlite3.DatabaseError as err:
            self._db.close()
            raise DamagedLogError(
                f"the step log {self.path} is damaged ({err}); nothing was changed in it. `fibercouple train "
                "--resume` keeps it aside and continues from the last checkpoint with a new log"
            ) from None

    def _open_schema(self) -> None:
        version = int(self._db.execute("PRAGMA user_version").fetchone()[0])
        tables = {row[0] for row in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if version > SCHEMA_VERSION:
            self._db.close()
            raise RunDirError(
                f"{self.path} was written by a newer fibercouple (step log version {version}, this one reads up to "
                f"{SCHEMA_VERSION}); upgrade fibercouple to continue this run"
            )
        if version < 2 and "episodes" in tables:
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(episodes)")}
            if "return" in columns:
                self._db.execute('ALTER TABLE episodes RENAME COLUMN "return" TO episode_return')
        for table in ("steps", "episodes"):
            if version < 3 and table in tables:
                columns = {row[1] for row in self._db.execute(f"PRAGMA table_info({table})")}
                if "source" not in columns:
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN source TEXT")
        if version < 4 and "steps" in tables:
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(steps)")}
            for column, kind in (("updates", "INTEGER"), ("learn_s", "REAL"), ("wait_s", "REAL")):
                if column not in columns:
                    self._db.execute(f"ALTER TABLE steps ADD COLUMN {column} {kind}")
        self._db.executescript(_SCHEMA)
        self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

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
        source: str | None = None,
        learner: dict[str, float] | None = None,
    ) -> None:
        """One step of training (``step`` is 1-based); a step logged again replaces the first row.

        :param source: None for the agent's own steps, ``demo:<aligner>`` for a demonstration.
        :param learner: the asynchronous learner's figures for the step (``updates``, ``learn_s``, ``wait_s``).
        """
        row = {
            "step": step,
            "episode": episode,
            "t": t,
            "goal": goal,
            "power": power,
            "reward": reward,
            "p_ave": p_ave,
            "p_max": p_max,
            "x_max": x_max,
            "action_steps": json.dumps([int(a) for a in action_steps]),
            "positions_steps": json.dumps([int(p) for p in positions_steps]),
            "clipped_axes": clipped_axes,
            "time_s": time_s,
            "outcome": outcome,
            "source": source,
            "updates": None if learner is None else int(learner["updates"]),
            "learn_s": None if learner is None else float(learner["learn_s"]),
            "wait_s": None if learner is None else float(learner["wait_s"]),
        }
        self._db.execute(_insert("steps", tuple(row), replace=True), row)

    def log_env_step(
        self, step: int, episode: int, t: int, reward: float, info: dict[str, Any], source: str | None = None
    ) -> None:
        """:meth:`log_step` from a FiberCouplingEnv step's ``info`` (its in-motion statistics computed here)."""
        samples = np.asarray(info["in_motion_power"], dtype=np.float64)
        peak = int(samples.argmax())
        self.log_step(
            step=step,
            episode=episode,
            t=t,
            goal=info["goal"],
            power=info["power"],
            reward=reward,
            p_ave=float(samples.mean()),
            p_max=float(samples[peak]),
            x_max=peak / max(1, samples.size - 1),
            action_steps=info["sent_steps"],
            positions_steps=info["positions_steps"],
            clipped_axes=info["clipped_axes"],
            time_s=info["time_s"],
            outcome=info["outcome"],
            source=source,
            learner=info.get("learner"),
        )

    def log_episode(self, **row: Any) -> None:
        """One ended episode, with the columns of the ``episodes`` table as keywords."""
        values: dict[str, Any] = {c: row[c] for c in _EPISODE_COLUMNS if c != "source"}
        values["reset_phases"] = json.dumps(list(values["reset_phases"]))
        values["source"] = row.get("source")  # None: the agent's own episode
        self._db.execute(_insert("episodes", _EPISODE_COLUMNS, replace=True), values)

    def log_evaluation(self, **row: Any) -> None:
        """One evaluation, with the columns of the ``evaluations`` table as keywords."""
        self._db.execute(_insert("evaluations", _EVALUATION_COLUMNS), {c: row[c] for c in _EVALUATION_COLUMNS})

    def log_event(self, step: int, kind: str, message: str) -> None:
        """An event of the run (checkpoint, resume, pause, error…), with the wall time."""
        now = datetime.now(UTC).isoformat(timespec="seconds")
        self._db.execute(
            _insert("events", ("wall_time", "step", "kind", "message")),
            {"wall_time": now, "step": step, "kind": kind, "message": message},
        )

    def set_aside_after(self, step: int, why: str) -> tuple[int, int, int]:
        """Move what happened after training step ``step`` into tables of its own; nothing is deleted.

        A resume from the checkpoint at ``step`` calls it. The rows go to ``set_aside_steps``,
        ``set_aside_episodes`` and ``set_aside_evaluations`` (the same columns, plus ``set_aside_at`` and ``why``),
        so that the log's own tables describe one history and the measurements of the other are kept.

        :returns: the number of steps moved and their first and last step (0, 0, 0: none).
        """
        first, last, count = self._db.execute(
            "SELECT COALESCE(MIN(step), 0), COALESCE(MAX(step), 0), COUNT(*) FROM steps WHERE step > ?", (step,)
        ).fetchone()
        now = datetime.now(UTC).isoformat(timespec="seconds")
        with self._db:
            for table, column in (("steps", "step"), ("episodes", "end_step"), ("evaluations", "step")):
                aside = f"set_aside_{table}"
                self._db.execute(
                    f"CREATE TABLE IF NOT EXISTS {aside} AS SELECT *, '' AS set_aside_at, '' AS why FROM {table} "
                    "WHERE 0"
                )
                self._db.execute(
                    f"INSERT INTO {aside} SELECT *, ?, ? FROM {table} WHERE {column} > ?", (now, why, step)
                )
                self._db.execute(f"DELETE FROM {table} WHERE {column} > ?", (step,))
        return int(count), int(first), int(last)

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        """The rows of a read query.

        :raises DamagedLogError: a page of the log that SQLite cannot read (found only when a query reaches it).
        """
        try:
            return list(self._db.execute(sql, params))
        except sqlite3.DatabaseError as err:
            if isinstance(err, sqlite3.OperationalError) and "malformed" not in str(err):
                raise  # a query of the caller's, not the file's fault
            raise self._damaged(err) from None

    def check_intact(self) -> None:
        """Read every page of the log (SQLite's quick check): a damaged one is found before anything is written.

        :raises DamagedLogError: naming what SQLite found.
        """
        try:
            found = [row[0] for row in self._db.execute("PRAGMA quick_check(3)")]
        except sqlite3.DatabaseError as err:
            raise self._damaged(err) from None
        if found != ["ok"]:
            raise self._damaged("; ".join(str(f) for f in found))

    def _damaged(self, what: object) -> DamagedLogError:
        return DamagedLogError(
            f"the step log {self.path} is damaged ({what}); nothing was changed in it. `fibercouple train --resume` "
            "keeps it aside and continues from the last checkpoint with a new log"
        )

    def close(self) -> None:
        """Close the database (every row is already committed)."""
        self._db.close()
