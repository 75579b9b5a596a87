"""The stages that measure the table: check, first light, scans, play and couple.

Every move passes through the safety guard (in moves of at most ``safety.max_reset_step_steps``, the window checked
before the first), every reading through the laser check (a laser pause pauses the stage), and each stage opens the
table once, holding its lock. A stage that works axis by axis (scans, play) records each axis as it finishes, so a
stage that was stopped continues at the axis it stopped on.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from fibercouple.aligners import make_aligner
from fibercouple.aligners.align import align_now, save_state
from fibercouple.aligners.quadratic import QuadraticAligner
from fibercouple.bench.lab.bench import LabBench
from fibercouple.bench.lab.calibration import (
    measure_dead_zone,
    plan_dead_zone,
    plan_scan,
    scan_axis,
    write_dead_zone_csv,
    write_scan_csv,
)
from fibercouple.bench.lab.check import run_lab_check
from fibercouple.bench.lab.devices.scope import VisaScope
from fibercouple.bench.safety import SafetyGuard
from fibercouple.commission.context import CommissionError, StageContext, mean_efficiency, mount_model
from fibercouple.commission.curvature import CurvatureFit, fit_curvature, probe_points
from fibercouple.env import ResetProcedure, make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.optics.calibration import fit_scan

#: The aligner's learned state, kept in the folder for ``align --state`` and ``hold``.
ALIGNER_STATE = "aligner.json"
#: Readings at a dead-zone start point, for the threshold of a response (4 σ of their noise at least).
NOISE_PROBE_READINGS = 8
#: The smallest efficiency change that counts as a response in the play stage (the lab dead-zone default).
MIN_RESPONSE = 0.002
#: Steps of each dead-zone increment (the paper's appendix B).
PLAY_INCREMENT_STEPS = 10
#: The aligner's episodes in the couple stage before it gives up.
COUPLE_EPISODES = 10
#: Probes whose fitted optimum lies farther than this from their centre (σ) are taken again around the optimum.
RECENTRE_ABOVE_SIGMA = 0.2


def check(ctx: StageContext) -> dict[str, Any]:
    """``lab check``: identities, settings, the laser, the counters in the window, a wiggle of each axis (if lit)."""
    start = time.monotonic()
    report = run_lab_check(
        ctx.cfg, ctx.options.wiggle_steps, lambda line: ctx.echo(f"  {line}"), ctx.cfg.reset.neutral_below_power
    )
    ctx.table_s += time.monotonic() - start  # the check holds the table from its first connection to its end
    if not report.ok:
        raise CommissionError("the check failed: " + "; ".join(report.problems))
    return {"responses": report.responses, "input_power_w": report.input_power_w}


def first_light(ctx: StageContext) -> dict[str, Any]:
    """Neutral first; if it is dark there, the first-light search; what it finds becomes neutral only if better."""
    cfg = ctx.cfg
    with ctx.table() as (bench, guard):
        procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(cfg.seed))
        old = procedure.neutral_steps.copy()
        bench.read_power()  # the table as it was found (a cavity's trace of it is kept for the report)
        trace = save_trace(ctx, bench, "before")
        report = procedure.find_light(guard, echo=lambda line: ctx.echo(f"  {line}"))
        power_here, _ = mean_efficiency(bench, 3)
        counters = bench.positions_steps()
    centre_power = report.centre_power if report.centre_power is not None else report.power
    better = bool(np.any(counters != old)) and power_here > centre_power
    if better:
        ctx.found("reset.neutral_steps", counters.tolist())
        ctx.echo(f"  light found: P {power_here:.4f} at {counters.tolist()}, better than neutral's {centre_power:.4f}")
    else:
        ctx.echo(f"  light at neutral: P {centre_power:.4f}; neutral stays {old.tolist()}")
    return {
        "neutral_power": centre_power,
        "searched": bool(np.any(counters != old)),
        "best_power": max(power_here, centre_power),
        "neutral_steps": (counters if better else old).tolist(),
        "moved_neutral": better,
        "moves": report.moves,
        "trace": trace,
    }


def scans(ctx: StageContext) -> dict[str, Any]:
    """A 1-D scan of each axis through the best point (the others stay), each axis back to its start after."""
    options = ctx.options
    done: dict[str, Any] = ctx.folder.stages["scans"].results.setdefault("axes", {})
    with ctx.table() as (bench, guard):
        guard.move_to(ctx.best_steps())
        todo = [a for a in ctx.axis_names if a not in done]
        plans = [plan_scan(guard, bench, a, options.scan_range_steps, options.scan_points) for a in todo]
        for plan in plans:
            ctx.echo(plan.describe())
        if todo:
            seconds = sum(p.seconds for p in plans)
            ctx.ask(f"scan {', '.join(todo)} as planned (about {seconds:.0f} s)?")
        for axis in todo:
            readings = scan_axis(
                guard, bench, axis, options.scan_range_steps, options.scan_points, echo=lambda s: ctx.echo(f"  {s}")
            )
            ctx.moves += options.scan_points + 1
            path = write_scan_csv(ctx.path("scans", f"scan_{axis}.csv"), *readings)
            fit = fit_scan(readings.positions_steps, readings.power_w)
            done[axis] = {
                "file": str(path.relative_to(ctx.folder.path)),
                "centre_steps": fit.centre_steps,
                "width_steps": fit.width_steps,
                "centre_sd_steps": fit.centre_sd_steps,
                "width_sd_steps": fit.width_sd_steps,
                "peak_w": float(np.max(readings.power_w)),
                "peak_efficiency": float(np.max(readings.efficiency)),
            }
            ctx.echo(
                f"  {axis}: centre {fit.centre_steps:.0f} ± {fit.centre_sd_steps:.0f} steps, width "
                f"{fit.width_steps:.0f} ± {fit.width_sd_steps:.0f} steps"
            )
            ctx.folder.save()  # this axis is done, whatever happens to the next
    widths = [round(done[a]["width_steps"], 1) for a in ctx.axis_names]
    ctx.found("aligner.width_steps", widths)
    return {"axes": done, "width_steps": widths}


def play(ctx: StageContext) -> dict[str, Any]:
    """The paper's dead-zone procedure on each axis, from the slope of the peak (one width below the best point)."""
    options = ctx.options
    scanned = ctx.folder.results("scans")["axes"]
    done: dict[str, Any] = ctx.folder.stages["play"].results.setdefault("axes", {})
    best = ctx.best_steps()
    with ctx.table() as (bench, guard):
        todo = [a for a in ctx.axis_names if a not in done]
        for axis in todo:
            guard.move_to(_slope_point(ctx, best, axis, scanned))
            ctx.echo(plan_dead_zone(guard, bench, axis, options.play_repeats, options.play_far_steps).describe())
        if todo:
            ctx.ask(f"measure the play of {', '.join(todo)} ({options.play_repeats} times each)?")
        for axis in todo:
            guard.move_to(_slope_point(ctx, best, axis, scanned))
            level, noise = mean_efficiency(bench, NOISE_PROBE_READINGS)
            threshold = max(MIN_RESPONSE, 4 * noise)
            zones = measure_dead_zone(
                guard, bench, axis, options.play_repeats, options.play_far_steps, PLAY_INCREMENT_STEPS, threshold,
                echo=lambda s: ctx.echo(f"  {s}"),
            )  # fmt: skip
            # The procedure counts the steps until the power changes by the threshold: on the slope that takes
            # threshold / slope steps beyond the play itself, which the testbed's play must not include.
            slope_per_step = max(level, 1e-12) / scanned[axis]["width_steps"]
            bias = round(threshold / slope_per_step / PLAY_INCREMENT_STEPS) * PLAY_INCREMENT_STEPS
            play_steps = np.clip(zones - bias, 0, None)
            raw = write_dead_zone_csv(ctx.path("play", f"dead_zone_{axis}.csv"), zones)
            corrected = write_dead_zone_csv(ctx.path("play", f"play_{axis}.csv"), play_steps)
            done[axis] = {
                "file": str(raw.relative_to(ctx.folder.path)),
                "play_file": str(corrected.relative_to(ctx.folder.path)),
                "zones_steps": zones.tolist(),
                "slope_bias_steps": bias,
                "threshold": threshold,
                "median_steps": float(np.median(play_steps)),
                "p25_steps": float(np.percentile(play_steps, 25)),
                "p75_steps": float(np.percentile(play_steps, 75)),
                "max_steps": float(np.max(play_steps)),
            }
            ctx.moves += int(options.play_repeats * (3 + np.mean(zones) / PLAY_INCREMENT_STEPS))
            ctx.echo(
                f"  {axis}: play median {np.median(play_steps):.0f} steps, max {np.max(play_steps):.0f} (the "
                f"procedure's counts less {bias} steps of slope)"
            )
            ctx.folder.save()
        guard.move_to(best)
    if mount_model(ctx.cfg) == "backlash":
        # From here on the aligner follows the measured play (the couple stage, my-table.toml, later commands).
        ctx.found("aligner.play_steps", [round(done[a]["median_steps"], 1) for a in ctx.axis_names])
    return {"axes": done}


