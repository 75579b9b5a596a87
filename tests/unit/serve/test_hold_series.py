"""A hold's figures and plotted buckets: from the writer's blocks when they account for every reading, the same as
from the readings themselves; and a list or a page that no slow entry holds up."""

from __future__ import annotations

import sqlite3
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from fibercouple.serve import catalog as catalog_module
from fibercouple.serve import details as details_module
from fibercouple.serve.catalog import Catalog
from fibercouple.serve.hold_series import blocks_of, hold_buckets, hold_figures
from fibercouple.store.holdlog import BLOCK_READINGS, HoldLog, fraction_above
from tests.unit.serve.conftest import serving, write_run


def _written(path: Path, n: int, threshold: float | None, seed: int = 0) -> np.ndarray:
    """``n`` readings written one by one as a hold writes them, committed at random points."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(1.0, 20.0, n))
    powers = rng.uniform(0.7, 0.95, n)
    powers[n // 3] = 0.12  # one deep dip
    log = HoldLog(path, commit_every_s=3600, threshold=threshold)
    for k, (t, p) in enumerate(zip(times, powers, strict=True)):
        log.reading(t, p)
        if rng.random() < 0.01:
            log.commit()  # a commit in mid-block: the block is written and then grows
        if k == n // 2:
            log.event(t, "note", "an event commits the readings before it")
    log.close()
    return np.column_stack([times, powers])


def _without_blocks(src: Path, dst: Path) -> None:
    with sqlite3.connect(src) as a, sqlite3.connect(dst) as b:
        a.backup(b)
        b.execute("DROP TABLE reading_blocks")


@pytest.mark.parametrize("n", [1, 2, BLOCK_READINGS, BLOCK_READINGS + 1, 12_345])
def test_the_blocks_give_the_figures_of_the_readings(tmp_path: Path, n: int) -> None:
    readings = _written(tmp_path / "hold.sqlite", n, threshold=0.85)
    _without_blocks(tmp_path / "hold.sqlite", tmp_path / "raw.sqlite")
    with sqlite3.connect(tmp_path / "hold.sqlite") as db, sqlite3.connect(tmp_path / "raw.sqlite") as raw:
        assert blocks_of(db) is not None and blocks_of(raw) is None
        fast, slow = hold_figures(db, 0.85), hold_figures(raw, 0.85)
        other = hold_figures(db, 0.9)  # not the writer's threshold: counted from the readings
    assert fast["count"] == slow["count"] == n
    assert fast["first_s"] == readings[0, 0] and fast["last_s"] == readings[-1, 0]
    assert fast["last_power"] == readings[-1, 1]
    assert fast["fraction_above"] == pytest.approx(fraction_above(readings, 0.85), rel=1e-9, abs=1e-12)
    assert fast["fraction_above"] == pytest.approx(slow["fraction_above"], rel=1e-9, abs=1e-12)
    assert other["fraction_above"] == pytest.approx(fraction_above(readings, 0.9), rel=1e-9, abs=1e-12)


def test_the_blocks_give_the_buckets_of_the_readings_and_keep_every_dip(tmp_path: Path) -> None:
    readings = _written(tmp_path / "hold.sqlite", 12_345, threshold=None)
    _without_blocks(tmp_path / "hold.sqlite", tmp_path / "raw.sqlite")
    with sqlite3.connect(tmp_path / "hold.sqlite") as db, sqlite3.connect(tmp_path / "raw.sqlite") as raw:
        assert blocks_of(db) is not None and hold_figures(db, None)["fraction_above"] is None
        for max_points in (40, 60, 123, 124, 1500):  # 124: a block a bucket
            fast, slow = hold_buckets(db, max_points), hold_buckets(raw, max_points)
            assert len(fast["hours"]) <= max_points and fast["readings"] == 12_345
            assert min(fast["low"]) == pytest.approx(0.12) and max(fast["high"]) == readings[:, 1].max()
            if fast["per_point"] == slow["per_point"]:  # the same buckets, read from either
                assert fast == slow
            else:
                assert fast["per_point"] % BLOCK_READINGS == 0 and fast["per_point"] >= slow["per_point"]
                assert fast["hours"][0] == slow["hours"][0] == 0.0


def test_blocks_that_do_not_add_up_are_not_trusted(tmp_path: Path) -> None:
    _written(tmp_path / "hold.sqlite", 500, threshold=0.85)
    with sqlite3.connect(tmp_path / "hold.sqlite") as db:
        db.execute("INSERT INTO readings VALUES (99999.0, 0.5, 'watch')")  # a reading no block counts
        assert blocks_of(db) is None
        assert hold_figures(db, 0.85)["count"] == 501 and hold_buckets(db, 10)["readings"] == 501
        db.execute("DELETE FROM readings WHERE time_s = 99999.0")
        assert blocks_of(db) is not None
        for size in ("100", 0, 10**7, None):
            db.execute("UPDATE log_meta SET value = ? WHERE key = 'block_readings'", (size,))
            assert blocks_of(db) is None, size


def test_a_slow_entry_shows_as_being_read_and_the_others_as_they_are(tmp_path: Path, monkeypatch) -> None:
    write_run(tmp_path / "fast", steps=10, total_steps=10, outcomes=["goal"])
    HoldLog(tmp_path / "slow" / "hold.sqlite").close()
    release = threading.Event()
    summarise = catalog_module.SUMMARIES["hold"]

    def slow(entry):  # a huge log of an older version, a slow disk
        release.wait(60)
        summarise(entry)

    monkeypatch.setitem(catalog_module.SUMMARIES, "hold", slow)
    catalog = Catalog([tmp_path], list_wait_s=0.05)
    listed = {e.name: e for e in catalog.entries()}
    assert listed["slow"].problem is not None and "being read" in listed["slow"].problem
    assert listed["fast"].problem is None and listed["fast"].figures["steps"] == 10
    again = {e.name: e for e in catalog.entries()}  # the same read goes on: not a second one
    assert "being read" in (again["slow"].problem or "")
    release.set()
    assert catalog.entry(0, tmp_path / "slow").problem is None  # waits on the read in flight
    assert {e.name: e.problem for e in catalog.entries()} == {"fast": None, "slow": None}


def test_a_viewer_of_a_slow_page_never_holds_up_another(tmp_path: Path, monkeypatch) -> None:
    write_run(tmp_path / "run", steps=10, total_steps=10, outcomes=["goal"])
    HoldLog(tmp_path / "slow" / "hold.sqlite").close()
    entered, release = threading.Event(), threading.Event()
    page = details_module.DETAILS["hold"]

    def slow(catalog, entry):
        entered.set()
        release.wait(60)
        return page(catalog, entry)

    monkeypatch.setitem(details_module.DETAILS, "hold", slow)
    with serving([tmp_path]) as url:
        first = threading.Thread(target=lambda: urllib.request.urlopen(f"{url}/api/entry?id=0/slow", timeout=60).read())
        first.start()
        assert entered.wait(30)
        try:
            with urllib.request.urlopen(f"{url}/api/entries", timeout=30) as answer:
                assert answer.status == 200 and b'"slow"' in answer.read()
            with urllib.request.urlopen(f"{url}/api/entry?id=0/run", timeout=30) as answer:
                assert answer.status == 200
        finally:
            release.set()
            first.join(30)
