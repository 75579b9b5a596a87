"""The report stage: ``report.md`` and ``report.html`` (one self-contained file, its figures inside).

Both are written from one list of blocks — headings, paragraphs, tables, figures — so they say the same thing: every
figure the stages measured, the scans with their fits, the play, the coupling matrix, the align trace, a cavity's
trace before and after, the deployment table, what to run next, and how long each stage took in table time and wall
time.
"""

from __future__ import annotations

import base64
import csv
import html
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.bench.lab.kinds import controller_kinds
from fibercouple.commission.context import StageContext
from fibercouple.commission.folder import STAGE_TITLES, STAGES
from fibercouple.commission.learn import PASS_FIRST_EPISODE
from fibercouple.commission.measure import ALIGNER_STATE
from fibercouple.commission.testbed import TABLE_FILE, TESTBED_FILE
from fibercouple.optics.calibration import load_scan_csv
from fibercouple.optics.cavity import trace_peaks
from fibercouple.optics.correlation import correlation_of, coupling_words
from fibercouple.plots.commission import (
    plot_align_trace,
    plot_cavity_traces,
    plot_coupling,
    plot_play,
    plot_scans,
)


@dataclass(frozen=True)
class Block:
    """One piece of the report: ``h2``, ``p``, ``code``, ``table`` (rows, the first the header) or ``img``."""

    kind: str
    text: str = ""
    rows: tuple[tuple[str, ...], ...] = ()


def _figures(ctx: StageContext) -> dict[str, Path]:
    folder = ctx.folder
    names = ctx.axis_names
    figures: dict[str, Path] = {}
    scans = folder.results("scans").get("axes", {})
    if scans:
        data = {}
        for axis in names:
            if axis in scans:
                scan = load_scan_csv(folder.path / scans[axis]["file"])
                data[axis] = (
                    scan.positions_steps,
                    scan.power_w,
                    scans[axis]["centre_steps"],
                    scans[axis]["width_steps"],
                )
        figures["scans"] = plot_scans(data, ctx.path("figures", "scans.png"))
    play = folder.results("play").get("axes", {})
    if play:
        zones = {a: np.clip(np.asarray(play[a]["zones_steps"]) - play[a]["slope_bias_steps"], 0, None) for a in play}
        figures["play"] = plot_play(zones, ctx.path("figures", "play.png"))
    couple = folder.results("couple")
    if couple:
        figures["coupling"] = plot_coupling(couple["precision"], names, ctx.path("figures", "coupling.png"))
        trace_path = folder.path / "couple" / "align_trace.csv"
        if trace_path.is_file():
            with trace_path.open() as fh:
                rows = list(csv.DictReader(fh))
            figures["trace"] = plot_align_trace(
                [float(r["time_s"]) for r in rows], [float(r["power"]) for r in rows],
                [r["event"] == "reset" for r in rows], ctx.cfg.env.p_goal, ctx.path("figures", "align_trace.png"),
            )  # fmt: skip
    traces = _cavity_traces(ctx)
    if traces:
        figures["cavity"] = plot_cavity_traces(traces, ctx.path("figures", "cavity_traces.png"))
    return figures


def _cavity_traces(ctx: StageContext) -> dict[str, tuple[Any, Any, Any, float]]:
    """The cavity's trace as the table was found and after the couple stage, with their peaks (a scope's table)."""
    scope = ctx.cfg.lab.scope
    out: dict[str, tuple[Any, Any, Any, float]] = {}
    for label, stage in (("as found", "first-light"), ("coupled", "couple")):
        saved = ctx.folder.results(stage).get("trace")
        if scope is None or not saved or not (ctx.folder.path / saved["file"]).is_file():
            continue
        times, volts = np.loadtxt(ctx.folder.path / saved["file"], delimiter=",", skiprows=1, unpack=True)
        detuning = scope.detuning_fsr(times)
        peaks, _ = trace_peaks(detuning, volts, scope.finesse, scope.floor_v)
        out[label] = (detuning, volts, peaks, float(saved["matching"]))
    return out