def _slope_point(ctx: StageContext, best: NDArray[np.int64], axis: str, scanned: dict[str, Any]) -> NDArray[np.int64]:
    point = best.copy()
    i = ctx.axis_names.index(axis)
    point[i] -= round(scanned[axis]["width_steps"])
    return point


def couple(ctx: StageContext) -> dict[str, Any]:
    """The quadratic aligner to the goal (its state kept), then the curvature and the peak around the optimum."""
    cfg = ctx.cfg
    aligner = make_aligner(cfg, np.random.default_rng(cfg.seed), "quadratic")
    assert isinstance(aligner, QuadraticAligner)
    trace: list[dict[str, Any]] = []
    env = _TraceRecorder(make_env(cfg, on_event=ctx.bench_event), trace)
    guard = fiber_env(env).guard
    bench = guard.bench
    assert isinstance(bench, LabBench)
    try:
        # From the best point the scans found (where the play stage left the mirrors; a resumed commissioning goes
        # back there): the paper's reset would first move away from it.
        guard.move_to(ctx.best_steps())
        result = align_now(
            env, aligner, cfg.env.p_goal, COUPLE_EPISODES, seed=cfg.seed, echo=lambda s: ctx.echo(f"  {s}")
        )
        ctx.moves += result.moves
        if not result.reached:
            save_state(aligner, ctx.path(ALIGNER_STATE))
            raise CommissionError(
                f"the quadratic aligner did not reach env.p_goal={cfg.env.p_goal:g} in {COUPLE_EPISODES} episodes "
                f"(best P {max(t['power'] for t in trace):.3f}): lower the goal (--goal) or check the scans' widths"
            )
        ctx.echo(f"  coupled: P {result.power:.3f} after {result.moves} moves; now the curvature around the optimum")
        width = aligner.width_steps  # the scanned widths: the aligner's σ units and the probes'
        # Where the aligner puts the optimum; already at the goal, it never moved: where the mirrors are.
        if aligner.reference is None:
            guess = guard.positions_steps().astype(np.float64)
        else:
            guess = aligner.reference + aligner.optimum * width
        approach = _approach_steps(ctx)
        fit, centre, probes = _probe_peak(ctx, guard, bench, guess, width, approach)
        optimum = np.rint(centre + fit.optimum_sigma * width).astype(np.int64)
        _approach(guard, optimum, approach)
        reached, noise = mean_efficiency(bench, ctx.options.noise_readings)
        trace_after = save_trace(ctx, bench, "after")
    finally:
        ctx.table_s += bench.time_s() - bench.laser.paused_s
        env.close()
    aligner.h = fit.curvature  # the aligner's σ units are the scanned widths, as the fit's: it starts knowing H
    save_state(aligner, ctx.path(ALIGNER_STATE))
    _write_trace(ctx, trace)
    _write_probes(ctx, probes)
    ctx.found("reset.neutral_steps", optimum.tolist())
    # The peak the model aligners expect: with it a later align knows from its first reading how far the optimum is.
    ctx.found("aligner.peak_power", round(float(np.clip(fit.peak, 1e-3, 1.0)), 4))
    widths_from_curvature = fit.widths_steps(width)
    ctx.echo(
        f"  peak: fitted {fit.peak:.4f}, reached {reached:.4f} at {optimum.tolist()}; meter noise "
        f"{noise / reached:.2%} of the reading"
    )
    return {
        "align_moves": result.moves,
        "align_episodes": result.episodes,
        "align_power": result.power,
        "dithers": [list(d) for d in aligner.dithers],
        "optimum_steps": optimum.tolist(),
        "curvature": fit.curvature.tolist(),
        "precision": fit.precision.tolist(),
        "precision_sd": None if fit.precision_sd is None else fit.precision_sd.tolist(),
        "correlation_sd": None if fit.correlation_sd is None else fit.correlation_sd.tolist(),
        "widths_from_curvature_steps": widths_from_curvature.tolist(),
        "fitted_peak": fit.peak,
        "reached": reached,
        "noise_relative": noise / reached,
        "residual_rms": fit.residual_rms,
        "unresolved_directions": fit.unresolved,
        "approach_steps": approach,
        "probes": len(probes),
        "trace": trace_after,
    }


