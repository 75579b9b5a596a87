"""Alerts: the rules, the command that runs, and a hold that loses its coupling and gets it back."""

from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from fibercouple.alerts import Alerter, AlertRules, CouplingWatch, parse_alert_after
from fibercouple.episodes.policy import HoldPolicy
from fibercouple.errors import ConfigError
from fibercouple.holding import hold_coupling
from tests.conftest import make_cfg
from tests.unit.holding.test_guard import _knocked_env, _settings


def test_the_rules_read_as_people_write_them() -> None:
    assert parse_alert_after([]) == AlertRules(3, 1800.0, 600.0)
    assert parse_alert_after(["recouplings=5", "lost=2h", "laser=90s"]) == AlertRules(5, 7200.0, 90.0)
    for bad, message in (("lost=soon", "expected a time"), ("recouplings=0", "at least 1"), ("dark=5m", "expected")):
        with pytest.raises(ConfigError, match=message):
            parse_alert_after([bad])


def test_the_alert_command_gets_the_event_in_its_environment_and_on_stdin(tmp_path: Path) -> None:
    out = tmp_path / "alert.json"
    script = (
        "import json, os, sys; e = json.load(sys.stdin); "
        f"e['env'] = os.environ['FIBERCOUPLE_ALERT_KIND']; open({str(out)!r}, 'w').write(json.dumps(e))"
    )
    lines: list[str] = []
    alerter = Alerter(f"{sys.executable} -c {json.dumps(script)}", source="hold runs/h", echo=lines.append)
    alerter.send("fault", "the fiber meter answers NaN", hours=1.5)
    event = json.loads(out.read_text())
    assert event["kind"] == event["env"] == "fault" and event["source"] == "hold runs/h" and event["hours"] == 1.5
    assert lines == ["alert sent: fault"]
    failing = Alerter(f"{sys.executable} -c 'import sys; sys.exit(3)'", echo=lines.append)
    kept: list[str] = []
    failing.on_failure = kept.append
    failing.send("finished", "done")  # said, tried once more, then kept for the log; never raised
    assert lines[-2] == "note: the finished alert failed (status 3); trying once more"
    assert lines[-1] == "note: the finished alert could not be sent (status 3): done"
    assert kept == ["the finished alert could not be sent (status 3): done"]


