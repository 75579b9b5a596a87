"""``study report``, ``study show`` and ``fibercouple plot``: a study's tables and figures, from its run folders.

The report (``report.md`` in the study folder) has, per group (a value of the study): the paper's metric and the
IQM with 95 % CIs at the marked steps (:mod:`fibercouple.studies.metrics`), p_goal and p_fail of the last
deterministic evaluation and the until-goal figures of each final model (medians over the runs, with their
range), the learning curves (``curves.png``), bars at the marked steps (``bars.png``) and the aggregate curves as
CSV (``curves.csv``), so a figure can be redrawn elsewhere.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fibercouple.errors import ConfigError
from fibercouple.plots.study_curves import plot_bars, plot_learning_curves
from fibercouple.store import layout
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from fibercouple.studies import metrics
from fibercouple.studies.estimate import estimate
from fibercouple.studies.runner import load_study_folder, run_status
from fibercouple.studies.spec import ScaledStudy, load_study, plan_runs
from fibercouple.studies.worker import read_status

REPORT_FILE = "report.md"


@dataclass
class RunResult:
    """One run's figures for the report."""

    name: str
    group: str
    seed: int
    status: str
    curve: pd.DataFrame  # the paper's metric of this run: step, value, smoothed, ewmstd
    p_goal: float = float("nan")
    p_fail: float = float("nan")
    until_goal: dict[str, Any] = field(default_factory=dict)


@dataclass
class WrittenReport:
    """What :func:`write_report` wrote, and its main table as text."""

    markdown: Path
    table: str
    files: list[Path]


# -- study show ---------------------------------------------------------------------------------------------------
def describe_study(name_or_path: str, scale: str = "full", extra: list[str] | None = None) -> str:
    """A study in words: what it varies and fixes, where it differs from the authors' code, and its runs."""
    spec = load_study(name_or_path)
    scaled = plan_runs(spec, scale, extra)
    lines = [f"{spec.name}: {spec.title}"]
    if spec.paper:
        lines.append(f"  paper: {spec.paper}")
    if spec.description:
        lines.append("  " + " ".join(spec.description.split()))
    lines.append(f"  fixed: {', '.join(spec.base) or '(the defaults)'}")
    for key, values in spec.grid.items():
        lines.append(f"  varied: {key} in {values}")
    for variant in spec.variants:
        pre = f"; pretrained {variant.pretrain.steps} steps with {variant.pretrain.set}" if variant.pretrain else ""
        lines.append(f"  variant {variant.name}: {', '.join(variant.set) or '(the base)'}{pre}")
    for text in spec.deviations:
        lines.append(f"  differs from the authors' code: {text}")
    groups = sorted({r.group for r in scaled.runs})
    lines.append(
        f"  at scale {scale}: {len(scaled.runs)} runs ({len(groups)} groups × {scaled.seeds} seeds) of "
        f"{scaled.steps} steps, until-goal test of {scaled.runs[0].until_goal_tries} tries per final model"
    )
    cost = estimate([r.cost for r in scaled.runs], os.cpu_count() or 1)
    lines.append(f"  cost: {cost.sentence()}")
    for group in groups:
        lines.append(f"    {group}")
    return "\n".join(lines)


# -- gathering ----------------------------------------------------------------------------------------------------
def _run_result(run_dir: Path, name: str, group: str, seed: int, status: str) -> RunResult:
    curve = pd.DataFrame(columns=["step", "value", "smoothed", "ewmstd"])
    result = RunResult(name, group, seed, status, curve)
    run = RunDir.open(run_dir) if (run_dir / layout.CONFIG).is_file() else None
    if run is None or not run.steplog_path.is_file():
        return result
    cfg = run.config()
    episodes = metrics.read_episodes(run.steplog_path)
    n_steps = run.hyperparameters().get("n_steps")
    raw = metrics.ep_rew_mean(episodes, cfg.agent.algo, int(n_steps) if n_steps is not None else None)
    result.curve = metrics.smooth(raw, metrics.r_max(cfg))
    evaluation = _last_evaluation(run.steplog_path)
    if evaluation is not None:
        result.p_goal, result.p_fail = evaluation
    status_file = read_status(run_dir) or {}
    result.until_goal = dict(status_file.get("until_goal") or {})
    return result


