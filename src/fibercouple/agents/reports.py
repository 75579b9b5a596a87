"""Evaluate a run's checkpoint with a protocol; write CSV, JSON and a plot into the run folder; format a table."""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.agents.shipped import is_shipped
from fibercouple.agents.sources import RunRef, load_agent_under_test
from fibercouple.bench.factory import EventSink
from fibercouple.config import Config
from fibercouple.env.fiber_env import fiber_env, make_env
from fibercouple.episodes import Policy
from fibercouple.episodes.evaluation import (
    EVALUATE_COMMAND_SEED_OFFSET,
    evaluate_episodes,
    evaluate_shift,
    evaluate_until_goal,
)
from fibercouple.errors import ConfigError
from fibercouple.events import EventFanOut
from fibercouple.store.jsonfile import write_json
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog

PROTOCOLS = ("episodes", "until-goal", "shift")


@dataclass
class Report:
    """The outcome of :func:`evaluate_run`: the summary, the printed table and the files written."""

    protocol: str
    step: int
    summary: dict[str, Any]
    table: str
    files: list[Path]


def _fmt(value: float, spec: str = ".2f") -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def evaluate_run(
    run_dir: str | Path,
    protocol: str,
    *,
    step: int | None = None,
    tries: int = 100,
    episodes: int = 100,
    deterministic: bool = True,
    seed: int | None = None,
    config: Path | None = None,
    overrides: list[str] | None = None,
    on_event: EventSink | None = None,
    strict: bool = False,
) -> Report:
    """Evaluate the checkpoint at ``step`` (latest if None) of ``run_dir``; results in its ``evaluations/``.

    A shipped agent (:mod:`fibercouple.agents.shipped`) is not written into: its results go to
    ``runs/evaluations-<name>/``.

    :param config: the test conditions (a TOML file); default: the run's own configuration. ``overrides`` apply
        to either.
    :param strict: refuse a run whose newest checkpoint is damaged (by default the newest intact one is used, and
        ``on_event`` is told).
    :param on_event: also receives the bench's pauses, retries and stops, which go to the run's step log too.
    """
    if protocol not in PROTOCOLS:
        raise ConfigError(f"protocol={protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    run = RunDir.open(run_dir)
    policy, cfg = load_agent_under_test(
        RunRef(run.path, step), config, overrides or [], strict=strict, deterministic=deterministic
    )
    step = policy.step if policy.step is not None else 0
    for note in policy.notes:
        if on_event is not None:
            on_event("warning", f"warning: {note}")
    # A shipped agent's folder is the installed package's: its results go under runs/, its events only to the screen.
    shipped = is_shipped(run.path)
    steplog = None if shipped else StepLog(run.steplog_path)
    out_dir = Path("runs") / f"evaluations-{run.path.name}" if shipped else run.evaluations_dir

    def log(kind: str, message: str) -> None:
        if steplog is not None:
            steplog.log_event(step, kind, f"evaluate: {message}")

    record = EventFanOut(log, on_event)

    try:
        report = evaluate_policy(
            cfg,
            policy,
            protocol,
            out_dir,
            step=step,
            tries=tries,
            episodes=episodes,
            seed=seed,
            on_event=record,
        )
        share = report.summary.get("deferred")
        if share is not None:  # the deferring rule's count, in the run's log beside the evaluation's files
            log("deferred", f"{protocol}: the aligner moved alone in {share:.1%} of the agent's moves")
        return report
    finally:
        if steplog is not None:
            steplog.close()


def evaluate_policy(
    cfg: Config,
    policy: Policy,
    protocol: str,
    out_dir: Path,
    *,
    step: int = 0,
    tries: int = 100,
    episodes: int = 100,
    seed: int | None = None,
    on_event: EventSink | None = None,
) -> Report:
    """Run ``protocol`` with ``policy`` on a fresh env of ``cfg``; write the results into ``out_dir``."""
    env = make_env(cfg, on_event=on_event)
    misfit = policy.fits(env)
    if misfit is not None:
        env.close()
        raise ConfigError(f"{misfit}: only settings that keep the observation may be changed")
    seed = cfg.seed + EVALUATE_COMMAND_SEED_OFFSET if seed is None else seed
    env.reset(seed=seed)
    env.action_space.seed(seed)
    goal = cfg.env.p_goal
    fiber_env(env).set_goal(goal)
    stem = f"{protocol}-step{step}"
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    try:
        if protocol == "episodes":
            result = evaluate_episodes(env, policy, episodes)
            summary = result.summary()
            files.append(
                _write_csv(
                    out_dir / f"{stem}.csv",
                    ["episode", "start_power", "end_power", "steps", "outcome", "return", "duration_s", "reset_s"]
                    + ["deferred"],
                    [
                        (
                            i,
                            r.start_power,
                            r.end_power,
                            r.steps,
                            r.outcome,
                            r.episode_return,
                            r.end_time_s - r.start_time_s,
                            r.reset_s,
                            r.figures.get("deferred", ""),
                        )
                        for i, r in enumerate(result.records)
                    ],
                )
            )
            table = _episodes_table(summary, goal)
        elif protocol == "until-goal":
            until = evaluate_until_goal(env, policy, tries)
            summary = until.summary()
            files.append(_write_csv(out_dir / f"{stem}.csv", ["try", "reset_number", "time_in_s", "Power"], until.rows))
            files.append(
                _write_csv(
                    out_dir / f"{stem}-tries.csv",
                    ["try", "reached", "seconds_to_goal", "resets", "steps_in_final_episode"],
                    [tuple(asdict(t).values()) for t in until.tries],
                )
            )
            from fibercouple.plots.power_curves import plot_until_goal

            files.append(
                plot_until_goal(
                    until.rows, goal, out_dir / f"{stem}.png", title=f"until-goal, step {step}, goal {goal:g}"
                )
            )
            table = _until_goal_table(summary, goal)
        else:
            shift = evaluate_shift(env, policy, episodes, np.random.default_rng(seed))
            summary = {"results": [asdict(s) for s in shift]}
            files.append(
                _write_csv(
                    out_dir / f"{stem}.csv",
                    ["k", "episodes", "p_goal", "p_fail", "mean_final_power"],
                    [tuple(asdict(s).values()) for s in shift],
                )
            )
            table = "\n".join(
                [
                    f"shift: {episodes} episodes per k at goal {goal:g}, k optimum coordinates shifted by ±σ",
                    f"  {'k':>3} {'p_goal':>7} {'p_fail':>7} {'mean final power':>17}",
                ]
                + [f"  {s.k:>3} {s.p_goal:>7.2f} {s.p_fail:>7.2f} {s.mean_final_power:>17.3f}" for s in shift]
            )
    finally:
        env.close()
    summary = {"protocol": protocol, "step": step, "goal": goal, "seed": seed, **summary}
    json_path = out_dir / f"{stem}.json"
    write_json(json_path, summary)
    files.insert(0, json_path)
    return Report(protocol, step, summary, table, files)


def _write_csv(path: Path, header: list[str], rows: Any) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def _episodes_table(s: dict[str, Any], goal: float) -> str:
    st = s["steps_to_goal"]
    return "\n".join(
        [
            f"episodes: {s['episodes']} at goal {goal:g}",
            f"  p_goal {s['p_goal']:.2f}   p_fail {s['p_fail']:.2f}   mean final power {s['mean_final_power']:.3f}",
            "  steps to goal: "
            f"median {_fmt(st['median'], '.0f')}, p75 {_fmt(st['p75'], '.0f')}, max {_fmt(st['max'], '.0f')}",
            *_deferred_line(s),
        ]
    )


def _deferred_line(s: dict[str, Any]) -> list[str]:
    share = s.get("deferred")
    return (
        []
        if share is None
        else [f"  the aligner moved alone in {share:.0%} of the agent's moves (agent.residual_defer)"]
    )


def _until_goal_table(s: dict[str, Any], goal: float) -> str:
    def row(name: str, d: dict[str, float], spec: str) -> str:
        return f"  {name:<10} {_fmt(d['median'], spec):>8} {_fmt(d['p75'], spec):>7} {_fmt(d['max'], spec):>7}"

    return "\n".join(
        [
            f"until-goal: {s['tries']} tries at goal {goal:g}; reached {s['reached']:.0%}, "
            f"in the first episode {s['first_episode_success']:.0%}",
            f"  {'':<10} {'median':>8} {'p75':>7} {'max':>7}",
            row("seconds", s["seconds_to_goal"], ".1f"),
            row("steps", s["steps_to_goal"], ".0f"),
            row("resets", s["resets"], ".0f"),
            *_deferred_line(s),
        ]
    )
