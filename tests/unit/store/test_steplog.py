"""The step log: named columns, a schema version, and logs of the older layout migrated on open."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from fibercouple.errors import RunDirError
from fibercouple.store.steplog import SCHEMA_VERSION, StepLog

EPISODE = {
    "episode": 0,
    "start_step": 1,
    "end_step": 3,
    "steps": 3,
    "start_power": 0.3,
    "end_power": 0.9,
    "outcome": "goal",
    "goal": 0.85,
    "episode_return": 12.5,
    "normalized_return": 0.4,
    "reset_moves": 2,
    "reset_s": 1.5,
    "reset_phases": ("reverse", "walk_down"),
    "time_s": 3.9,
}


def test_rows_land_in_their_named_columns(tmp_path: Path) -> None:
    log = StepLog(tmp_path / "steps.sqlite")
    log.log_episode(**EPISODE)
    log.log_event(3, "checkpoint", "step_000000003")
    assert log.query("SELECT episode_return, outcome, reset_phases FROM episodes") == [
        (12.5, "goal", '["reverse", "walk_down"]')
    ]
    assert log.query("SELECT step, kind, message FROM events") == [(3, "checkpoint", "step_000000003")]
    assert log.query("PRAGMA user_version") == [(SCHEMA_VERSION,)]
    log.close()


def test_a_log_of_the_first_layout_is_migrated(tmp_path: Path) -> None:
    path = tmp_path / "steps.sqlite"
    with sqlite3.connect(path) as db:  # the layout of fibercouple 0.1.0: no version, a column named "return"
        db.execute(
            "CREATE TABLE episodes (episode INTEGER PRIMARY KEY, start_step INTEGER, end_step INTEGER, steps INTEGER, "
            "start_power REAL, end_power REAL, outcome TEXT, goal REAL, return REAL, normalized_return REAL, "
            "reset_moves INTEGER, reset_s REAL, reset_phases TEXT, time_s REAL)"
        )
        db.execute("INSERT INTO episodes VALUES (0, 1, 3, 3, 0.3, 0.9, 'goal', 0.85, 7.0, 0.2, 0, 0, '[]', 1)")
    log = StepLog(path)
    log.log_episode(**{**EPISODE, "episode": 1})
    assert log.query("SELECT episode, episode_return FROM episodes ORDER BY episode") == [(0, 7.0), (1, 12.5)]
    assert log.query("PRAGMA user_version") == [(SCHEMA_VERSION,)]
    log.close()


def test_a_log_of_a_newer_layout_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "steps.sqlite"
    with sqlite3.connect(path) as db:
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(RunDirError, match=f"step log version {SCHEMA_VERSION + 1}.*upgrade fibercouple"):
        StepLog(path)


def test_json_files_hold_null_where_a_figure_does_not_exist(tmp_path: Path) -> None:
    import json

    import numpy as np

    from fibercouple.store.jsonfile import write_json

    path = write_json(
        tmp_path / "s.json", {"median": float("nan"), "p90": np.float64("inf"), "n": np.int64(3), "a": [1.5]}
    )
    strict = json.loads(path.read_text(), parse_constant=lambda name: pytest.fail(f"bare {name} in the file"))
    assert strict == {"median": None, "p90": None, "n": 3, "a": [1.5]}
