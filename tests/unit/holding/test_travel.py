"""Travel left on every axis: the drift fit, the warnings, the ``travel-low`` alert and the end at the window."""

from __future__ import annotations

import io
import json
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest

from fibercouple.alerts import Alerter, parse_alert_after
from fibercouple.aligners import make_aligner
from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.errors import ConfigError, TravelExhaustedError
from fibercouple.holding import HoldSettings, hold_coupling
from fibercouple.holding.travel import fit_drift, travel_of
from fibercouple.store.holdlog import counter_rows

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
#: m1x of the drifting example starts at 5 478 494 and its optimum drifts by about +8 600 steps/h.
M1X_START = 5_478_494


def test_the_drift_fit_finds_a_linear_walk_within_5_percent_despite_outliers() -> None:
    rng = np.random.default_rng(4)
    times = np.sort(rng.uniform(0, 12 * 3600, 60))
    rates = np.array([2.4, -1.6, 0.0, 0.5])  # steps/s
    walk = 5e6 + np.outer(times, rates) + rng.normal(0, 300, (60, 4))
    walk[::10] += 40_000  # re-couplings that ended on a side peak
    fit = fit_drift(times, walk)
    assert fit is not None and fit.points == 60
    assert np.allclose(fit.rate_steps_per_s[[0, 1, 3]], rates[[0, 1, 3]], rtol=0.05)
    assert abs(fit.rate_steps_per_s[2]) < 3 * fit.sd_steps_per_s[2]  # no drift: within its uncertainty
    assert np.all(fit.sd_steps_per_s < 0.05)
    assert fit_drift(times[:2], walk[:2]) is None  # two points are not a fit


def test_travel_is_the_room_towards_the_drift_and_the_time_at_its_rate() -> None:
    times = np.arange(10) * 3600.0
    walk = np.outer(times, [1.0, -2.0]) + 5e6
    travel = travel_of(("a", "b"), np.array([6_000_000, 4_000_000]), np.array([3e6, 3e6]), np.array([7e6, 7e6]),
                       fit_drift(times, walk))  # fmt: skip
    assert travel.room_up_steps.tolist() == [1_000_000, 3_000_000]
    assert travel.room_down_steps.tolist() == [3_000_000, 1_000_000]
    assert np.allclose(travel.share_left, [0.25, 0.25])
    assert np.allclose(travel.seconds_left, [1e6, 5e5])  # a towards its high edge at 1 step/s, b down at 2
    assert travel.tightest == 1
    still = travel_of(("a",), np.array([6_500_000]), np.array([3e6]), np.array([7e6]), None)
    assert still.seconds_left[0] == np.inf and still.share_left[0] == pytest.approx(0.125)  # the nearer edge


def _drifting(window_up_steps: int) -> object:
    cfg = load_config(
        EXAMPLES / "testbed-drifting.toml",
        [f"safety.window_max_steps=[{M1X_START + window_up_steps}, 7000000, 7000000, 7000000]", "env.p_goal=0.9"],
    )
    return cfg


def test_a_hold_warns_alerts_and_ends_at_the_window_with_a_sentence(tmp_path: Path) -> None:
    cfg = _drifting(60_000)  # about 7 h of m1x's drift
    env = make_env(cfg)
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    # The alert command records what it is given (and the session logs every alert it raises).
    received = tmp_path / "alerts.jsonl"
    script = tmp_path / "alert.py"
    script.write_text(f"import sys\nopen({str(received)!r}, 'a').write(sys.stdin.read() + '\\n')\n")
    alerter = Alerter(f"{sys.executable} {script}", parse_alert_after(["travel=3h"]), echo=lambda text: None)
    settings = HoldSettings(0.85, 0.9, period_s=10.0, duration_s=3 * 86_400.0, travel_warning_s=4 * 3600.0)
    stream = io.StringIO()
    with pytest.raises(TravelExhaustedError) as raised:
        hold_coupling(env, aligner, settings, tmp_path / "h", seed=0, stream=stream, alerter=alerter)
    sentence = str(raised.value)
    assert sentence.startswith("m1x reached the high edge of its safety window (counter ")
    assert f"window [3000000, {M1X_START + 60_000}]" in sentence
    assert "steps/h: widen safety.window_max_steps if the mount allows, or realign m1x by hand" in sentence
    summary = json.loads((tmp_path / "h" / "summary.json").read_text())
    assert summary["stopped_by"] == "travel" and summary["error"] == sentence
    assert summary["travel"]["tightest"] == "m1x"
    with sqlite3.connect(tmp_path / "h" / "hold.sqlite") as db:
        start = db.execute("SELECT MIN(time_s) FROM readings").fetchone()[0]
        events = [(t - start, k, m) for t, k, m in db.execute("SELECT time_s, kind, message FROM events")]
        recouplings = db.execute("SELECT end_time_s, reached FROM recouplings ORDER BY id").fetchall()
        times, counters = counter_rows(db)
        whats = [w for (w,) in db.execute("SELECT what FROM counters")]
    end_h = (recouplings[-1][0] - start) / 3600
    # It ends at the first re-coupling that fails: no run of failed re-couplings.
    assert [r for _, r in recouplings].count(0) == 1 and recouplings[-1][1] == 0
    warnings = [(t / 3600, m) for t, k, m in events if k == "travel"]
    assert warnings and "m1x has" in warnings[0][1] and "of its travel left" in warnings[0][1]
    assert end_h - warnings[0][0] >= 4.0  # the first warning at least the warning's time ahead
    alerts = [m for _, k, m in events if k == "alert"]
    assert alerts[0].startswith("travel-low: m1x has") and alerts[-1].startswith("fault: the hold stopped: m1x")
    sent = [json.loads(line) for line in received.read_text().splitlines()]
    assert [a["kind"] for a in sent] == ["travel-low", "fault"] and sent[0]["axis"] == "m1x"
    # The counters: at the start, at every step and at both ends of every re-coupling.
    assert whats[0] == "start" and whats.count("recouple-start") == whats.count("recouple-end") == len(recouplings)
    assert counters.shape == (len(whats), 4) and np.all(np.diff(times) >= 0)
    assert counters[-1, 0] > M1X_START + 50_000  # m1x walked up to its edge
    status = json.loads((tmp_path / "h" / "status.json").read_text())
    assert status["state"] == "ended" and status["stopped_by"] == "travel" and status["pid"] is None
    assert status["last_alert"]["kind"] == "fault" and status["window"]["m1x"] == [3_000_000, M1X_START + 60_000]
    assert "m1x" in stream.getvalue().split("hold quadratic:")[-1]  # the status line names the tightest axis


def test_the_travel_settings_are_checked() -> None:
    cfg = _drifting(60_000)
    with pytest.raises(ConfigError, match=r"--travel-low-share 1\.5: expected a share in"):
        HoldSettings(0.85, 0.9, travel_low_share=1.5).check(cfg)
    with pytest.raises(ConfigError, match=r"--travel-warning 0\.0: expected a time above zero"):
        HoldSettings(0.85, 0.9, travel_warning_s=0.0).check(cfg)
    with pytest.raises(ConfigError, match="expected recouplings=N, lost=TIME, laser=TIME or travel=TIME"):
        parse_alert_after(["travels=3h"])
    assert parse_alert_after(["travel=90m"]).travel_s == 5400.0
