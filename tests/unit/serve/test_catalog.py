"""The catalog: every kind of folder found, with its state, summary and figures, from the files the commands write."""

from __future__ import annotations

import io
import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fibercouple.aligners import make_aligner
from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.holding import HoldSettings, hold_coupling
from fibercouple.locks import ProcessLock
from fibercouple.serve.catalog import Catalog
from fibercouple.serve.details import MAX_POINTS, detail
from fibercouple.serve.files import lock_held
from fibercouple.store.holdlog import HoldLog
from tests.conftest import make_cfg
from tests.unit.serve.conftest import write_run

ROOT = Path(__file__).resolve().parents[3]


def _hold(folder: Path) -> None:
    cfg = make_cfg("seed=3")
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    settings = HoldSettings(threshold=0.85, recouple_goal=0.9, period_s=10.0, duration_s=600.0)
    hold_coupling(make_env(cfg), aligner, settings, folder, name="quadratic", seed=3, stream=io.StringIO())


def test_each_kind_is_found_with_its_state_and_figures(tmp_path: Path) -> None:
    write_run(tmp_path / "runs" / "done", steps=40, total_steps=40, outcomes=["goal", "fail", "goal", "goal"])
    write_run(tmp_path / "runs" / "halfway", steps=20, total_steps=40, outcomes=["goal", "truncated"])
    write_run(tmp_path / "runs" / "broken", steps=20, total_steps=40, outcomes=["fail"], error=True)
    live = write_run(tmp_path / "runs" / "live", steps=10, total_steps=40, outcomes=["goal"])
    _hold(tmp_path / "runs" / "hold-1")
    lock = ProcessLock(live / ".lock", "the run")  # this process trains it, as far as the page can tell
    try:
        entries = {e.name: e for e in Catalog([tmp_path / "runs"]).entries()}
    finally:
        lock.release()
    assert {n: e.kind for n, e in entries.items()} == {
        "done": "run",
        "halfway": "run",
        "broken": "run",
        "live": "run",
        "hold-1": "hold",
    }
    assert {n: e.state for n, e in entries.items()} == {
        "done": "finished",
        "halfway": "stopped",
        "broken": "failed",
        "live": "running",
        "hold-1": "finished",
    }
    done = entries["done"]
    assert done.figures["steps"] == 40 and done.figures["episodes"] == 4
    assert done.figures["success"] == pytest.approx(0.75)
    assert done.figures["evaluation"] == {"step": 40, "p_goal": pytest.approx(0.7)}
    assert done.summary["steps"] == 40 and done.summary["algo"] == "tqc"  # the paper's default
    hold = entries["hold-1"]
    written = json.loads((tmp_path / "runs" / "hold-1" / "settings.json").read_text())
    assert written == {"coupler": "quadratic", "threshold": 0.85, "recouple_goal": 0.9, "period_s": 10.0,
                       "duration_s": 600.0, "max_episodes": 10, "travel_warning_s": 86400.0,
                       "travel_low_share": 0.1, "travel_fit_s": 86400.0}  # fmt: skip
    assert hold.summary["threshold"] == pytest.approx(0.85) and hold.summary["goal"] == pytest.approx(0.9)
    assert hold.figures["readings"] > 50 and 0 <= hold.figures["fraction_above"] <= 1
    assert "/" not in json.dumps(hold.public()["summary"])  # no path of this machine reaches the page
    newest_first = Catalog([tmp_path / "runs"]).entries()
    assert newest_first[0].name == "live"  # its lock was the last file written
    assert [e.updated for e in newest_first] == sorted((e.updated for e in newest_first), reverse=True)


def test_a_hold_that_runs_and_one_whose_process_died_are_told_apart(tmp_path: Path) -> None:
    folder = tmp_path / "h"
    folder.mkdir()
    log = HoldLog(folder / "hold.sqlite")
    log.reading(0.0, 0.9)
    log.commit()
    (folder / "settings.json").write_text(json.dumps({"coupler": "hill", "threshold": 0.8, "recouple_goal": 0.85}))
    lock = ProcessLock(folder / ".lock", "the hold")
    assert Catalog([tmp_path]).entries()[0].state == "running"
    log.reading(10.0, 0.7)
    log.commit()
    assert Catalog([tmp_path]).entries()[0].figures["readings"] == 2  # a live WAL reader sees committed rows
    lock.release()
    log.close()
    killed = subprocess.run(  # a holder killed with its line still in the lock file
        [sys.executable, "-c", f"import os; open({str(folder / '.lock')!r}, 'w').write(f'PID {{os.getpid()}} (x)')"],
        check=True,
    )
    assert killed.returncode == 0 and (folder / ".lock").read_text().startswith("PID ")
    entry = Catalog([tmp_path]).entries()[0]
    assert entry.state == "stopped"  # no summary.json: ended without writing it
    assert not {p.name for p in folder.iterdir()} & {"hold.sqlite-wal", "hold.sqlite-shm"}  # reading wrote nothing


