"""``fibercouple guard``: watching the power, re-coupling after a drop, the log, the plot and Ctrl-C."""

from __future__ import annotations

import io
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fibercouple.aligners import make_aligner
from fibercouple.bench import VirtualBench, make_virtual_bench
from fibercouple.cli import app
from fibercouple.config import Config
from fibercouple.env import make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.errors import ConfigError
from fibercouple.holding import HoldSettings, hold_coupling
from fibercouple.holding.session import parse_duration
from fibercouple.store.holdlog import HoldLog, fraction_above
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY

SIGMA = np.array(Config().testbed.width_steps)


class _KnockedBench(VirtualBench):
    """A testbed that is knocked once its clock passes ``knock_at_s``: the optimum jumps by ``offset_steps``."""

    knock_at_s = 600.0
    offset_steps = 0.5 * SIGMA * np.array([1, -1, 1, 0])
    knocked = False

    def wait(self, duration_s: float) -> float:
        now = super().wait(duration_s)
        if not self.knocked and now >= self.knock_at_s:
            self.knocked = True
            self.misalign(self.offset_steps)
        return now


def _knocked_env(cfg: Config) -> tuple[object, _KnockedBench]:
    plain = make_virtual_bench(cfg)
    bench = _KnockedBench.__new__(_KnockedBench)
    bench.__dict__.update(plain.__dict__)
    return make_env(cfg, bench=bench), bench


def _settings(**kwargs: object) -> HoldSettings:
    values: dict[str, object] = {"threshold": 0.85, "recouple_goal": 0.9, "period_s": 10.0, "duration_s": 3600.0}
    values.update(kwargs)
    return HoldSettings(**values)  # type: ignore[arg-type]


def test_guard_re_couples_after_a_knock_and_logs_it(tmp_path: Path) -> None:
    cfg = make_cfg("seed=3")
    env, bench = _knocked_env(cfg)
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    stream = io.StringIO()
    summary = hold_coupling(env, aligner, _settings(), tmp_path / "g", name="quadratic", seed=3, stream=stream)
    assert bench.knocked
    assert summary.stopped_by == "duration"
    assert summary.recouplings == summary.recouplings_reached == 1
    assert summary.end_time_s - summary.start_time_s == pytest.approx(3600.0, abs=30.0)
    with sqlite3.connect(tmp_path / "g" / "hold.sqlite") as db:
        rec = db.execute("SELECT start_time_s, start_power, end_power, steps, reached FROM recouplings").fetchone()
        watch = db.execute("SELECT time_s, power FROM readings WHERE phase = 'watch' ORDER BY rowid").fetchall()
        steps = db.execute("SELECT COUNT(*) FROM readings WHERE phase = 'recouple'").fetchone()[0]
    start_time_s, start_power, end_power, n_steps, reached = rec
    assert 600.0 <= start_time_s <= 620.0 and start_power < 0.85 < 0.9 < end_power and reached == 1
    assert steps == n_steps > 0
    # A reading every period while watching.
    gaps = np.diff([t for t, _ in watch if t < 600.0])
    assert np.allclose(gaps, 10.0)
    # Time above: everything but the re-coupling (from the reading below the threshold to the goal).
    readings = np.array([[t, p] for t, p in watch])
    assert summary.fraction_above < 1.0
    assert summary.fraction_above == pytest.approx(1.0 - summary.recoupling_seconds["median"] / 3600.0, abs=0.01)
    saved = json.loads((tmp_path / "g" / "summary.json").read_text())
    assert saved["recouplings"] == 1 and saved["stopped_by"] == "duration"
    assert (tmp_path / "g" / "power.png").stat().st_size > 10_000
    assert "re-coupled: P" in stream.getvalue() and "hold ended (the duration ended)" in stream.getvalue()
    assert len(readings) > 300


def test_ctrl_c_during_a_re_coupling_stops_the_axes_and_still_writes_everything(tmp_path: Path) -> None:
    cfg = make_cfg()
    env, bench = _knocked_env(cfg)
    aligner = make_aligner(cfg, np.random.default_rng(0), "hill")

    class Interrupting:
        moves = 0

        def act(self, obs: np.ndarray, env: object) -> np.ndarray:
            self.moves += 1
            if self.moves == 3:
                raise KeyboardInterrupt
            return aligner.act(obs, env)  # type: ignore[arg-type]

        def begin_episode(self, info: dict) -> None:
            aligner.begin_episode(info)

        def observe(self, info: dict) -> None:
            aligner.observe(info)

    summary = hold_coupling(env, Interrupting(), _settings(), tmp_path / "g", name="hill", stream=io.StringIO())
    assert summary.stopped_by == "ctrl-c"
    assert fiber_env(env).guard.stopped and bench.stopped  # the bench was told to stop
    log_path = tmp_path / "g" / "hold.sqlite"
    with sqlite3.connect(log_path) as db:
        kinds = [k for (k,) in db.execute("SELECT kind FROM events")]
        n_readings = db.execute("SELECT COUNT(*) FROM readings").fetchone()[0]
    assert kinds == ["start", "stop"] and n_readings >= 60
    assert json.loads((tmp_path / "g" / "summary.json").read_text())["stopped_by"] == "ctrl-c"


def test_fraction_above_holds_each_reading_until_the_next() -> None:
    readings = np.array([[0.0, 0.9], [10.0, 0.8], [12.0, 0.95], [20.0, 0.95]])
    # 10 s above, 2 s below, 8 s above (the last reading holds to 30 s when the session ends there: +10 s).
    assert fraction_above(readings, 0.85) == pytest.approx(18 / 20)
    assert fraction_above(readings, 0.85, end_time_s=30.0) == pytest.approx(28 / 30)
    assert np.isnan(fraction_above(np.zeros((0, 2)), 0.85))