def _last_evaluation(steplog: Path) -> tuple[float, float] | None:
    log = StepLog(steplog)
    try:
        rows = log.query("SELECT p_goal, p_fail FROM evaluations ORDER BY step DESC LIMIT 1")
    finally:
        log.close()
    return (float(rows[0][0]), float(rows[0][1])) if rows else None


def gather(folder: Path, scaled: ScaledStudy) -> list[RunResult]:
    """Every run of the study folder, in the plan's order (a run not started has an empty curve)."""
    return [
        _run_result(folder / "runs" / r.name, r.name, r.group, r.seed, run_status(folder, r)[0]) for r in scaled.runs
    ]


# -- the report ---------------------------------------------------------------------------------------------------
def _groups(results: list[RunResult]) -> dict[str, list[RunResult]]:
    groups: dict[str, list[RunResult]] = {}
    for r in results:
        groups.setdefault(r.group, []).append(r)
    return groups


def _marks(scaled: ScaledStudy) -> list[int]:
    """The study's marked steps up to the run length, and the end.

    A short run (a reduced scale) that would keep fewer than three gets its quarters too (on the paper's 500-step
    grid where it is long enough).
    """
    steps = scaled.steps
    marks = sorted({m for m in scaled.spec.marks_steps if m <= steps} | {steps})
    if len(marks) < 3:
        grid = metrics.ROUND_STEPS if steps >= 4 * metrics.ROUND_STEPS else 1
        marks = sorted({max(grid, round(steps * q / 4 / grid) * grid) for q in (1, 2, 3)} | set(marks))
    return marks


def _paper_at(stats: pd.DataFrame, step: int) -> tuple[float, float, float]:
    rows = stats[stats["step"] <= step]
    if not len(rows):
        return (float("nan"), float("nan"), float("nan"))
    row = rows.iloc[-1]
    return float(row["mean"]), float(row["lower"]), float(row["upper"])


def _median_range(values: list[float], spec: str = ".2f") -> str:
    v = np.array([x for x in values if np.isfinite(x)], dtype=float)
    if not v.size:
        return "–"
    if v.size == 1:
        return f"{v[0]:{spec}}"
    return f"{np.median(v):{spec}} ({v.min():{spec}}–{v.max():{spec}})"