def save_trace(ctx: StageContext, bench: LabBench, name: str) -> dict[str, Any] | None:
    """A cavity's last trace as ``traces/<name>.csv`` (time_s, volts) and its mode-matching; None without a scope."""
    scope = bench.fiber
    trace = getattr(scope, "last_trace", None)
    if trace is None or not isinstance(scope, VisaScope):
        return None
    path = ctx.path("traces", f"{name}.csv")
    np.savetxt(path, np.column_stack([trace.times_s, trace.volts]), delimiter=",", header="time_s,volts", comments="")
    return {"file": str(path.relative_to(ctx.folder.path)), "matching": scope.matching(trace)}


def _approach_steps(ctx: StageContext) -> int:
    """How far below each point a probe starts, so that every axis arrives moving forward, its play taken up."""
    axes = ctx.folder.results("play").get("axes", {})
    largest = max((max(a["zones_steps"]) for a in axes.values()), default=0)
    return int(max(200, 2 * largest))


def _approach(guard: SafetyGuard, target: NDArray[np.int64], approach_steps: int) -> None:
    """Go to ``target`` from ``approach_steps`` below it on every axis (the play taken up the same way each time)."""
    guard.move_to(target - approach_steps)
    guard.move_to(target)


def _probe_peak(
    ctx: StageContext,
    guard: SafetyGuard,
    bench: LabBench,
    guess: NDArray[np.float64],
    width: NDArray[np.float64],
    approach: int,
) -> tuple[CurvatureFit, NDArray[np.float64], list[tuple[list[int], float]]]:
    """Probe around ``guess`` and fit; once more around the fitted optimum if it lay far from the guess.

    :returns: the fit, the centre its σ coordinates are measured from, and every probe (counters, efficiency).
    """
    centre = np.asarray(guess, dtype=np.float64)
    probes: list[tuple[list[int], float]] = []
    for attempt in (1, 2):
        targets = np.rint(centre + probe_points(len(width)) * width).astype(np.int64)
        guard.check_plan(np.vstack([targets, targets - approach]), "the probes around the optimum")
        efficiencies = []
        for target in targets:
            _approach(guard, target, approach)
            efficiency, _ = mean_efficiency(bench, ctx.options.probe_readings)
            efficiencies.append(efficiency)
            probes.append((target.tolist(), efficiency))
        ctx.moves += 2 * len(targets)
        fit = fit_curvature((targets - centre) / width, np.asarray(efficiencies))
        ctx.echo(
            f"  probes {attempt}: {len(targets)} points, peak {fit.peak:.4f}, optimum "
            f"{np.round(fit.optimum_sigma, 3).tolist()} σ from their centre"
        )
        if attempt == 2 or np.linalg.norm(fit.optimum_sigma) <= RECENTRE_ABOVE_SIGMA:
            break
        centre = centre + fit.optimum_sigma * width
    return fit, centre, probes


class _TraceRecorder(gym.Wrapper):
    """Every reset and move of the aligner, for the report's trace."""

    def __init__(self, env: gym.Env, trace: list[dict[str, Any]]) -> None:
        super().__init__(env)
        self.trace = trace

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self.trace.append({"event": "reset", "time_s": float(info["time_s"]), "power": float(info["power"])})
        return obs, info

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.trace.append({"event": "move", "time_s": float(info["time_s"]), "power": float(info["power"])})
        return obs, reward, terminated, truncated, info


def _write_trace(ctx: StageContext, trace: list[dict[str, Any]]) -> None:
    lines = ["event,time_s,power"] + [f"{t['event']},{t['time_s']:.3f},{t['power']:.6g}" for t in trace]
    ctx.path("couple", "align_trace.csv").write_text("\n".join(lines) + "\n")


def _write_probes(ctx: StageContext, probes: list[tuple[list[int], float]]) -> None:
    header = ",".join([*ctx.axis_names, "efficiency"])
    rows = [",".join([*(str(x) for x in target), f"{eta:.6g}"]) for target, eta in probes]
    ctx.path("couple", "probes.csv").write_text("\n".join([header, *rows]) + "\n")
