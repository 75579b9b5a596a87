"""One ``hold`` session: read the power every period; below the threshold, re-couple until the goal is met.

Every move is an env step or a reset move, so it passes through the safety guard. Time is the bench's clock: on
the virtual testbed it is simulated (waiting is :meth:`~fibercouple.bench.VirtualBench.wait`, so a day of drift
takes seconds); on the table it is the wall clock and the session sleeps between readings.

A re-coupling runs episodes of the agent (or aligner) that start where the mirrors are (no reset procedure, nothing
walks the power down), at most ``max_episodes``; when the power is below ``reset.neutral_below_power`` it first goes
back to neutral (which follows the table) and searches for light there.
"""

from __future__ import annotations

import contextlib
import errno
import math
import sqlite3
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np

from fibercouple import durations
from fibercouple.agents.progress import clock_text
from fibercouple.alerts import Alerter, CouplingWatch
from fibercouple.bench.protocol import Waitable
from fibercouple.config import save_config
from fibercouple.console import ConsoleLine
from fibercouple.env.fiber_env import fiber_env
from fibercouple.episodes import Policy, run_episode
from fibercouple.episodes.evaluation import distribution
from fibercouple.errors import FiberCoupleError, RunAbortedError, TravelExhaustedError
from fibercouple.events import EventFanOut
from fibercouple.holding.records import HoldSettings, HoldSummary, final_line
from fibercouple.holding.status import HoldNow, write_status
from fibercouple.holding.travel import TravelWatch, travel_words
from fibercouple.locks import ProcessLock
from fibercouple.plots.holding import plot_holding
from fibercouple.stops import stop_signal, stop_words
from fibercouple.store import layout
from fibercouple.store.holdlog import HoldLog, Recoupling, dark_overlap_s, fraction_above
from fibercouple.store.jsonfile import write_json

#: Wall-clock seconds between two writes of ``status.json`` (a state change writes at once).
STATUS_EVERY_S = 1.0


def parse_duration(text: str, option: str = "--duration") -> float:
    """``"24h"``, ``"90m"``, ``"30s"``, ``"2d"`` or a number of seconds → seconds (:mod:`fibercouple.durations`)."""
    return durations.parse_duration(text, f"{option} {text!r}")