def write_report(folder: Path, reps: int = 5000) -> WrittenReport:
    """Write ``report.md``, ``curves.png``, ``bars.png`` and ``curves.csv`` into the study folder."""
    folder = Path(folder)
    scaled = load_study_folder(folder)
    results = gather(folder, scaled)
    groups = _groups(results)
    marks = _marks(scaled)
    grid = metrics.round_steps_for(scaled.steps)
    stats = {g: metrics.aggregate([r.curve for r in runs], grid) for g, runs in groups.items()}
    iqms = {
        m: metrics.iqm({g: np.array([metrics.value_at(r.curve, m) for r in runs]) for g, runs in groups.items()}, reps)
        for m in marks
    }
    spec = scaled.spec
    title = f"{spec.title or spec.name} ({scaled.scale}: {scaled.steps} steps, {scaled.seeds} seeds)"
    files = [
        plot_learning_curves(stats, folder / "curves.png", title),
        plot_bars({g: [_paper_at(stats[g], m) for m in marks] for g in groups}, marks, folder / "bars.png", title),
    ]
    csv_path = folder / "curves.csv"
    pd.concat([s.assign(group=g) for g, s in stats.items() if len(s)] or [pd.DataFrame()]).to_csv(csv_path, index=False)
    files.append(csv_path)

    metric_table = _metric_table(groups, stats, iqms, marks)
    outcome_table = _outcome_table(groups)
    done = sum(r.status == "done" for r in results)
    md = [
        f"# {spec.title or spec.name}",
        "",
        f"Study `{spec.name}` at scale **{scaled.scale}**: {len(results)} runs ({len(groups)} groups × "
        f"{scaled.seeds} seeds) of {scaled.steps} steps; {done} done." + (f" {spec.paper}." if spec.paper else ""),
        "",
    ]
    if scaled.extra:
        md += [f"Settings added to every run: `{' '.join(scaled.extra)}`.", ""]
    if spec.description:
        md += [" ".join(spec.description.split()), ""]
    if spec.deviations:
        md += ["Where this differs from the authors' code:", ""] + [f"- {d}" for d in spec.deviations] + [""]
    md += [
        "## Normalised return",
        "",
        "Paper: the paper's metric (SB3's `ep_rew_mean` over the last 100 episodes / R_max, `ewm(alpha=0.01)`, mean "
        f"over seeds ± 2σ, at steps rounded to {grid}"
        + ("" if grid == metrics.ROUND_STEPS else f", not the paper's {metrics.ROUND_STEPS}: the runs are short")
        + "). IQM: interquartile mean over seeds of the unsmoothed value, [95 % stratified-bootstrap CI] (rliable).",
        "",
        metric_table,
        "",
        "![learning curves](curves.png)",
        "",
        "![bars](bars.png)",
        "",
        "## Final models",
        "",
        "p_goal, p_fail: the last deterministic evaluation (`train.eval_episodes` episodes); until-goal: the paper's "
        "test of the final model. Medians over seeds (range).",
        "",
        outcome_table,
        "",
        "## Runs",
        "",
        "| run | seed | status | paper metric at the end | p_goal |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        end = metrics.value_at(r.curve, scaled.steps, "smoothed") if len(r.curve) else float("nan")
        md.append(f"| {r.name} | {r.seed} | {r.status} | {_fmt(end)} | {_fmt(r.p_goal)} |")
    path = folder / REPORT_FILE
    path.write_text("\n".join(md) + "\n")
    return WrittenReport(path, metric_table + "\n\n" + outcome_table, [path, *files])


def _fmt(value: float, spec: str = ".2f") -> str:
    return f"{value:{spec}}" if np.isfinite(value) else "–"


def _metric_table(
    groups: dict[str, list[RunResult]],
    stats: dict[str, pd.DataFrame],
    iqms: dict[int, dict[str, metrics.Interval]],
    marks: list[int],
) -> str:
    head = "| group | " + " | ".join(f"paper @ {m:,} | IQM @ {m:,}".replace(",", " ") for m in marks) + " |"
    lines = [head, "|---|" + "---|---|" * len(marks)]
    for g in groups:
        cells = []
        for m in marks:
            mean, _, high = _paper_at(stats[g], m)
            paper = f"{mean:.2f} ± {(high - mean):.2f}" if np.isfinite(mean) else "–"
            cells += [paper, iqms[m][g].text()]
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _outcome_table(groups: dict[str, list[RunResult]]) -> str:
    lines = [
        "| group | p_goal | p_fail | until-goal reached | first-episode success | median steps to goal |",
        "|---|---|---|---|---|---|",
    ]
    for g, runs in groups.items():
        ug = [r.until_goal for r in runs]
        lines.append(
            f"| {g} | {_median_range([r.p_goal for r in runs])} | {_median_range([r.p_fail for r in runs])} | "
            f"{_median_range([u.get('reached', np.nan) for u in ug])} | "
            f"{_median_range([u.get('first_episode_success', np.nan) for u in ug])} | "
            f"{_median_range([_number(u.get('median_steps')) for u in ug], '.0f')} |"
        )
    return "\n".join(lines)


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else float("nan")


# -- fibercouple plot ---------------------------------------------------------------------------------------------
def plot_paths(paths: list[Path], out: Path) -> Path:
    """The paper's learning curves of run folders (each its own group) and study folders (their groups)."""
    stats: dict[str, pd.DataFrame] = {}
    for path in paths:
        path = Path(path)
        if (path / layout.STUDY).is_file():
            scaled = load_study_folder(path)
            grid = metrics.round_steps_for(scaled.steps)
            for g, runs in _groups(gather(path, scaled)).items():
                name = f"{scaled.spec.name}: {g}" if len(paths) > 1 else g
                stats[name] = metrics.aggregate([r.curve for r in runs], grid)
        elif (path / layout.CONFIG).is_file():
            steps = RunDir.open(path).config().train.total_steps
            grid = metrics.round_steps_for(steps)
            stats[path.name] = metrics.aggregate([_run_result(path, path.name, path.name, 0, "").curve], grid)
        else:
            raise ConfigError(f"{path} is neither a run folder (config.toml) nor a study folder (study.toml)")
    return plot_learning_curves(stats, out)
