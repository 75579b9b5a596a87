"""Trained agents and aligners side by side, on identical starts: ``fibercouple compare``.

Every contender runs on a fresh env of one configuration, and try k of every contender begins with
``reset(seed=seed + k)`` (:func:`~fibercouple.episodes.evaluation.evaluate_common_starts`): the same start power and
positions for all. Agents act deterministically; aligners keep what they learn from one try to the next, as they
would on a table. The results go to ``compare.json`` (one entry per contender, with the keys of ``evaluate``'s
until-goal JSON), a CSV of the tries per contender (start power and counters included) and a PNG of the steps to
the goal of every contender on one axis.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fibercouple.bench.factory import EventSink
from fibercouple.config import Config
from fibercouple.env.fiber_env import fiber_env, make_env
from fibercouple.episodes import Policy
from fibercouple.episodes.evaluation import UntilGoalResult, evaluate_common_starts
from fibercouple.errors import ConfigError
from fibercouple.plots.steps_ecdf import plot_steps_ecdf
from fibercouple.store.jsonfile import write_json

PROTOCOLS = ("until-goal", "episodes")
#: until-goal: a try gives up after this many episodes (the paper's test never gave up).
MAX_EPISODES_PER_TRY = 100


@dataclass
class Comparison:
    """What :func:`compare` measured and wrote."""

    summaries: list[dict[str, Any]]
    results: dict[str, UntilGoalResult]
    table: str
    files: list[Path]


def compare(
    cfg: Config,
    contenders: list[Policy],
    out_dir: Path,
    *,
    protocol: str = "until-goal",
    tries: int = 100,
    seed: int = 0,
    on_event: EventSink | None = None,
    progress: Callable[[str], None] = lambda line: None,
) -> Comparison:
    """Run every contender from the same ``tries`` starts and write the comparison into ``out_dir``.

    :param contenders: policies (a run's agent or an aligner: :func:`~fibercouple.agents.sources.load_policy`).

    :param protocol: ``until-goal`` (episodes until the goal, at most 100 per try) or ``episodes`` (one episode
        per start: first-episode success only).
    """
    if protocol not in PROTOCOLS:
        raise ConfigError(f"--protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    if not contenders:
        raise ConfigError("nothing to compare: name runs (RUN or RUN:STEP) or --aligners")
    names = [c.name for c in contenders]
    if len(set(names)) != len(names):
        raise ConfigError(f"contenders must differ: {names}")
    per_try = MAX_EPISODES_PER_TRY if protocol == "until-goal" else 1
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries, results, files = [], {}, []
    for contender in contenders:
        env = make_env(cfg, on_event=on_event)
        try:
            misfit = contender.fits(env)
            if misfit is not None:
                raise ConfigError(f"{misfit}: compare contenders on a configuration they all fit")
            fiber_env(env).set_goal(cfg.env.p_goal)
            progress(f"{contender.name}: {tries} tries ...")
            result = evaluate_common_starts(env, contender, tries, seed, per_try)
        finally:
            env.close()
        results[contender.name] = result
        summaries.append({"name": contender.name, "kind": contender.kind, **result.summary()})
        files.append(_write_tries(out_dir / f"{_file_stem(contender.name)}.csv", result))
    meta = {"protocol": protocol, "goal": cfg.env.p_goal, "seed": seed, "tries": tries}
    json_path = out_dir / "compare.json"
    write_json(json_path, {**meta, "contenders": summaries})
    steps = {n: [t.steps_in_final_episode for t in r.tries if t.reached] for n, r in results.items()}
    seconds = {n: [t.seconds_to_goal for t in r.tries if t.reached] for n, r in results.items()}
    png = plot_steps_ecdf(
        steps, tries, out_dir / "compare.png", title=f"{protocol}, goal {cfg.env.p_goal:g}", seconds=seconds
    )
    return Comparison(summaries, results, _table(summaries, meta), [json_path, *files, png])


def _file_stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _write_tries(path: Path, result: UntilGoalResult) -> Path:
    n_axes = len(result.starts[0][1]) if result.starts else 0
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            ["try", "reached", "seconds_to_goal", "resets", "steps_in_final_episode", "moves", "deferred"]
            + ["start_power"]
            + [f"start_counter_{i}" for i in range(n_axes)]
        )
        for record, (power, counters) in zip(result.tries, result.starts, strict=True):
            deferred = "" if record.deferred is None else record.deferred
            writer.writerow(
                [record.try_index, record.reached, record.seconds_to_goal, record.resets]
                + [record.steps_in_final_episode, record.moves, deferred, power, *counters]
            )
    return path


def _fmt(value: float | None, spec: str) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _table(summaries: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    width = max(12, *(len(s["name"]) for s in summaries))
    lines = [
        f"compare ({meta['protocol']}): {meta['tries']} identical starts at goal {meta['goal']:g}, seed {meta['seed']}",
        f"  {'contender':<{width}} {'reached':>8} {'1st ep.':>8} {'steps median':>13} {'p75':>5} {'p90':>5} "
        f"{'seconds median':>15} {'p75':>6} {'resets':>7} {'deferred':>9}",
    ]
    for s in summaries:
        st, sec, res = s["steps_to_goal"], s["seconds_to_goal"], s["resets"]
        lines.append(
            f"  {s['name']:<{width}} {s['reached']:>8.0%} {s['first_episode_success']:>8.0%} "
            f"{_fmt(st['median'], '.0f'):>13} {_fmt(st['p75'], '.0f'):>5} {_fmt(st['p90'], '.0f'):>5} "
            f"{_fmt(sec['median'], '.1f'):>15} {_fmt(sec['p75'], '.1f'):>6} {_fmt(res['median'], '.0f'):>7} "
            f"{_fmt(s.get('deferred'), '.0%'):>9}"
        )
    if any(s.get("deferred") is not None for s in summaries):
        lines.append("  deferred: the share of a residual agent's moves its aligner made alone (agent.residual_defer)")
    return "\n".join(lines)