def _fmt(value: float, digits: int = 3) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def blocks(ctx: StageContext, figures: dict[str, Path]) -> list[Block]:
    """The report's content, stage by stage."""
    folder, names = ctx.folder, ctx.axis_names
    out = [Block("h1", f"Commissioning of the table ({', '.join(names)})")]
    out.append(Block("p", f"Folder {folder.path}; configuration {folder.config_file or 'as given'}."))
    timing: list[tuple[str, ...]] = [("stage", "status", "table time (s)", "wall time (s)", "moves", "what")]
    for name in STAGES:
        r = folder.stages[name]
        status = "this report" if name == "report" else r.status
        timing.append((name, status, f"{r.table_s:.1f}", f"{r.wall_s:.1f}", str(r.moves), STAGE_TITLES[name]))
    out += [Block("h2", "Stages"), Block("table", rows=tuple(timing))]
    resumed = [name for name in STAGES if folder.stages[name].interruptions]
    if resumed:
        out.append(
            Block("p", "Stopped and continued: " + "; ".join(
                f"{name} ({folder.stages[name].interruptions} time(s): {folder.stages[name].last_interruption})"
                for name in resumed) + ". What a stopped stage had measured was kept; it went on from there.")
        )  # fmt: skip
    step_nm = _step_nm(ctx)
    out.append(Block("p", _units_text(ctx, step_nm)))
    light = folder.results("first-light")
    if light:
        text = (
            f"Neutral read P {_fmt(light['neutral_power'], 4)}"
            + (f"; the search found P {_fmt(light['best_power'], 4)}" if light["searched"] else "")
            + (", which became neutral." if light["moved_neutral"] else "; neutral stayed where it was.")
        )
        out += [Block("h2", "First light"), Block("p", text)]
    scans = folder.results("scans").get("axes", {})
    couple = folder.results("couple")
    if scans:
        rows: list[tuple[str, ...]] = [
            ("axis", "scan centre (steps)", "width σ (steps)", "σ (µm of travel)", "σ from the curvature (steps)")
        ]
        from_curvature = couple.get("widths_from_curvature_steps", [float("nan")] * len(names))
        for i, axis in enumerate(names):
            if axis in scans:
                s = scans[axis]
                rows.append((axis, _pm(s["centre_steps"], s.get("centre_sd_steps")),
                             _pm(s["width_steps"], s.get("width_sd_steps")), _um(s["width_steps"], step_nm[i]),
                             f"{from_curvature[i]:.0f}"))  # fmt: skip
        out += [Block("h2", "Scans"), Block("table", rows=tuple(rows))]
        if "scans" in figures:
            out.append(Block("img", str(figures["scans"])))
    play = folder.results("play").get("axes", {})
    if play:
        rows = [("axis", "play median (steps)", "middle half (steps)", "median (µm)", "max (steps)",
                 "measurements", "slope steps removed")]  # fmt: skip
        for i, axis in enumerate(names):
            if axis in play:
                p = play[axis]
                half = f"{p['p25_steps']:.0f}–{p['p75_steps']:.0f}" if "p25_steps" in p else "–"
                rows.append((axis, f"{p['median_steps']:.0f}", half, _um(p["median_steps"], step_nm[i]),
                             f"{p['max_steps']:.0f}", str(len(p["zones_steps"])),
                             str(p["slope_bias_steps"])))  # fmt: skip
        out += [Block("h2", "Play"), Block("table", rows=tuple(rows))]
        if "play" in figures:
            out.append(Block("img", str(figures["play"])))
    if couple:
        out += [
            Block("h2", "Coupling and peak"),
            Block(
                "p",
                f"From the best point of the scans, the quadratic aligner reached P {_fmt(couple['align_power'])} "
                f"in {couple['align_moves']} moves ({couple['align_episodes']} episode(s)). "
                f"{_dithers_text(couple.get('dithers', []))}{couple['probes']} probes around the optimum (each "
                f"approached from {couple['approach_steps']} steps below) give a fitted peak of "
                f"{_fmt(couple['fitted_peak'], 4)}; P {_fmt(couple['reached'], 4)}{_mw(ctx, couple['reached'])} was "
                f"read at the optimum {couple['optimum_steps']}. Meter noise {couple['noise_relative']:.3%} of a "
                "reading; the fit's "
                f"residual {couple['residual_rms']:.4f} in log P."
                + (
                    f" {couple['unresolved_directions']} direction(s) of the peak lie flatter than the probes resolve "
                    "(a valley of axes that undo each other): their curvature is taken at its standard error."
                    if couple.get("unresolved_directions")
                    else ""
                ),
            ),
        ]
        words = coupling_words(correlation_of(couple["precision"]), names, couple.get("correlation_sd"))
        out.append(
            Block(
                "p",
                "The coupling the probes measured, as the correlation of each pair of axes (the sign as `testbed "
                "show` and `calibrate` print it): "
                + ("; ".join(words) if words else "no pair of axes is coupled")
                + ". The precision matrix Λ they fitted (σ units; for a pair coupled alone, its entry has the "
                "opposite sign of the correlation):",
            )
        )
        matrix = [("Λ", *names)] + [
            (a, *(f"{v:.3f}" for v in row)) for a, row in zip(names, couple["precision"], strict=True)
        ]
        out.append(Block("table", rows=tuple(matrix)))
        for key in ("coupling", "trace"):
            if key in figures:
                out.append(Block("img", str(figures[key])))
    if "cavity" in figures:
        before, after = light.get("trace") or {}, couple.get("trace") or {}
        out += [
            Block("h2", "The cavity's trace"),
            Block(
                "p",
                "The transmission as the cavity's length is scanned, as the table was found"
                + (f" (HG00 {before['matching']:.1%})" if before else "")
                + " and at the optimum"
                + (f" (HG00 {after['matching']:.1%})" if after else "")
                + ": a peak per transverse order at its Gouy offset, each marked where the reading found it; the "
                "mode-matching is HG00's peak over the sum of them all.",
            ),
            Block("img", str(figures["cavity"])),
        ]
    agent = folder.results("agent")
    if agent.get("tests"):
        rows = [("table steps", "reached", "first episode (95 % interval)", "median steps", "passed")]
        for t in agent["tests"]:
            rows.append((str(t["table_steps"]), f"{t['reached']:.0%}", _first_episode(t),
                         _fmt(t["steps_to_goal"]["median"], 0), "yes" if t["passed"] else "no"))  # fmt: skip
        out += [Block("h2", "Agent"), Block("p", f"Agent {agent.get('agent')}."), Block("table", rows=tuple(rows))]
    deploy = folder.results("deploy")
    if deploy:
        rows = [("coupler", "reached", "first episode (95 % interval)", "median steps", "p90 steps", "passed")]
        for name, c in deploy["contenders"].items():
            rows.append((name, f"{c['reached']:.0%}", _first_episode(c),
                         _fmt(c["steps_to_goal"]["median"], 0), _fmt(c["steps_to_goal"]["p90"], 0),
                         "yes" if c["passed"] else "no"))  # fmt: skip
        out += [
            Block("h2", "Deployment test"),
            Block(
                "p",
                f"Until the goal {ctx.cfg.env.p_goal:g} from {deploy['tries']} starts on the table, "
                f"{_stage_time(folder, 'deploy')}; passed when the 95 % Wilson interval of the first-episode success "
                f"lies at or above {PASS_FIRST_EPISODE:.0%}.",
            ),
            Block("table", rows=tuple(rows)),
        ]
    out += [Block("h2", "What to run next"), Block("code", _next_commands(ctx))]
    return out