def hold_coupling(
    env: gym.Env,
    policy: Policy,
    settings: HoldSettings,
    out_dir: Path,
    *,
    name: str | None = None,
    seed: int | None = None,
    stream: TextIO | None = None,
    interval_s: float = 30.0,
    sleep: Callable[[float], None] = time.sleep,
    events: EventFanOut | None = None,
    alerter: Alerter | None = None,
) -> HoldSummary:
    """Hold the coupling of ``env``'s bench with ``policy`` (a trained agent or an aligner) until the duration ends.

    Writes ``out_dir``: ``config.toml``, ``settings.json`` (the settings, at the start), ``hold.sqlite`` (readings,
    re-couplings, events), ``power.png`` and ``summary.json``; its ``.lock`` is held while the session runs. Ctrl-C
    stops every axis at once and still writes them (``stopped_by = "ctrl-c"``, or ``"sigterm"``); a bench error stops
    the axes, writes them, and is raised.

    :param name: what re-couples, for the files and the live line (default: the policy's name).
    :param seed: the first reset's seed (on the testbed it restarts the simulation).
    :param sleep: how to wait on the table's wall clock (tests pass a fake).
    :param events: the relay the env's bench reports to; its events go to the log too.
    :param alerter: raises ``coupling-lost``, ``coupling-regained``, ``laser-off``, ``fault`` and ``finished``
        (:mod:`fibercouple.alerts`).
    """
    name = name or policy.name
    inner = fiber_env(env)
    cfg = inner.config
    settings.check(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    # The folder's lock says the session runs (``fibercouple serve`` reads it) and keeps a second one off it.
    folder_lock = ProcessLock(out_dir / layout.LOCK, f"the hold session {out_dir}")
    try:
        save_config(cfg, out_dir / layout.CONFIG)
        log = HoldLog(out_dir / layout.HOLD_LOG, threshold=settings.threshold, axis_names=inner.guard.axis_names)
        write_json(out_dir / layout.HOLD_SETTINGS, {"coupler": name, **asdict(settings)})
    except BaseException:
        folder_lock.release()
        raise
    try:
        return _hold(env, policy, settings, out_dir, log, name, seed, stream, interval_s, sleep, events, alerter)
    finally:
        folder_lock.release()


def _hold(
    env: gym.Env,
    policy: Policy,
    settings: HoldSettings,
    out_dir: Path,
    log: HoldLog,
    name: str,
    seed: int | None,
    stream: TextIO | None,
    interval_s: float,
    sleep: Callable[[float], None],
    events: EventFanOut | None,
    alerter: Alerter | None,
) -> HoldSummary:
    """The session itself, once its folder is locked and its log open (see :func:`hold_coupling`)."""
    inner = fiber_env(env)
    line = ConsoleLine(stream if stream is not None else sys.stdout, interval_s)
    session = _Session(env, policy, settings, log, line, name, sleep, alerter, out_dir / layout.HOLD_STATUS)
    if events is not None:
        events.add(session.event, first=True)  # logged before it is shown
    error: BaseException | None = None
    try:
        session.run(seed)
    except KeyboardInterrupt:
        inner.guard.stop()  # SAFETY: every axis, at once, before anything is written
        session.stopped_by = "sigterm" if stop_signal() == "SIGTERM" else "ctrl-c"
        log.event(inner.guard.time_s(), "stop", f"stopped by {stop_words()}; every axis was told to stop")
    except TravelExhaustedError as err:  # the table is fine; its travel is not: a sentence, not a fault
        error = err
        session.stopped_by = "travel"
        log.event(session.now(), "travel-end", str(err))
    except FiberCoupleError as err:
        error = err
        session.stopped_by = "error"
        # The bench is what failed; its own stop path already reported what it could not stop.
        with contextlib.suppress(FiberCoupleError):
            inner.guard.stop()
        log.event(session.now(), "error", str(err))
    except (OSError, sqlite3.OperationalError) as err:
        # The folder could not be written (a full disk, a quota, a file system gone read-only): the table stops,
        # and the session ends as any other error does, with what still fits written.
        with contextlib.suppress(FiberCoupleError):
            inner.guard.stop()
        session.stopped_by = "error"
        error = RunAbortedError(
            f"the hold's folder {out_dir} could not be written ({_disk_words(err)}); every axis was told to stop. "
            "Free some space, then start the hold again"
        )
        with contextlib.suppress(OSError, sqlite3.Error):
            log.event(session.now(), "error", str(error))
    if events is not None:
        events.remove(session.event)
    summary = session.summary(str(error) if error is not None else None)
    if alerter is not None:
        alerter.close()
        if error is not None:
            alerter.send("fault", f"the hold stopped: {error}", hours=summary.hours)
        elif session.stopped_by == "duration":
            alerter.send("finished", final_line(summary), hours=summary.hours)
    with contextlib.suppress(OSError, FiberCoupleError):
        session.write_status(ended=summary.stopped_by, force=True)
    spans = [(r.start_time_s, r.end_time_s) for r in session.records]
    try:
        summary.files = [str(p) for p in _write_outputs(log, summary, settings, out_dir, name, spans)]
    except (OSError, sqlite3.Error) as err:
        if error is None:
            raise
        line.message(f"the summary and the plot could not be written either ({_disk_words(err)})")
    with contextlib.suppress(OSError, sqlite3.Error):
        log.close()
    line.message(final_line(summary))
    if error is not None:
        raise error
    return summary


def _disk_words(err: OSError | sqlite3.Error) -> str:
    if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full"
    return str(err.strerror if isinstance(err, OSError) and err.strerror else err)


class _Session:
    """The watch loop and the re-couplings of one session."""

    def __init__(
        self,
        env: gym.Env,
        policy: Policy,
        settings: HoldSettings,
        log: HoldLog,
        line: ConsoleLine,
        name: str,
        sleep: Callable[[float], None],
        alerter: Alerter | None = None,
        status_path: Path | None = None,
    ) -> None:
        self.env = env
        self.alerter = alerter
        self.watch = None if alerter is None else CouplingWatch(alerter, settings.threshold)
        if alerter is not None:  # every alert, and one that could not be sent, is an event of the session
            alerter.on_failure = self._alert_failed
            alerter.on_send = self._alert_sent
        self.inner = fiber_env(env)
        self.policy = policy
        self.settings = settings
        self.log = log
        self.line = line
        self.name = name
        self.sleep = sleep
        self.records: list[Recoupling] = []
        self.stopped_by = "duration"
        self.start_time_s = math.nan
        self.power = math.nan
        # Running totals for the live line: the time at or above the threshold, each reading holding until the next.
        self._last: tuple[float, float] | None = None
        self._above_s = 0.0
        self._total_s = 0.0
        #: [start, end] of each laser pause (end NaN while it lasts), on the bench's clock.
        self._dark: list[list[float]] = []
        self._counters: np.ndarray | None = None
        #: Fed where the re-couplings that reached the goal ended: the points of the drift fit.
        self.travel = TravelWatch(
            self.inner.guard,
            settings.travel_warning_s,
            settings.travel_low_share,
            settings.travel_fit_s,
            edge_steps=self.inner.config.env.max_action_steps,
            alert_s=None if alerter is None else alerter.rules.travel_s,
        )
        # What the page shows of a running session (status.json): its state, rewritten at most once a second.
        self.status_path = status_path
        self.state, self.episode, self.step = "starting", 0, 0
        self.last_alert: dict[str, Any] | None = None
        self._status_at = -math.inf

    def _alert_failed(self, text: str) -> None:
        self.log.event(self.now(), "alert-failed", text)

    def _alert_sent(self, kind: str, message: str) -> None:
        self.last_alert = {"kind": kind, "message": message, "time_s": self.now() - self.start_time_s}
        self.log.event(self.now(), "alert", f"{kind}: {message}")

    def event(self, kind: str, message: str) -> None:
        """An event of the bench: logged; a laser pause opens a dark span, its end closes it."""
        now = self.now()
        self.log.event(now, kind, message)
        if self.alerter is not None:
            self.alerter.bench_event(kind, message)
        if kind == "laser_pause":
            self._dark.append([now, math.nan])
        elif kind == "laser_resume" and self._dark and math.isnan(self._dark[-1][1]):
            self._dark[-1][1] = now

    def dark_spans(self, end_s: float) -> list[tuple[float, float]]:
        """The laser's pauses as (start, end) (s); one that lasts still ends at ``end_s``."""
        return [(a, end_s if math.isnan(b) else b) for a, b in self._dark]

    def reading(self, time_s: float, power: float, phase: str = "watch") -> None:
        self.log.reading(time_s, power, phase)
        if self.watch is not None and phase == "watch":
            self.watch.reading(time_s, power)
        if self._last is not None:
            start = self._last[0]
            dark = dark_overlap_s(np.array([start]), np.array([time_s]), self.dark_spans(time_s))[0]
            span = time_s - start - dark
            self._total_s += span
            self._above_s += span if self._last[1] >= self.settings.threshold else 0.0
        self._last = (time_s, power)

    def poll(self) -> None:
        """Ask every controller for its counter (a frozen one fails here); say so if one changed by itself."""
        counters = self.inner.guard.poll_positions()
        if self._counters is not None and not np.array_equal(counters, self._counters):
            changed = {
                name: int(d)
                for name, d in zip(self.inner.guard.axis_names, counters - self._counters, strict=True)
                if d
            }
            message = (
                f"the counters changed while nothing was sent: {changed} (steps); another program moved the "
                "mirrors, or a controller was reset"
            )
            self.log.event(self.now(), "moved", message)
            self.log.counters(self.now(), "moved", counters)
            self.line.message(f"warning: {message}")
        self._counters = counters

    def now(self) -> float:
        return self.inner.guard.time_s()

    def wait(self, seconds: float) -> None:
        if seconds <= 0:
            return
        bench = self.inner.bench
        if isinstance(bench, Waitable):
            bench.wait(seconds)
        else:
            self.sleep(seconds)

    def run(self, seed: int | None) -> None:
        inner, s = self.inner, self.settings
        inner.set_goal(s.recouple_goal)
        # The first reset seeds every random source (on the testbed: restarts it) and moves nothing.
        _, info = self.env.reset(seed=seed, options={"start_here": True})
        self.start_time_s = now = self.now()
        self.power = float(info["power"])
        end = math.inf if s.duration_s is None else self.start_time_s + s.duration_s
        self.log.event(now, "start", f"holding with {self.name}: threshold {s.threshold}, goal {s.recouple_goal}")
        self.poll()
        assert self._counters is not None
        self.log.counters(now, "start", self._counters)
        if self.power >= s.threshold:  # a coupled start is a point of the optimum's walk
            self.travel.found_optimum(now, self._counters)
        self.state = "watching"
        self.travel.update(now)
        while True:
            self.reading(now, self.power)
            assert self._counters is not None
            self.log.counters(now, "reading", self._counters, if_changed=True)
            if self.power < s.threshold:
                self._recouple(self.power, now)
                self._counters = self.inner.guard.positions_steps()  # where the re-coupling left them
            self.line.status(self._status())
            self.write_status()
            now = self.now()
            if now >= end:
                break
            # The next reading a period after this one (or after the re-coupling), never past the end.
            self.wait(min(s.period_s, end - now))
            self.power = self.inner.guard.read_power()
            now = self.now()  # after the reading: a laser pause during it is part of the span it closes
            self.poll()

    def _recouple(self, power: float, start_time_s: float) -> None:
        inner, s = self.inner, self.settings
        steps = episodes = reset_moves = 0
        reached = False
        clipped_before = inner.guard.clipped_axes_total
        self.state = "re-coupling"
        self.log.counters(self.now(), "recouple-start", inner.guard.positions_steps())
        while episodes < s.max_episodes and not reached:
            self.episode, self.step = episodes + 1, 0
            self.write_status(force=True)
            if power < inner.config.reset.neutral_below_power:
                report = inner.resetter.back_to_neutral(inner.guard)
                reset_moves += report.moves
                self.log.event(self.now(), "neutral", f"power {power:.4f}: back to neutral ({report.moves} moves)")
                self.reading(self.now(), report.power, "recouple")
            obs, info = self.env.reset(options={"start_here": True})
            record = run_episode(self.env, self.policy, obs, info, on_step=self._on_step)
            episodes += 1
            steps += record.steps
            for t, p in record.trace[1:]:
                self.reading(t, p, "recouple")
            power = record.end_power
            reached = record.outcome == "goal"
        rec = Recoupling(start_time_s, self.now(), self.power, power, steps, episodes, reset_moves, reached)
        positions = inner.guard.positions_steps()
        self.log.counters(rec.end_time_s, "recouple-end", positions)
        clipped = inner.guard.clipped_axes_total - clipped_before
        if clipped:
            self.log.event(
                rec.end_time_s,
                "clipped",
                f"the safety guard clipped {clipped} axis move{'s' if clipped > 1 else ''} of this re-coupling "
                "(to the safety window or to safety.max_agent_step_steps)",
            )
        self.log.recoupling(rec)
        self.records.append(rec)
        if self.watch is not None:
            self.watch.recoupling(reached, power)
        self.power = power
        verdict = "re-coupled" if reached else f"not re-coupled after {episodes} episodes"
        self.line.message(
            f"[{clock_text(rec.start_time_s - self.start_time_s)}] {verdict}: P {rec.start_power:.3f} → "
            f"{rec.end_power:.3f} in {rec.steps} steps, {rec.seconds:.1f} s"
        )
        self.state, self.episode, self.step = "watching", 0, 0
        if reached:
            self.travel.found_optimum(rec.end_time_s, positions)
        for notice in self.travel.after_recoupling(reached, self.now()):  # raises when the travel is used up
            if notice.alert and self.alerter is not None:
                travel = self.travel.travel
                assert travel is not None
                hours = float(travel.seconds_left[travel.tightest] / 3600)
                self.alerter.send("travel-low", notice.text, axis=travel.axis_names[travel.tightest], hours=hours)
            else:
                self.log.event(self.now(), "travel", notice.text)
                self.line.message(f"warning: {notice.text}")

    def _on_step(self, step: int, info: dict[str, Any]) -> None:
        self.step = step
        self._counters = np.asarray(info["positions_steps"])
        self.log.counters(float(info["time_s"]), "step", info["positions_steps"])
        self.write_status()

    def write_status(self, *, ended: str | None = None, force: bool = False) -> None:
        """``status.json``: what the session is doing now, for the page (at most once a second unless forced)."""
        if self.status_path is None or (not force and time.monotonic() - self._status_at < STATUS_EVERY_S):
            return
        self._status_at = time.monotonic()
        elapsed_s = self.now() - self.start_time_s if math.isfinite(self.start_time_s) else None
        now = HoldNow(self.state, self.power, self.episode, self.step, len(self.records), elapsed_s, self.last_alert)
        guard, counters = self.inner.guard, self._counters
        write_status(self.status_path, now, self.settings, guard, counters, self.travel.travel, ended)

    def _status(self) -> str:
        s = self.settings
        above = self._above_s / self._total_s if self._total_s > 0 else float(self.power >= s.threshold)
        seconds = [r.seconds for r in self.records]
        median = f", median {np.median(seconds):.1f} s" if seconds else ""
        travel = f" · {travel_words(self.travel.travel)}" if self.travel.travel is not None else ""
        return (
            f"hold {self.name}: {clock_text(self.now() - self.start_time_s)} P {self.power:.3f} "
            f"(threshold {s.threshold:g}) · above {above:.2%} · re-couplings {len(self.records)}{median}{travel}"
        )

    def summary(self, error: str | None) -> HoldSummary:
        s = self.settings
        readings = self.log.readings()
        end = self.now() if math.isfinite(self.start_time_s) else math.nan
        dark = self.dark_spans(end)
        return HoldSummary(
            coupler=self.name,
            threshold=s.threshold,
            recouple_goal=s.recouple_goal,
            period_s=s.period_s,
            start_time_s=self.start_time_s,
            end_time_s=end,
            readings=len(readings),
            fraction_above=fraction_above(readings, s.threshold, end, dark),
            recouplings=len(self.records),
            recouplings_reached=sum(r.reached for r in self.records),
            recoupling_seconds=distribution([r.seconds for r in self.records]),
            recoupling_steps=distribution([float(r.steps) for r in self.records]),
            stopped_by=self.stopped_by,
            laser_off_s=float(sum(b - a for a, b in dark)),
            laser_pauses=len(dark),
            error=error,
            travel=None if self.travel.travel is None else self.travel.travel.as_dict(),
        )


def _write_outputs(
    log: HoldLog,
    summary: HoldSummary,
    settings: HoldSettings,
    out_dir: Path,
    name: str,
    spans: list[tuple[float, float]],
) -> list[Path]:
    readings = log.readings()
    files = [out_dir / layout.HOLD_LOG] + [p for p in [out_dir / layout.HOLD_STATUS] if p.is_file()]
    if len(readings):
        title = f"hold {name}: {summary.fraction_above:.2%} of the time at or above {settings.threshold:g}"
        files.append(
            plot_holding(readings, spans, settings.threshold, settings.recouple_goal, out_dir / "power.png", title)
        )
    path = out_dir / layout.HOLD_SUMMARY
    data: dict[str, Any] = asdict(summary)
    data["files"] = [str(f) for f in [*files, path]]
    write_json(path, data)
    return [*files, path]
