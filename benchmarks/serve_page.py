"""``fibercouple serve`` over a live hold of a simulated week: the page's first paint and each update, in Chromium.

Usage: python benchmarks/serve_page.py [--readings 60480] [--loads 5] [--updates 10]
                                       [--screenshots docs/images] [--out benchmarks/results/serve_page.json]

A ``hold`` on ``examples/testbed-drifting.toml`` runs on the testbed's simulated clock (a reading every 10 s; a week
passes in under a minute) and keeps writing while the page is measured; a short SAC training is written beside it.
Once the hold's log holds ``--readings`` readings (60 480: a week), the script starts ``fibercouple serve`` over the
folder and opens the hold's page in headless Chromium (Debian's ``chromium`` and ``chromium-driver``):

- first paint: from the start of the navigation to the animation frame after the plot was drawn, ``--loads`` times;
- update: from the start of a refresh to the frame after it was drawn, for ``--updates`` refreshes that brought new
  readings (the hold writes while the page polls);
- the server's answer to the hold's ``/api/entry`` and to ``/api/entries``, timed from this process.

The page's own timings come from ``window.fibercoupleTimings`` (``performance.now()``). Screenshots of the index, the
hold and the run are written with ``--screenshots`` (the README's and docs/lab.md's).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the browser helpers the tests use: the screenshots are taken the same way

from tests.integration.browser import MISSING, browser, free_port, start, stop, wait_for  # noqa: E402


def _readings(folder: Path) -> int:
    from fibercouple.serve.catalog import Catalog

    entries = [e for e in Catalog([folder]).entries() if e.kind == "hold"]
    return int(entries[0].figures.get("readings", 0)) if entries else 0


def _timed_get(url: str, repeats: int = 20) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with urllib.request.urlopen(url, timeout=30) as response:
            response.read()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000


def main() -> None:
    """Run the benchmark (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--readings", type=int, default=60_480)
    parser.add_argument("--loads", type=int, default=5)
    parser.add_argument("--updates", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--screenshots", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "serve_page.json")
    args = parser.parse_args()
    if MISSING:
        sys.exit(f"serve_page {MISSING}")

    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        runs.mkdir()
        t0 = time.monotonic()
        train = start(
            ["train", "--algo", "sac", "--steps", str(args.train_steps), "--out", str(runs / "sac-3000"),
             "--set", f"train.eval_every_steps={max(1, args.train_steps // 3)}"],
            Path(tmp) / "train.log",
        )  # fmt: skip
        train.wait()
        hold = start(
            ["hold", "--aligner", "quadratic", "--config", str(ROOT / "examples" / "testbed-drifting.toml"),
             "--duration", "24000h", "--out", str(runs / "hold-week"),
             # Room for a fortnight: the default window's m1x is used up by the drift in about 7.2 days.
             "--set", "safety.window_max_steps=9e6"],
            Path(tmp) / "hold.log",
        )  # fmt: skip
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        serve = start(["serve", str(runs), "--port", str(port)], Path(tmp) / "serve.log")
        driver = None
        try:
            wait_for(f"{args.readings} readings", lambda: _readings(runs) >= args.readings, 600, 1.0)
            prepared_s = time.monotonic() - t0
            wait_for("the server", lambda: urllib.request.urlopen(url + "/api/entries", timeout=5).status == 200)
            entry_url = f"{url}/api/entry?id=0/hold-week"
            server_ms = {"entry": _timed_get(entry_url), "entries": _timed_get(url + "/api/entries")}
            driver = browser()
            first_paint = []
            for _ in range(args.loads):
                driver.get("about:blank")
                driver.get(url + "/#/entry/0%2Fhold-week")
                drawn = wait_for(
                    "the hold's plot",
                    lambda: driver.execute_script(
                        "const t = (window.fibercoupleTimings || []).filter(x => x.route === 'entry');"
                        "return t.length ? t[0].drawn : null;"
                    ),
                )
                first_paint.append(float(drawn))
            readings_shown = int(driver.find_element("id", "plot-power").get_attribute("data-readings"))
            points_shown = int(driver.find_element("id", "plot-power").get_attribute("data-points"))
            if args.screenshots is not None:
                args.screenshots.mkdir(parents=True, exist_ok=True)
                driver.save_screenshot(str(args.screenshots / "serve-hold.png"))
            wait_for(
                f"{args.updates} updates",
                lambda: driver.execute_script("return window.fibercoupleTimings.length") > args.updates,
                timeout_s=120,
            )
            timings = driver.execute_script("return window.fibercoupleTimings")[1 : args.updates + 1]
            updates = [t["drawn"] - t["started"] for t in timings]
            if args.screenshots is not None:
                driver.get("about:blank")
                driver.get(url + "/#/entry/0%2Fsac-3000")
                wait_for("the run's plots", lambda: driver.find_element("css selector", "#plot-rates canvas"))
                time.sleep(0.5)
                driver.save_screenshot(str(args.screenshots / "serve-run.png"))
                driver.get("about:blank")
                driver.get(url + "/")
                wait_for("the index", lambda: driver.find_elements("css selector", "#index tbody tr"))
                time.sleep(0.5)
                driver.save_screenshot(str(args.screenshots / "serve-index.png"))
        finally:
            if driver is not None:
                driver.quit()
            for proc in (serve, hold):
                stop(proc)

    result = {
        "readings_when_measured": readings_shown,
        "points_drawn": points_shown,
        "first_paint_ms": {"median": statistics.median(first_paint), "min": min(first_paint), "max": max(first_paint)},
        "update_ms": {"median": statistics.median(updates), "min": min(updates), "max": max(updates)},
        "server_ms_median": server_ms,
        "loads": args.loads,
        "updates": len(updates),
        "prepare_s": prepared_s,
    }
    print(f"hold log: {readings_shown} readings drawn as {points_shown} points")
    print(
        f"first paint: median {result['first_paint_ms']['median']:.0f} ms "
        f"(range {min(first_paint):.0f}–{max(first_paint):.0f}) over {args.loads} loads"
    )
    print(
        f"update: median {result['update_ms']['median']:.0f} ms (range {min(updates):.0f}–{max(updates):.0f}) "
        f"over {len(updates)} refreshes with new readings"
    )
    print(f"server: /api/entry {server_ms['entry']:.0f} ms, /api/entries {server_ms['entries']:.0f} ms (medians)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