def fibercouple_command() -> str:
    """How to run ``fibercouple`` as printed, from any folder: this environment's own script, else the one on PATH."""
    beside = Path(sys.executable).parent / ("fibercouple.exe" if sys.platform == "win32" else "fibercouple")
    if beside.is_file():
        return shlex.quote(str(beside))
    return shlex.quote(shutil.which("fibercouple") or "fibercouple")


def _next_commands(ctx: StageContext) -> str:
    """What to run next, from what the stages found: each line works as printed, from any folder."""
    folder = ctx.folder.path.resolve()
    exe = fibercouple_command()
    q = lambda path: shlex.quote(str(path))  # noqa: E731
    table, state = q(folder / TABLE_FILE), q(folder / ALIGNER_STATE)
    deploy = ctx.folder.results("deploy")
    contenders: dict[str, Any] = deploy.get("contenders", {})
    agent = next((name for name in contenders if name != "quadratic"), None)
    agent_passed = agent is not None and bool(contenders[agent].get("passed"))
    aligner_passed = bool(contenders.get("quadratic", {}).get("passed"))
    lines = [
        "# couple the table from where it is, with what the aligner learned here",
        f"{exe} align --config {table} --state {state}",
    ]
    if agent_passed and deploy.get("chosen") == agent:
        lines += ["# hold the coupling with the agent that passed the deployment test",
                  f"{exe} hold {q(agent)} --config {table} --duration 24h"]  # fmt: skip
    else:
        verdict = "passed" if aligner_passed else "did not pass, but is the best there is"
        lines += [f"# hold the coupling with the aligner (it {verdict} the deployment test)",
                  f"{exe} hold --aligner quadratic --config {table} --duration 24h"]  # fmt: skip
    # The configuration it was started with, where that file is still there; else the table's own (it has the same
    # devices, and what was found).
    given = Path(ctx.folder.config_file).resolve() if ctx.folder.config_file else None
    original = q(given) if given is not None and given.is_file() else table
    if not agent_passed:
        per_move = _seconds_per_move(ctx)
        cost = f", about {ctx.options.table_steps * per_move / 60:.0f} min of table time" if per_move else ""
        # The shipped agent steers a fiber's four mirror axes; any other table starts from its own testbed.
        shipped_fits = ctx.cfg.n_axes == 4 and ctx.cfg.lab.scope is None
        start = "the shipped agent (a residual over quadratic)" if shipped_fits else "SAC pre-trained on its testbed"
        lines += [
            f"# a learned coupler for this table: {start}, fine-tuned on it,",
            f"# tested after every {ctx.options.chunk_steps} steps until it passes or {ctx.options.table_steps} "
            f"steps{cost}",
            f"{exe} commission --config {original} --out {q(folder)} --agent {'pretrained' if shipped_fits else 'sac'}"
            " --from agent",
        ]
    lines += [
        "# pre-train on this table's virtual testbed (no table time)",
        f"{exe} train --config {q(folder / TESTBED_FILE)} --algo sac --steps 20000 --out {q(folder / 'runs' / 'sac')}",
        "# commission the table again after it changed (a new folder)",
        f"{exe} commission --config {original} --out {q(folder.parent / (folder.name + '-again'))}",
    ]
    return "\n".join(lines)


