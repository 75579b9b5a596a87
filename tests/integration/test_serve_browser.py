"""The live page in a real browser, over a training run and a hold session that are being written as it watches."""

from __future__ import annotations

import json
import urllib.request
from pathlib import Path

import pytest

from tests.integration.browser import MISSING, browser, free_port, start, stop, wait_for
from tests.unit.serve.conftest import get

pytestmark = [pytest.mark.skipif(MISSING is not None, reason=str(MISSING)), pytest.mark.timeout(600)]
ROOT = Path(__file__).resolve().parents[2]
TOKEN = "a-token-for-the-browser-test"


def _api(url: str, path: str) -> dict:
    request = urllib.request.Request(url + path, headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return dict(json.loads(response.read()))


def test_the_page_follows_a_training_and_a_hold_while_they_run(tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    runs = tmp_path / "runs"
    runs.mkdir()
    drifting = str(ROOT / "examples" / "testbed-drifting.toml")
    # A hold whose m1x runs into a window 60 000 steps above its start: it ends with the sentence why.
    failed = start(["hold", "--aligner", "quadratic", "--config", drifting, "--duration", "24h", "--out",
                    str(runs / "hold-failed"), "--set", "safety.window_max_steps=[5538494, 7e6, 7e6, 7e6]"],
                   tmp_path / "failed.log")  # fmt: skip
    assert failed.wait(timeout=300) == 1, (tmp_path / "failed.log").read_text()
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    procs = [
        start(["train", "--algo", "sac", "--steps", "100000", "--out", str(runs / "sac-live")], tmp_path / "train.log"),
        start(
            [
                "hold",
                "--aligner",
                "quadratic",
                "--config",
                drifting,
                "--duration",
                "24000h",
                "--out",
                str(runs / "hold-live"),
                # Travel for decades, and a travel-low alert as soon as the drift is known: the page's last alert.
                "--set",
                "safety.window_max_steps=2e9",
                "--alert",
                "true",
                "--alert-after",
                "travel=30000d",
            ],
            tmp_path / "hold.log",
        ),
        start(["serve", str(runs), "--port", str(port), "--token-file", str(token_file)], tmp_path / "serve.log"),
    ]
    driver = None
    try:

        def both_running() -> bool:
            entries = _api(url, "/api/entries")["entries"]
            states = {e["name"]: (e["state"], e["figures"]) for e in entries}
            states["run"], states["hold"] = states.get("sac-live", ("", {})), states.get("hold-live", ("", {}))
            return (
                states.get("run", ("", {}))[0] == "running"
                and states["run"][1].get("steps", 0) > 0
                and states.get("hold", ("", {}))[0] == "running"
                and states["hold"][1].get("readings", 0) > 0
            )

        wait_for("the run and the hold to write their logs", both_running, timeout_s=240, every_s=1.0)
        driver = browser()
        driver.get(f"{url}/?token={TOKEN}")  # the link with the token: a cookie, and the page at a clean address
        rows = wait_for(
            "the index to list both",
            lambda: (found := driver.find_elements(By.CSS_SELECTOR, "#index tbody tr")) and len(found) >= 3 and found,
        )
        assert driver.current_url == url + "/"
        listed = {row.get_attribute("data-id"): row.get_attribute("data-state") for row in rows}
        assert listed == {"0/sac-live": "running", "0/hold-live": "running", "0/hold-failed": "failed"}
        states = {r.get_attribute("data-id"): r.find_element(By.CSS_SELECTOR, ".state").text for r in rows}
        assert states == {"0/sac-live": "running", "0/hold-live": "running", "0/hold-failed": "failed"}

        driver.find_element(By.CSS_SELECTOR, "#index tr[data-id='0/hold-live'] a").click()
        plot = wait_for("the hold's plot", lambda: driver.find_element(By.CSS_SELECTOR, "#plot-power canvas"))
        assert plot.is_displayed()
        readings = lambda: int(driver.find_element(By.ID, "plot-power").get_attribute("data-readings"))  # noqa: E731
        first = wait_for("the first readings", readings)
        wait_for("the plot to gain readings", lambda: readings() > first, timeout_s=60)
        assert int(driver.find_element(By.ID, "plot-power").get_attribute("data-points")) > 0
        # What it does now, the counters against the window, the travel, the last alert and how to stop it.
        now = wait_for("the hold's state", lambda: driver.find_element(By.ID, "now"))
        assert now.get_attribute("data-state") in ("watching", "re-coupling")
        assert len(driver.find_elements(By.CSS_SELECTOR, "#travel tbody tr")) == 4
        counters = driver.find_element(By.ID, "plot-counters")
        assert (
            counters.find_element(By.TAG_NAME, "canvas").is_displayed() and int(counters.get_attribute("data-rows")) > 0
        )
        alert = wait_for(
            "the travel-low alert",
            lambda: "travel-low" in (t := driver.find_element(By.ID, "last-alert").text) and t,
            timeout_s=120,
        )
        assert "m" in alert and "of its travel left" in alert
        assert "kill -TERM" in driver.find_element(By.ID, "stop").text

        driver.get(f"{url}/#/entry/0%2Fhold-failed")
        reason = wait_for("the failed hold's reason", lambda: driver.find_element(By.ID, "reason").text)
        assert reason.startswith("why it failed: m1x reached the high edge of its safety window")
        assert driver.find_element(By.CSS_SELECTOR, "h1 .state").text == "failed"
        # A cavity table's session writes its last trace: the page draws it with its peaks and its mode-matching.
        status_file = runs / "hold-failed" / "status.json"
        status = json.loads(status_file.read_text())
        status["trace"] = {"detuning_fsr": [-0.05 + i / 200 for i in range(200)], "volts": [0.0] * 200,
                           "peaks": [[0.0, 0.8], [0.256, 0.2]], "matching": 0.8}  # fmt: skip
        status_file.write_text(json.dumps(status))
        driver.refresh()
        trace = wait_for("the cavity's trace", lambda: driver.find_element(By.CSS_SELECTOR, "#plot-trace canvas"))
        assert trace.is_displayed() and driver.find_element(By.ID, "plot-trace").get_attribute("data-peaks") == "2"
        assert "mode-matching 80.0 %" in driver.find_element(By.ID, "trace-matching").text

        driver.get(f"{url}/#/entry/0%2Fsac-live")
        wait_for("the run's success rate", lambda: driver.find_element(By.CSS_SELECTOR, "#plot-rates canvas"))
        assert driver.find_element(By.CSS_SELECTOR, "h1 .state").text == "running"
        assert not [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]

        # Without the token nothing is answered, the page nor its data.
        assert get(url + "/")[0] == 401
        assert get(url + "/api/entries")[0] == 401
        assert get(url + "/api/entry?id=0/hold-live")[0] == 401
    finally:
        if driver is not None:
            driver.quit()
        for proc in procs:
            stop(proc)
        for name in ("train", "hold", "serve"):  # shown by pytest when the test fails
            print(f"--- {name}:", (tmp_path / f"{name}.log").read_text()[-3000:])
    assert json.loads((runs / "hold-live" / "summary.json").read_text())["stopped_by"] == "ctrl-c"
