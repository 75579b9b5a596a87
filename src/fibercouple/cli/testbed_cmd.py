"""``fibercouple testbed``: what a testbed's coupling looks like."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fibercouple.cli.common import ConfigOption, SetOption, settings, sub_app

testbed_app = sub_app("What a testbed's coupling looks like: its figures and its landscape.")


@testbed_app.command("show")
def testbed_show(
    config: ConfigOption = None,
    set_: SetOption = None,
    out: Annotated[Path, typer.Option(help="The landscape figure to write (PNG).", metavar="FILE")] = Path(
        "landscape.png"
    ),
) -> None:
    r"""The testbed's equivalent Gaussian at its optimum (widths, correlations, peak) and its landscape as a figure.

    The figure has a panel per pair of axes, the others at the optimum, with the separable fit that 1-D scans would
    calibrate drawn over it (testbed.model = "beam" computes the landscape from the optics in \[testbed.beam]).
    """
    from fibercouple.optics.beam import describe_coupling, separable_fit
    from fibercouple.plots.landscape import plot_landscape

    cfg = settings(config, set_)
    coupling = cfg.testbed.coupling()
    typer.echo(describe_coupling(coupling, cfg.testbed.axis_names))
    title = f"{cfg.testbed.model} testbed" + (f" ({config.name})" if config is not None else "")
    written = plot_landscape(coupling, cfg.testbed.axis_names, out, separable_fit(coupling), title)
    typer.echo(f"written: {written}")