def test_an_alert_that_could_not_run_is_refused_at_the_start(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--alert is empty"):
        Alerter("  ")
    with pytest.raises(ConfigError, match="--alert is empty"):
        Alerter("")  # not alerts off without a word
    with pytest.raises(ConfigError, match="the program '/nonexistent/alert' is not a file; the first alert would"):
        Alerter("/nonexistent/alert")
    with pytest.raises(ConfigError, match="the program 'no-such-alert-program' is not on PATH"):
        Alerter("no-such-alert-program --to lab")
    script = tmp_path / "alert.sh"
    script.write_text("#!/bin/sh\nexit 0\n")
    with pytest.raises(ConfigError, match="is not executable \\(chmod \\+x\\)"):
        Alerter(str(script))
    script.chmod(0o755)
    assert Alerter(str(script)).argv == [str(script)]


def test_a_hold_logs_an_alert_that_could_not_be_sent(tmp_path: Path) -> None:
    import sqlite3

    from typer.testing import CliRunner

    from fibercouple.cli import app

    out = tmp_path / "h"
    failing = f"{sys.executable} -c 'import sys; sys.exit(2)'"
    result = CliRunner().invoke(app, ["hold", "--aligner", "quadratic", "--duration", "1m", "--out", str(out),
                                      "--alert", failing])  # fmt: skip
    assert result.exit_code == 0, result.output
    with sqlite3.connect(out / "hold.sqlite") as db:
        events = db.execute("SELECT kind, message FROM events WHERE kind = 'alert-failed'").fetchall()
    assert events and "the finished alert could not be sent (status 2)" in events[-1][1]


def test_a_laser_pause_longer_than_the_rule_alerts_once_and_a_short_one_not() -> None:
    alerter = Alerter(None, AlertRules(laser_s=0.05), echo=lambda line: None)
    alerter.bench_event("laser_pause", "the reference reads 1e-07 W")
    alerter.bench_event("laser_resume", "back")
    alerter.bench_event("laser_pause", "the reference reads 1e-07 W")
    import time

    time.sleep(0.3)
    alerter.close()
    assert [e["kind"] for e in alerter.sent] == ["laser-off"]


def test_a_training_tells_its_alerter_of_the_benches_events(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    import fibercouple.agents.training_envs as training
    from fibercouple.agents.train import train
    from fibercouple.store.steplog import StepLog
    from tests.unit.agents.conftest import TINY, quiet

    made = training.make_train_env

    def paused(cfg, on_event=None):  # type: ignore[no-untyped-def]  # a table whose laser goes off as it starts
        envs = made(cfg, on_event)
        assert on_event is not None
        on_event("laser_pause", "the reference reads 1e-07 W")
        return envs

    monkeypatch.setattr(training, "make_train_env", paused)
    alerter = Alerter(None, AlertRules(laser_s=0.05), echo=lambda line: None)
    train(make_cfg(*TINY, "train.total_steps=40"), tmp_path / "r", reporter=quiet(), on_event=alerter.bench_event)
    deadline = time.monotonic() + 30
    while not alerter.sent and time.monotonic() < deadline:
        time.sleep(0.02)
    alerter.close()
    assert [e["kind"] for e in alerter.sent] == ["laser-off"]
    kinds = [k for (k,) in StepLog(tmp_path / "r" / "steps.sqlite").query("SELECT kind FROM events")]
    assert "laser_pause" in kinds  # logged first, then relayed


def test_coupling_lost_after_failed_recouplings_or_time_and_regained() -> None:
    alerter = Alerter(None, AlertRules(recouplings=2, lost_s=100.0), echo=lambda line: None)
    watch = CouplingWatch(alerter, 0.8)
    watch.reading(0.0, 0.5)
    watch.recoupling(False, 0.5)
    watch.reading(10.0, 0.5)
    assert alerter.sent == []
    watch.recoupling(False, 0.5)
    assert [e["kind"] for e in alerter.sent] == ["coupling-lost"]
    watch.recoupling(False, 0.5)
    watch.reading(500.0, 0.5)  # lost already: said once
    watch.reading(510.0, 0.9)
    assert [e["kind"] for e in alerter.sent] == ["coupling-lost", "coupling-regained"]
    watch.reading(520.0, 0.5)
    watch.reading(619.0, 0.5)
    assert len(alerter.sent) == 2
    watch.reading(620.0, 0.5)  # 100 s below the threshold
    assert [e["kind"] for e in alerter.sent][-1] == "coupling-lost" and "for 2 min" in alerter.sent[-1]["message"]


def test_a_hold_that_cannot_re_couple_alerts_that_the_coupling_is_lost_then_finishes(tmp_path: Path) -> None:
    cfg = make_cfg("seed=3")
    env, bench = _knocked_env(cfg)  # knocked off at 600 s; the policy that holds cannot bring it back
    alerter = Alerter(None, AlertRules(recouplings=3), echo=lambda line: None)
    summary = hold_coupling(
        env, HoldPolicy(), _settings(duration_s=1200.0, max_episodes=1), tmp_path / "g", name="hold", seed=3,
        stream=io.StringIO(), alerter=alerter,
    )  # fmt: skip
    assert bench.knocked and summary.recouplings >= 3 and summary.recouplings_reached == 0
    kinds = [e["kind"] for e in alerter.sent]
    assert kinds == ["coupling-lost", "finished"]
    assert alerter.sent[0]["failed_recouplings"] == 3 and np.isfinite(alerter.sent[0]["power"])


def _recorder(path: Path) -> str:
    """An alert command that appends each event's kind and source to ``path``."""
    script = (
        f"import json, sys; e = json.load(sys.stdin); open({str(path)!r}, 'a').write(e['kind'] + ' ' + e['source'] "
        "+ '\\n')"
    )
    return f"{sys.executable} -c {json.dumps(script)}"


def test_hold_and_train_run_the_alert_command_when_they_end(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from tests.unit.agents.conftest import TINY

    runner = CliRunner()
    log = tmp_path / "alerts.txt"
    held = runner.invoke(
        app, ["hold", "--aligner", "quadratic", "--duration", "10m", "--out", str(tmp_path / "h"), "--alert",
              _recorder(log), "--alert-after", "lost=5m"],
    )  # fmt: skip
    assert held.exit_code == 0, held.output
    assert "alert sent: finished" in held.output
    sets = [arg for s in TINY for arg in ("--set", s)]
    trained = runner.invoke(
        app, ["train", "--algo", "sac", "--steps", "60", "--run-dir", str(tmp_path / "r"), *sets, "--alert",
              _recorder(log)],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert log.read_text().splitlines() == [f"finished hold {tmp_path / 'h'}", f"finished train {tmp_path / 'r'}"]
    lonely = runner.invoke(app, ["hold", "--aligner", "quadratic", "--alert-after", "lost=5m"])
    assert lonely.exit_code == 2 and "give the command to run with --alert CMD" in lonely.output
    bad = runner.invoke(app, ["hold", "--aligner", "quadratic", "--alert", "x", "--alert-after", "lost=soon"])
    assert bad.exit_code == 2 and "lost='soon': expected a time above zero" in bad.output


EXAMPLES = Path(__file__).resolve().parents[3] / "examples" / "alerts"


def test_the_webhook_example_posts_the_event_as_chat_text() -> None:
    import http.server
    import threading

    posted: list[dict[str, str]] = []

    class Hook(http.server.BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            posted.append(json.loads(self.rfile.read(int(self.headers["Content-Length"]))))
            self.send_response(200)
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Hook)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/hooks/lab"
        lines: list[str] = []
        Alerter(f"{sys.executable} {EXAMPLES / 'webhook.py'} {url}", source="hold h", echo=lines.append).send(
            "coupling-lost", "3 re-couplings in a row did not bring the power back above 0.85: P 0.412"
        )
    finally:
        server.shutdown()
    assert lines == ["alert sent: coupling-lost"]
    assert posted[0]["text"].startswith("**fibercouple: coupling-lost** (hold h, ")
    assert "P 0.412" in posted[0]["text"]


def test_the_mail_example_mails_the_sentence_and_the_event(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = tmp_path / "bin" / "mail"
    fake.parent.mkdir()
    fake.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$@\" > {tmp_path / 'args'}\ncat > {tmp_path / 'body'}\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:{os.environ['PATH']}")
    monkeypatch.setenv("FIBERCOUPLE_ALERT_TO", "lab@example.org")
    lines: list[str] = []
    Alerter(str(EXAMPLES / "mail.sh"), source="hold h", echo=lines.append).send("laser-off", "the laser is off")
    assert lines == ["alert sent: laser-off"]
    assert (tmp_path / "args").read_text().splitlines() == ["-s", "fibercouple: laser-off (hold h)", "lab@example.org"]
    body = (tmp_path / "body").read_text()
    assert body.startswith("the laser is off\n\n") and json.loads(body.split("\n\n", 1)[1])["kind"] == "laser-off"
