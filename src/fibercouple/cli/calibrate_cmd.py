"""``fibercouple calibrate``: a virtual testbed fitted to the table's scans and dead zones."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from fibercouple.cli.common import fail


def calibrate(
    scans: Annotated[list[Path], typer.Argument(help="One scan CSV per axis, in axis order.")],
    dead_zone: Annotated[list[Path] | None, typer.Option("--dead-zone", help="One dead-zone CSV per axis.")] = None,
    axes: Annotated[str, typer.Option(help="Axis names, comma-separated.")] = "m1x,m1y,m2x,m2y",
    amplitude: Annotated[
        float | None,
        typer.Option(
            help="Peak efficiency of the table (default: the highest efficiency the scans read; lab scan and "
            "commission write it).",
            metavar="P",
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="TOML file to write.", metavar="FILE")] = Path(
        "testbed.toml"
    ),
    model: Annotated[
        str,
        typer.Option(
            help="gaussian: the paper's fit; beam: the optics of --beam-config with each mount's tilt per step fitted "
            "to the scans.",
            metavar="gaussian|beam",
        ),
    ] = "gaussian",
    beam_config: Annotated[
        Path | None,
        typer.Option(
            help="A config whose \\[testbed.beam] describes your optics (default: the documented table).",
            metavar="FILE",
        ),
    ] = None,
    coupling_from: Annotated[
        Path | None,
        typer.Option(
            help="A config with the coupling measured on the table (testbed.precision; commission writes it in "
            "my-table.toml), shown beside the one the optics imply.",
            metavar="FILE",
        ),
    ] = None,
) -> None:
    """Fit a virtual testbed to your table's scans and dead zones; use it with --config to pre-train."""
    import tomli_w

    from fibercouple.bench.testbed_fit import is_dead_zone_csv
    from fibercouple.config import config_from_dict
    from fibercouple.optics.calibration import calibrate_testbed

    if model not in ("gaussian", "beam"):
        fail(f"--model {model!r}: expected gaussian or beam")
    if model == "gaussian" and (beam_config is not None or coupling_from is not None):
        fail("--beam-config and --coupling-from describe a beam testbed: give them with --model beam")
    # `--dead-zone A B C` hands only A to the option and B C to the positional list: sort them by their header.
    scan_files = [p for p in scans if not is_dead_zone_csv(p)]
    dead_zone_files = list(dead_zone or []) + [p for p in scans if is_dead_zone_csv(p)]
    sections = calibrate_testbed(scan_files, dead_zone_files or None, axes.split(","), amplitude)
    tb = sections["testbed"]
    if amplitude is None:
        typer.echo(f"  amplitude {tb['amplitude']:.4f}: the highest efficiency the scans read")
    for name, mu, sigma in zip(tb["axis_names"], tb["centre_steps"], tb["width_steps"], strict=True):  # type: ignore[call-overload]
        typer.echo(f"  {name}: centre {mu:.0f} steps, width {sigma:.0f} steps")
    if model == "beam":
        _beam_testbed(sections, beam_config, coupling_from)
    config_from_dict(sections)  # the result must be a valid configuration
    out.write_text(tomli_w.dumps(sections))
    typer.echo(f"written: {out}; pre-train on it with: fibercouple train --config {out}")


def _beam_testbed(sections: dict[str, Any], beam_config: Path | None, coupling_from: Path | None) -> None:
    """Make ``sections`` a beam testbed (:func:`~fibercouple.bench.testbed_fit.beam_testbed`) and say what it found."""
    import numpy as np

    from fibercouple.bench.testbed_fit import COUPLING_NOTE_ABOVE, beam_testbed
    from fibercouple.config import Config, load_config
    from fibercouple.optics.correlation import WORDS_ABOVE, coupling_words

    base = load_config(beam_config, []) if beam_config is not None else Config()
    measured = load_config(coupling_from, []).testbed.precision if coupling_from is not None else None
    if coupling_from is not None and measured is None:
        fail(f"--coupling-from {coupling_from}: it has no testbed.precision (commission's my-table.toml has one)")
    fit = beam_testbed(sections, base, measured)
    names = sections["testbed"]["axis_names"]
    per_axis = ", ".join(f"{n} {t:.4g} nrad" for n, t in zip(names, fit.tilt_per_step_nrad, strict=True))
    typer.echo(f"  beam testbed: tilt per step {per_axis}")
    typer.echo(
        f"  peak efficiency {fit.peak:.4f} = amplitude {fit.amplitude:.4f} × the optics' mode overlap {fit.overlap:.4f}"
    )
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    if fit.measured is None:
        shown = ", ".join(f"{names[i]}–{names[j]} {fit.implied[i, j]:+.4f}" for i, j in pairs)
        typer.echo(f"  correlation the optics imply: {shown}")
        for words in coupling_words(fit.implied, names):
            typer.echo(f"    the optics: {words}")
        return
    typer.echo("  correlation of each pair of axes (the sign: + the valley runs along their sum, − their difference):")
    for i, j in pairs:
        typer.echo(
            f"  {names[i]}–{names[j]}: the optics imply {fit.implied[i, j]:+.4f}, measured {fit.measured[i, j]:+.4f}"
        )
    for words in coupling_words(fit.measured, names):
        typer.echo(f"    measured: {words}")
    for words in coupling_words(fit.implied, names):
        typer.echo(f"    the optics: {words}")
    flipped = [
        f"{names[i]}–{names[j]}"
        for i, j in pairs
        if min(abs(fit.implied[i, j]), abs(fit.measured[i, j])) >= WORDS_ABOVE
        and np.sign(fit.implied[i, j]) != np.sign(fit.measured[i, j])
    ]
    if flipped:
        typer.echo(
            f"  note: {', '.join(flipped)} have opposite signs in the optics and on the table: one axis of each pair "
            "counts the other way in --beam-config than on the table (a mount turned round, a motor's direction "
            "reversed), or the table's geometry is not the one described; the gaussian testbed with the measured "
            "precision (--model gaussian, or commission's my-table.toml) is the closer copy"
        )
        return
    if fit.worst_difference > COUPLING_NOTE_ABOVE:
        typer.echo(
            f"  note: the measured coupling differs from the optics' by up to {fit.worst_difference:.2f}: two mirrors "
            "before a lens couple their axes as the geometry says, and no tilt per step changes that. Check the "
            "distances in --beam-config; where the table has more in the beam's path, the gaussian testbed with the "
            "measured precision (--model gaussian, or commission's my-table.toml) is the closer copy"
        )
