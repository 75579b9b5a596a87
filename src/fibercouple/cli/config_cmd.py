"""``fibercouple config``: show and check configurations."""

from __future__ import annotations

import typer

from fibercouple.cli.common import ConfigOption, SetOption, settings, sub_app

config_app = sub_app("Show and check configurations.")


@config_app.command("show")
def config_show(config: ConfigOption = None, set_: SetOption = None) -> None:
    """Print the resolved configuration (defaults, file and overrides) as TOML, checked as train checks it."""
    from fibercouple.agents.registry import check_settings
    from fibercouple.config import dump_config

    cfg = settings(config, set_)
    check_settings(cfg)
    typer.echo(dump_config(cfg, show_unset=True), nl=False)