def test_the_lock_is_read_never_taken(tmp_path: Path) -> None:
    lock_file = tmp_path / ".lock"
    assert not lock_held(tmp_path)
    lock_file.write_text("")
    assert not lock_held(tmp_path)  # released cleanly: emptied
    lock_file.write_text(f"PID {os.getpid()} (pytest)\n")
    assert lock_held(tmp_path)
    old = time.time() - 10 * 24 * 3600  # a line older than this process: its PID was reused by this one
    os.utime(lock_file, (old, old))
    assert not lock_held(tmp_path)
    lock_file.write_text("PID 2147483647 (gone)\n")
    assert not lock_held(tmp_path)
    lock_file.write_text("garbage")
    assert not lock_held(tmp_path)
    held = ProcessLock(tmp_path / "real.lock", "x")
    assert lock_held(tmp_path, "real.lock") and held.held
    held.release()
    assert not lock_held(tmp_path, "real.lock")


def test_a_week_of_readings_reaches_the_page_in_buckets_that_keep_every_dip(tmp_path: Path) -> None:
    folder = tmp_path / "week"
    folder.mkdir()
    log = HoldLog(folder / "hold.sqlite")
    times = np.arange(60_480) * 10.0  # a week, a reading every 10 s
    power = np.full(times.size, 0.9)
    power[31_337] = 0.42  # one low reading
    with log._db:
        log._db.executemany("INSERT INTO readings VALUES (?, ?, 'watch')", zip(times, power, strict=True))
    log.close()
    entry = Catalog([tmp_path]).entries()[0]
    series = detail(Catalog([tmp_path]), entry)["series"]
    assert series["readings"] == 60_480
    assert len(series["hours"]) <= MAX_POINTS and len(series["hours"]) == len(series["low"]) == len(series["high"])
    assert min(series["low"]) == pytest.approx(0.42) and max(series["high"]) == pytest.approx(0.9)
    assert series["hours"][0] == 0 and series["hours"][-1] == pytest.approx(times[-1] / 3600, abs=1.0)
    assert np.all(np.diff(series["hours"]) > 0)


def test_the_episodes_become_running_rates_over_the_last_hundred(tmp_path: Path) -> None:
    outcomes = ["fail"] * 100 + ["goal"] * 100
    write_run(tmp_path / "r", steps=10, total_steps=2000, outcomes=outcomes)
    catalog = Catalog([tmp_path])
    page = detail(catalog, catalog.entries()[0])
    episodes = page["episodes"]
    assert episodes["episodes"] == 200 and episodes["window"] == 100
    assert episodes["success"][0] == 0 and episodes["success"][-1] == 1 and episodes["fail"][-1] == 0
    middle = episodes["steps"].index(1500)  # after episode 150: 50 of the last 100 reached the goal
    assert episodes["success"][middle] == pytest.approx(0.5)
    assert episodes["normalized_return"][-1] == pytest.approx(0.5)
    assert page["learner"]["updates"] == [2.0] * 10 and page["learner"]["steps"] == list(range(1, 11))
    assert page["evaluations"][0]["p_goal"] == pytest.approx(0.7)


def test_studies_and_commissionings_and_the_episodes_of_align(tmp_path: Path) -> None:
    from fibercouple.commission.folder import CommissionFolder
    from fibercouple.studies.runner import open_study

    study = tmp_path / "studies" / "algos"
    open_study("algorithms", study, scale="smoke")
    write_run(study / "runs" / "sac-0", steps=40, total_steps=40, outcomes=["goal"])
    (study / "runs" / "sac-0" / "study_run.json").write_text(json.dumps({"status": "done"}))
    cfg = load_config(ROOT / "examples" / "lab-emulated.toml", [])
    commission = CommissionFolder.open(tmp_path / "commission" / "c1", cfg)
    commission.begin("check")
    commission.finish("check", {}, 10.0, 9.0, 8)
    commission.begin("first-light")
    commission.interrupt("first-light", "failed", "no light", 1.0)
    write_run(tmp_path / "commission" / "c1" / "agent" / "sac" / "pretrain", 40, 40, ["goal"])
    align = tmp_path / "runs" / "align-1"
    from fibercouple.store.logged_env import StepLogEnv

    env = StepLogEnv(make_env(make_cfg("env.max_episode_steps=3")), align, make_cfg(), "align:hill", lambda g: 1.0)
    env.reset(seed=0)
    for _ in range(3):  # moves that cannot end the episode early (an unseeded random one could lose the light)
        env.step(np.zeros(4, dtype=np.float32))
    running = {e.kind: e.state for e in Catalog([tmp_path]).entries()}
    env.close()
    catalog = Catalog([tmp_path])
    entries = {e.kind: e for e in catalog.entries()}
    assert running["episodes"] == "running" and entries["episodes"].state == "finished"
    assert entries["episodes"].summary["source"] == "align:hill" and entries["episodes"].figures["episodes"] == 1
    assert entries["study"].state == "stopped" and entries["study"].figures["done"] == 1  # one run of several
    assert entries["commission"].state == "failed" and entries["commission"].figures["done"] == 1
    assert "run" not in entries  # a study's runs and a commissioning's agents are inside their pages
    page = detail(catalog, entries["commission"])
    assert [(s["name"], s["status"]) for s in page["stages"][:3]] == [
        ("check", "done"),
        ("first-light", "failed"),
        ("scans", "pending"),
    ]
    assert page["agents"] == [{"name": "sac/pretrain", "id": "0/commission/c1/agent/sac/pretrain"}]
    assert catalog.resolve(page["agents"][0]["id"]).kind == "run"
    study_page = detail(catalog, entries["study"])
    assert {r["name"]: r["status"] for r in study_page["runs"]}["sac-0"] == "done"


