"""The ``fibercouple`` command: a front door that only parses, then calls into the layers.

One module per command group (:mod:`~fibercouple.cli.couple`: rollout, align, hold; :mod:`~fibercouple.cli.learning`:
train, evaluate, compare, plot; :mod:`~fibercouple.cli.study`; :mod:`~fibercouple.cli.lab`: the table and calibrate;
:mod:`~fibercouple.cli.config_cmd`, :mod:`~fibercouple.cli.testbed_cmd`, :mod:`~fibercouple.cli.serve_cmd`),
the options every command shares and options → settings in :mod:`~fibercouple.cli.common`. Commands are listed
in the order of the workflow.
"""

from __future__ import annotations

from typing import Annotated

import typer

from fibercouple.cli.calibrate_cmd import calibrate
from fibercouple.cli.commission_cmd import commission
from fibercouple.cli.common import CONTEXT, Commands
from fibercouple.cli.config_cmd import config_app
from fibercouple.cli.couple import align, hold, rollout
from fibercouple.cli.lab import doctor, lab_app
from fibercouple.cli.learning import compare, evaluate, plot, train
from fibercouple.cli.serve_cmd import serve
from fibercouple.cli.study import study_app
from fibercouple.cli.testbed_cmd import testbed_app

app = typer.Typer(
    cls=Commands,
    add_completion=False,
    no_args_is_help=True,
    context_settings=CONTEXT,
    help="Train and test agents that couple laser light into a fiber, on the virtual testbed or the table.\n\n"
    "Where to start: on the virtual testbed, `fibercouple align --config examples/testbed-coupled-rho9.toml` "
    "couples without training, and `fibercouple train` trains an agent; on the table, `fibercouple doctor`, then "
    "`fibercouple lab check`, `fibercouple commission` and `fibercouple hold` (README.md, docs/lab.md).",
)


def _version(show: bool) -> None:
    if show:
        from importlib.metadata import version

        typer.echo(f"fibercouple {version('fibercouple')}")
        raise typer.Exit


@app.callback()
def _options(
    version: Annotated[
        bool, typer.Option("--version", help="Show the version and exit.", callback=_version, is_eager=True)
    ] = False,
) -> None:
    """Train and test agents that couple laser light into a fiber, on the virtual testbed or the table."""


# The order of the workflow: configure, try, couple without training, train, test, compare, hold, study, the table.
app.add_typer(config_app, name="config")
app.add_typer(testbed_app, name="testbed")
app.command()(rollout)
app.command()(align)
app.command()(train)
app.command()(evaluate)
app.command()(compare)
app.command()(hold)
app.command("guard", hidden=True, help="The former name of hold.")(hold)
app.add_typer(study_app, name="study")
app.command()(plot)
app.add_typer(lab_app, name="lab")
app.command()(commission)
app.command()(calibrate)
app.command()(doctor)
app.command()(serve)


def main() -> None:
    """The ``fibercouple`` command."""
    # Typer turns a Ctrl-C that no command handled into exit status 130; the commands that move say what they left.
    app()


__all__ = ["app", "main"]
