"""The report stage: ``report.md`` and ``report.html`` (one self-contained file, its figures inside).

Both are written from one list of blocks — headings, paragraphs, tables, figures — so they say the same thing: every
figure the stages measured, the scans with their fits, the play, the coupling matrix, the align trace, the
deployment table, what to run next, and how long each stage took in table time and wall time.
"""

from __future__ import annotations

import base64
import csv
import html
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fibercouple.commission.context import StageContext
from fibercouple.commission.folder import STAGE_TITLES, STAGES
from fibercouple.commission.measure import ALIGNER_STATE
from fibercouple.commission.testbed import TABLE_FILE, TESTBED_FILE
from fibercouple.optics.calibration import load_scan_csv
from fibercouple.plots.commission import plot_align_trace, plot_coupling, plot_play, plot_scans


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
    return figures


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
            ("axis", "scan centre (steps)", "width σ (steps)", "σ from the curvature (steps)")
        ]
        from_curvature = couple.get("widths_from_curvature_steps", [float("nan")] * len(names))
        for i, axis in enumerate(names):
            if axis in scans:
                s = scans[axis]
                rows.append((axis, f"{s['centre_steps']:.0f}", f"{s['width_steps']:.0f}", f"{from_curvature[i]:.0f}"))
        out += [Block("h2", "Scans"), Block("table", rows=tuple(rows))]
        if "scans" in figures:
            out.append(Block("img", str(figures["scans"])))
    play = folder.results("play").get("axes", {})
    if play:
        rows = [("axis", "play median (steps)", "max (steps)", "measurements", "slope steps removed")]
        for axis in names:
            if axis in play:
                p = play[axis]
                rows.append((axis, f"{p['median_steps']:.0f}", f"{p['max_steps']:.0f}", str(len(p["zones_steps"])),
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
                f"{_fmt(couple['fitted_peak'], 4)}; P {_fmt(couple['reached'], 4)} was read at the optimum "
                f"{couple['optimum_steps']}. Meter noise {couple['noise_relative']:.3%} of a reading; the fit's "
                f"residual {couple['residual_rms']:.4f} in log P.",
            ),
        ]
        matrix = [("Λ", *names)] + [
            (a, *(f"{v:.3f}" for v in row)) for a, row in zip(names, couple["precision"], strict=True)
        ]
        out.append(Block("table", rows=tuple(matrix)))
        for key in ("coupling", "trace"):
            if key in figures:
                out.append(Block("img", str(figures[key])))
    agent = folder.results("agent")
    if agent.get("tests"):
        rows = [("table steps", "reached", "first episode", "median steps", "passed")]
        for t in agent["tests"]:
            rows.append((str(t["table_steps"]), f"{t['reached']:.0%}", f"{t['first_episode_success']:.0%}",
                         _fmt(t["steps_to_goal"]["median"], 0), "yes" if t["passed"] else "no"))  # fmt: skip
        out += [Block("h2", "Agent"), Block("p", f"Agent {agent.get('agent')}."), Block("table", rows=tuple(rows))]
    deploy = folder.results("deploy")
    if deploy:
        rows = [("coupler", "reached", "first episode", "median steps", "p90 steps", "passed")]
        for name, c in deploy["contenders"].items():
            rows.append((name, f"{c['reached']:.0%}", f"{c['first_episode_success']:.0%}",
                         _fmt(c["steps_to_goal"]["median"], 0), _fmt(c["steps_to_goal"]["p90"], 0),
                         "yes" if c["passed"] else "no"))  # fmt: skip
        out += [
            Block("h2", "Deployment test"),
            Block(
                "p",
                f"Until the goal {ctx.cfg.env.p_goal:g} from {deploy['tries']} starts on the table; passed at "
                "≥ 90 % first-episode success.",
            ),
            Block("table", rows=tuple(rows)),
        ]
    out += [Block("h2", "What to run next"), Block("code", _next_commands(ctx))]
    return out


def _next_commands(ctx: StageContext) -> str:
    folder = ctx.folder.path
    chosen = ctx.folder.results("deploy").get("chosen", "quadratic")
    table = folder / TABLE_FILE
    lines = [f"fibercouple align --config {table} --state {folder / ALIGNER_STATE}"]
    if chosen == "quadratic":
        lines.append(f"fibercouple hold --aligner quadratic --config {table} --duration 24h")
    else:
        lines.append(f"fibercouple hold {chosen} --config {table} --duration 24h")
    lines.append(f"fibercouple train --config {folder / TESTBED_FILE}   # pre-train on this table's testbed")
    return "\n".join(lines)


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


def _dithers_text(dithers: list[list[float]]) -> str:
    """The stretches where the aligner's moves undid each other, and what ended them, as a sentence."""
    if not dithers:
        return "No stretch of its moves undid itself (no dithering). "
    stretches = "; ".join(f"moves {int(a)}–{int(b)} at P {p:.3f}" for a, b, p in dithers)
    return (
        f"Its moves undid each other without a gain in {len(dithers)} stretch(es) ({stretches}); each ended when "
        "the aligner fitted the coupling afresh and probed along the valley. "
    )