def test_unreadable_files_are_a_problem_of_their_entry_not_of_the_page(tmp_path: Path) -> None:
    bad = tmp_path / "bad-hold"
    bad.mkdir()
    (bad / "hold.sqlite").write_bytes(b"this is not a database" * 100)
    crafted = tmp_path / "crafted"
    crafted.mkdir()
    (crafted / "commission.json").write_text('{"stages": [1, 2], "table": "x"}')
    view = tmp_path / "view"
    view.mkdir()
    with sqlite3.connect(view / "hold.sqlite") as db:  # a view where a table should be: never queried
        db.execute("CREATE TABLE t (time_s REAL, power REAL)")
        db.execute("CREATE VIEW readings AS SELECT time_s, power, 'watch' AS phase FROM t")
    (view / "config.toml").write_text("[[[ not toml")
    write_run(tmp_path / "good", 10, 10, ["goal"])
    entries = {e.name: e for e in Catalog([tmp_path]).entries()}
    assert entries["bad-hold"].problem and "cannot be read" in entries["bad-hold"].problem
    assert entries["crafted"].problem
    assert entries["view"].figures["readings"] == 0 and entries["view"].problem is None
    assert entries["good"].problem is None and entries["good"].state == "finished"


def test_no_crafted_file_fails_the_list_each_shows_as_its_own_entry(tmp_path: Path) -> None:
    from tests.unit.serve.conftest import get, serving

    huge_pid = write_run(tmp_path / "huge-pid", 10, 10, ["goal"])
    (huge_pid / ".lock").write_text("PID 99999999999999999999 (x)")
    infinite = write_run(tmp_path / "infinite-step", 10, 10, ["goal"])
    (infinite / "steps.sqlite").unlink()
    with sqlite3.connect(infinite / "steps.sqlite") as db:  # a crafted log: an infinity where a step count belongs
        db.execute("CREATE TABLE steps (step REAL)")
        db.execute("INSERT INTO steps VALUES (9e999)")
    hold = tmp_path / "hold-huge"
    _hold(hold)
    settings = json.loads((hold / "settings.json").read_text())
    (hold / "settings.json").write_text(json.dumps(settings).replace(f'"threshold": {settings["threshold"]}',
                                                                       '"threshold": ' + "1" + "0" * 400))  # fmt: skip
    write_run(tmp_path / "good", 10, 10, ["goal"])
    assert lock_held(huge_pid) is False
    entries = {e.name: e for e in Catalog([tmp_path]).entries()}
    assert set(entries) == {"huge-pid", "infinite-step", "hold-huge", "good"}
    assert entries["good"].problem is None and entries["good"].state == "finished"
    assert entries["huge-pid"].state != "running"
    assert entries["hold-huge"].summary.get("threshold") is None  # not a number a page can show
    with serving([tmp_path]) as url:
        status, _, body = get(f"{url}/api/entries")
        assert status == 200 and b"good" in body
        for crafted in ("0/good%00x", "0/%00", "0/good/..%00"):
            status, _, _ = get(f"{url}/api/entry?id={crafted}")
            assert status in (400, 404)
        for name in ("config.toml%00", "%00", "sub%00/x"):
            status, _, _ = get(f"{url}/api/file?id=0/good&name={name}")
            assert status in (400, 404), name


def test_a_holds_figures_are_reduced_in_sqlite_as_the_hold_counts_them(tmp_path: Path) -> None:
    from fibercouple.serve.hold_series import hold_figures
    from fibercouple.store.holdlog import fraction_above

    rng = np.random.default_rng(5)
    times = np.cumsum(rng.uniform(5.0, 15.0, 5000))
    powers = rng.uniform(0.7, 0.95, 5000)
    with sqlite3.connect(tmp_path / "hold.sqlite") as db:
        db.execute("CREATE TABLE readings (time_s REAL, power REAL, phase TEXT)")
        db.executemany("INSERT INTO readings VALUES (?, ?, 'watch')", zip(times.tolist(), powers.tolist(), strict=True))
        series = hold_figures(db, 0.85)
        single = sqlite3.connect(":memory:")
        single.execute("CREATE TABLE readings (time_s REAL, power REAL)")
        single.execute("INSERT INTO readings VALUES (3.0, 0.9)")
        assert hold_figures(single, 0.85)["fraction_above"] == 1.0  # one reading: its own side of the threshold
    expected = fraction_above(np.column_stack([times, powers]), 0.85)
    assert series["count"] == 5000 and series["last_power"] == powers[-1]
    assert series["first_s"] == times[0] and series["last_s"] == times[-1]
    assert series["fraction_above"] == pytest.approx(expected, rel=1e-12)
