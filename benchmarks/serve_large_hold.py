"""``fibercouple serve`` over a hold of millions of readings: the list and the page's answer, and the server's memory.

Usage: python benchmarks/serve_large_hold.py [--readings 5000000] [--repeats 5]
                                             [--out benchmarks/results/serve_large_hold.json]

Writes a hold log of ``--readings`` readings through :class:`fibercouple.store.holdlog.HoldLog` (a reading every
second, a dip now and then), as ``hold`` writes it: its blocks summarise every hundred readings. A copy without the
blocks stands for a log of an older version, which the server reduces from the readings. A training run sits beside
them. Then ``fibercouple serve`` starts over the three, and this script times, from its own process:

- ``/api/entries`` the first time (every entry read) and again (cached), and after the hold grew (its entry re-read);
- the hold's ``/api/entry``, ``--repeats`` times, for the log with blocks and for the older log;
- ``/api/entries`` and the run's page of a second viewer while a first one waits for the older log's page;
- the server's peak resident memory (``VmHWM`` of ``/proc/PID/status``), after all of it.

The targets (issue 34): the page within 1 s and 300 MB for 5 million readings.
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import statistics
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.integration.browser import free_port, start, stop, wait_for  # noqa: E402
from tests.unit.serve.conftest import write_run  # noqa: E402


def _write_hold(folder: Path, readings: int, seed: int) -> float:
    from fibercouple.store.holdlog import HoldLog

    folder.mkdir(parents=True)
    (folder / "settings.json").write_text(
        json.dumps({"coupler": "quadratic", "threshold": 0.85, "recouple_goal": 0.9, "period_s": 1.0})
    )
    rng = np.random.default_rng(seed)
    powers = np.clip(0.9 + 0.01 * rng.standard_normal(readings), 0, 1)
    dips = rng.integers(0, readings, readings // 10_000)
    powers[dips] = 0.5
    t0 = time.perf_counter()
    log = HoldLog(folder / "hold.sqlite", threshold=0.85)
    for k, power in enumerate(powers.tolist()):
        log.reading(float(k), power)
    log.close()
    return time.perf_counter() - t0


def _without_blocks(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True)
    (dst / "settings.json").write_text((src / "settings.json").read_text())
    with sqlite3.connect(src / "hold.sqlite") as a, sqlite3.connect(dst / "hold.sqlite") as b:
        a.backup(b)
        b.execute("DROP TABLE reading_blocks")
        b.execute("DROP TABLE log_meta")


def _get_ms(url: str) -> tuple[float, bytes]:
    t0 = time.perf_counter()
    with urllib.request.urlopen(url, timeout=120) as answer:
        body = answer.read()
    return (time.perf_counter() - t0) * 1000, body


def _peak_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _median(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main() -> None:
    """Run the benchmark (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--readings", type=int, default=5_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "serve_large_hold.json")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        served = Path(tmp) / "runs"
        write_s = _write_hold(served / "hold-month", args.readings, seed=1)
        _without_blocks(served / "hold-month", served / "hold-older")
        write_run(served / "run", steps=2000, total_steps=2000, outcomes=["goal", "fail"] * 50)
        size_mb = (served / "hold-month" / "hold.sqlite").stat().st_size / 1e6
        print(f"written: {args.readings} readings in {write_s:.0f} s ({size_mb:.0f} MB)")

        port = free_port()
        url = f"http://127.0.0.1:{port}"
        serve = start(["serve", str(served), "--port", str(port)], Path(tmp) / "serve.log")
        try:
            wait_for("the server", lambda: urllib.request.urlopen(url + "/", timeout=5).status == 200)
            list_first, body = _get_ms(url + "/api/entries")
            shown = {e["name"]: e for e in json.loads(body)["entries"]}
            while "being read" in (shown["hold-older"].get("problem") or ""):  # the older log is read on
                time.sleep(0.5)
                shown = {e["name"]: e for e in json.loads(_get_ms(url + "/api/entries")[1])["entries"]}
            list_cached = [_get_ms(url + "/api/entries")[0] for _ in range(args.repeats)]
            page = {
                name: [_get_ms(f"{url}/api/entry?id=0/{name}")[0] for _ in range(args.repeats)]
                for name in ("hold-month", "hold-older")
            }
            detail = json.loads(_get_ms(url + "/api/entry?id=0/hold-month")[1])
            grown = []
            for k in range(args.repeats):  # the hold goes on: its entry is read anew
                touched = time.time() + k + 1
                os.utime(served / "hold-month" / "hold.sqlite", (touched, touched))
                grown.append(_get_ms(url + "/api/entries")[0])
                time.sleep(0.05 * k)

            waiting = threading.Thread(target=lambda: _get_ms(f"{url}/api/entry?id=0/hold-older"))
            waiting.start()
            time.sleep(0.2)
            beside = {"entries": _get_ms(url + "/api/entries")[0], "run": _get_ms(url + "/api/entry?id=0/run")[0]}
            waiting.join()
            peak_mb = _peak_mb(serve.pid)
        finally:
            stop(serve)

    result = {
        "readings": args.readings,
        "hold_sqlite_mb": size_mb,
        "write_s": write_s,
        "figures": shown["hold-month"]["figures"],
        "points_drawn": len(detail["series"]["hours"]),
        "list_first_ms": list_first,
        "list_cached_ms": _median(list_cached),
        "list_after_growth_ms": _median(grown),
        "page_ms": {name: _median(times) for name, times in page.items()},
        "second_viewer_ms": beside,
        "server_peak_mb": peak_mb,
    }
    print(f"figures of the hold: {result['figures']}, drawn as {result['points_drawn']} points")
    print(
        f"/api/entries: first {list_first:.0f} ms (every entry read), then {result['list_cached_ms']['median']:.0f} ms;"
        f" after the hold grew {result['list_after_growth_ms']['median']:.0f} ms (median of {args.repeats})"
    )
    for name, stats in result["page_ms"].items():
        print(f"/api/entry {name}: median {stats['median']:.0f} ms (range {stats['min']:.0f}–{stats['max']:.0f})")
    print(
        f"a second viewer while the older log's page is read: /api/entries {beside['entries']:.0f} ms, "
        f"the run's page {beside['run']:.0f} ms"
    )
    print(f"server peak memory: {peak_mb:.0f} MB")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