def test_a_log_is_never_appended_to(tmp_path: Path) -> None:
    HoldLog(tmp_path / "hold.sqlite").close()
    with pytest.raises(Exception, match="each hold session writes a folder of its own"):
        HoldLog(tmp_path / "hold.sqlite")


@pytest.mark.parametrize(
    ("text", "seconds"), [("24h", 86400.0), ("90m", 5400.0), ("30s", 30.0), ("2d", 172800.0), ("45", 45.0)]
)
def test_durations_read_as_people_write_them(text: str, seconds: float) -> None:
    assert parse_duration(text) == seconds


def test_bad_settings_are_refused_with_the_option(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--duration 'soon'"):
        parse_duration("soon")
    cfg = make_cfg()
    for settings, option in (
        (_settings(threshold=0.95), "--threshold 0.95"),
        (_settings(recouple_goal=0.25, threshold=0.2), "--goal 0.25"),
        (_settings(period_s=0.0), "--period 0.0"),
    ):
        with pytest.raises(ConfigError, match=option):
            settings.check(cfg)


def test_the_guard_command_with_an_aligner_and_with_a_trained_run(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(
        app,
        ["hold", "--aligner", "quadratic", "--config", "examples/testbed-drifting.toml", "--duration", "2h"]
        + ["--goal", "0.9", "--out", str(tmp_path / "a")],
    )
    assert result.exit_code == 0, result.output
    assert "on the testbed (simulated time)" in result.output
    assert "hold ended (the duration ended) after 2.00 h" in result.output
    assert (tmp_path / "a" / "power.png").is_file()
    run = tmp_path / "run"
    sets = [arg for s in (*TINY, "train.eval_every_steps=0") for arg in ("--set", s)]
    trained = runner.invoke(app, ["train", "--algo", "sac", "--steps", "100", "--run-dir", str(run), *sets])
    assert trained.exit_code == 0, trained.output
    # guard is the former name of hold, kept for scripts that use it
    held = runner.invoke(app, ["guard", f"{run}:100", "--duration", "10m", "--out", str(tmp_path / "b")])
    assert held.exit_code == 0, held.output
    assert "hold: run@100 on the testbed" in held.output
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["coupler"] == "run@100"
    both = runner.invoke(app, ["hold", str(run), "--aligner", "hill"])
    assert both.exit_code == 2 and "hold needs one policy" in both.output
    other = runner.invoke(app, ["hold", str(run), "--set", "env.history_length=2", "--duration", "1m"])
    assert other.exit_code == 2 and "set env.history_length=2, but the agent was trained with 4" in other.output


def test_the_power_plot_zooms_to_the_signal() -> None:
    from fibercouple.plots.holding import power_axis

    power = np.concatenate([np.full(990, 0.9), np.linspace(0.86, 0.93, 9), [0.0]])  # one dark reading in 1000
    low, high = power_axis(power, threshold=0.85, goal=0.9)
    assert 0.8 < low < 0.85 and 0.93 < high < 0.96  # not 0 … 1: the 0.85–0.93 band fills the plot
    assert power_axis(np.array([0.1, 0.95]), 0.85, 0.9) == pytest.approx((0.0, 1.0), abs=0.1)


def test_the_laser_s_pauses_count_neither_as_coupled_nor_as_lost_time() -> None:
    readings = np.array([[0.0, 0.9], [10.0, 0.8], [20.0, 0.9]])
    assert fraction_above(readings, 0.85, 30.0) == pytest.approx(20 / 30)
    # Dark from 5 to 15 s: 5 s of the first span (above) and 5 s of the second (below) drop out.
    assert fraction_above(readings, 0.85, 30.0, [(5.0, 15.0)]) == pytest.approx(15 / 20)
    # Dark through the whole below span: only coupled time is left.
    assert fraction_above(readings, 0.85, 30.0, [(10.0, 20.0)]) == pytest.approx(1.0)
    assert fraction_above(readings, 0.85, 30.0, [(2.0, 4.0), (25.0, 30.0)]) == pytest.approx(13 / 23)


def test_a_hold_on_a_full_disk_ends_in_a_sentence_with_a_fault_alert_and_its_axes_stopped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fibercouple.alerts import Alerter
    from fibercouple.errors import RunAbortedError

    cfg = make_cfg("seed=3", "testbed.drift_steps_per_s=[20, 0, 0, 0]")
    original = HoldLog.reading
    written = [0]

    def full_after_30(self: HoldLog, time_s: float, power: float, phase: str = "watch") -> None:
        written[0] += 1
        if written[0] > 30:
            raise sqlite3.OperationalError("database or disk is full")
        original(self, time_s, power, phase)

    monkeypatch.setattr(HoldLog, "reading", full_after_30)
    env = make_env(cfg)
    stops: list[int] = []
    guard = fiber_env(env).guard
    real_stop = guard.stop
    monkeypatch.setattr(guard, "stop", lambda: (stops.append(1), real_stop())[1])
    alerter = Alerter(None)
    settings = HoldSettings(threshold=0.85, recouple_goal=0.9, period_s=10.0, duration_s=3600.0)
    with pytest.raises(
        RunAbortedError, match=r"could not be written \(database or disk is full\); every axis was told"
    ):
        hold_coupling(env, make_aligner(cfg, np.random.default_rng(0)), settings, tmp_path / "h", seed=3,
                      stream=io.StringIO(), alerter=alerter)  # fmt: skip
    assert stops  # the table stopped before anything else
    assert [a["kind"] for a in alerter.sent] == ["fault"] and "disk is full" in alerter.sent[0]["message"]
    summary = json.loads((tmp_path / "h" / "summary.json").read_text())  # what still fits is written
    assert summary["stopped_by"] == "error" and "disk is full" in summary["error"]