def _seconds_per_move(ctx: StageContext) -> float | None:
    """The deployment test's table time per move (s), the rate a fine-tune on the table goes at."""
    record = ctx.folder.stages.get("deploy")
    if record is None or not record.moves or not record.table_s:
        return None
    return record.table_s / record.moves


def _markdown(items: list[Block], root: Path) -> str:
    parts = []
    for b in items:
        if b.kind in ("h1", "h2"):
            parts.append(("# " if b.kind == "h1" else "## ") + b.text)
        elif b.kind == "p":
            parts.append(b.text)
        elif b.kind == "code":
            parts.append("```\n" + b.text + "\n```")
        elif b.kind == "img":
            parts.append(f"![{Path(b.text).stem}]({Path(b.text).relative_to(root)})")
        elif b.kind == "table":
            header, *body = b.rows
            lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(row) + " |" for row in body]
            parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def _html(items: list[Block]) -> str:
    parts = []
    for b in items:
        if b.kind in ("h1", "h2"):
            parts.append(f"<{b.kind}>{html.escape(b.text)}</{b.kind}>")
        elif b.kind == "p":
            parts.append(f"<p>{html.escape(b.text)}</p>")
        elif b.kind == "code":
            parts.append(f"<pre>{html.escape(b.text)}</pre>")
        elif b.kind == "img":
            data = base64.b64encode(Path(b.text).read_bytes()).decode("ascii")
            parts.append(f'<img alt="{html.escape(Path(b.text).stem)}" src="data:image/png;base64,{data}">')
        elif b.kind == "table":
            header, *body = b.rows
            head = "".join(f"<th>{html.escape(c)}</th>" for c in header)
            rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in body)
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
    style = (
        "body{font-family:sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem}"
        "table{border-collapse:collapse;margin:1rem 0}td,th{border:1px solid #ccc;padding:.2rem .5rem;"
        "text-align:right}th{background:#f3f3f3}img{max-width:100%}pre{background:#f6f6f6;padding:.5rem}"
    )
    title = html.escape(items[0].text if items else "commissioning")
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n"
    )


def write_report(ctx: StageContext) -> dict[str, Any]:
    """Write ``report.md`` (its figures beside it) and ``report.html`` (the figures inside)."""
    figures = _figures(ctx)
    items = blocks(ctx, figures)
    md = ctx.path("report.md")
    md.write_text(_markdown(items, ctx.folder.path))
    page = ctx.path("report.html")
    page.write_text(_html(items))
    ctx.echo(f"  written: {md} and {page}")
    return {"files": ["report.md", "report.html", *(str(p.relative_to(ctx.folder.path)) for p in figures.values())]}


def _step_nm(ctx: StageContext) -> list[float | None]:
    """Each axis' nominal step (nm of actuator travel), from its kind of controller (None: not known)."""
    by_name = {a.name: a for a in ctx.cfg.lab.actuators}
    kinds = controller_kinds()
    out: list[float | None] = []
    for name in ctx.axis_names:
        kind = kinds.get(by_name[name].kind) if name in by_name else None
        out.append(None if kind is None else kind.step_nm)
    return out


def _units_text(ctx: StageContext, step_nm: list[float | None]) -> str:
    """The step sizes the report converts with, and the input power, stated once."""
    kinds = controller_kinds()
    by_kind: dict[str, list[str]] = {}
    for axis in ctx.cfg.lab.actuators:
        by_kind.setdefault(axis.kind, []).append(axis.name)
    parts = []
    for kind, axes in by_kind.items():
        spec = kinds.get(kind)
        if spec is not None and spec.step_nm is not None:
            parts.append(f"{', '.join(axes)} ({kind}): {spec.step_nm:.3g} nm, {spec.step_source}")
        else:
            parts.append(f"{', '.join(axes)} ({kind}): not known, so shown in steps only")
    lo, hi = ctx.cfg.window_steps()
    window = ", ".join(
        f"{n} {_mm(a, s)}–{_mm(b, s)}" for n, a, b, s in zip(ctx.axis_names, lo, hi, step_nm, strict=True)
    )
    power = ctx.folder.results("check").get("input_power_w")
    given = (
        f" The input power at the check: {power * 1e3:.3g} mW (lab.calibration_slope and _offset_w)." if power else ""
    )
    tilt = ""
    beam = ctx.cfg.testbed.beam
    if ctx.cfg.testbed.model == "beam" and beam is not None:  # the optics are described: a step is also a tilt
        tilts = ", ".join(f"{n} {t:.4g} nrad" for n, t in zip(ctx.axis_names, beam.tilt_per_step_nrad, strict=True))
        tilt = f" With the optics of [testbed.beam], one step tilts its mirror by {tilts}."
    return (
        "Units: one step is taken as this much actuator travel — " + "; ".join(parts) + f". The safety window: "
        f"{window}.{tilt}{given} Figures are given with their standard errors (±) where a fit has them."
    )


def _pm(value: float, sd: float | None) -> str:
    """``11993 ± 12``: a value in steps with its standard error (the value alone when there is none)."""
    return f"{value:.0f}" if sd is None or not np.isfinite(sd) else f"{value:.0f} ± {sd:.0f}"


def _um(steps: float, step_nm: float | None) -> str:
    return "–" if step_nm is None else f"{steps * step_nm / 1000:.3g}"


def _mm(steps: float, step_nm: float | None) -> str:
    return f"{steps:.0f} steps" if step_nm is None else f"{steps * step_nm / 1e6:.3g} mm"


def _mw(ctx: StageContext, efficiency: float) -> str:
    """`` (11.3 mW of 12.3 mW)``: an efficiency as power at the fiber, where the check measured the input."""
    power = ctx.folder.results("check").get("input_power_w")
    if not power or not np.isfinite(efficiency):
        return ""
    return f" ({efficiency * power * 1e3:.3g} mW of {power * 1e3:.3g} mW)"


def _first_episode(test: dict[str, Any]) -> str:
    """``29/30 (83–99 %)``: the first-episode successes with their 95 % Wilson interval (the share, for old files)."""
    first = test.get("first_episode")
    if not isinstance(first, dict):
        return f"{test['first_episode_success']:.0%}"
    return f"{first['successes']}/{first['tries']} ({first['low95']:.0%}–{first['high95']:.0%})"


def _stage_time(folder: Any, stage: str) -> str:
    """How long a stage kept the table busy, as a phrase (``7.5 min of table time``)."""
    seconds = folder.stages[stage].table_s if stage in folder.stages else None
    return "its table time not recorded" if not seconds else f"{seconds / 60:.1f} min of table time"


def _dithers_text(dithers: list[list[float]]) -> str:
    """The stretches where the aligner's moves undid each other, and what ended them, as a sentence."""
    if not dithers:
        return "No stretch of its moves undid itself (no dithering). "
    stretches = "; ".join(f"moves {int(a)}–{int(b)} at P {p:.3f}" for a, b, p in dithers)
    return (
        f"Its moves undid each other without a gain in {len(dithers)} stretch(es) ({stretches}); each ended when "
        "the aligner fitted the coupling afresh and probed along the valley. "
    )
