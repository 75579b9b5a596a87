"""``fibercouple serve``: a read-only live page over the folders that the other commands write."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def serve(
    folders: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Folders to serve (default: runs, studies and commission, those that exist here).",
            metavar="DIR",
            show_default=False,
        ),
    ] = None,
    host: Annotated[
        str,
        typer.Option(help="Address to listen on; another than loopback needs --token-file or --token.", metavar="HOST"),
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to listen on (0: any free port).", metavar="PORT")] = 8050,
    token: Annotated[
        str | None,
        typer.Option(
            help="A secret every request must carry (16 characters or more, 8 of them different); --token-file "
            "keeps it out of `ps`.",
            envvar="FIBERCOUPLE_SERVE_TOKEN",
            metavar="TOKEN",
        ),
    ] = None,
    token_file: Annotated[
        Path | None, typer.Option(help="A file that holds the token (its first line).", metavar="FILE")
    ] = None,
) -> None:
    """Show every run, hold session, study and commissioning under the folders on one web page, live.

    Training runs show their success and fail rates, normalised return, evaluations, the learner's updates per
    table step and their events; hold sessions their power against time with the threshold, the goal and each
    re-coupling; studies and commissionings their tables, figures and reports. The page only reads: nothing on it
    moves the table or changes a run. It listens on 127.0.0.1 unless --host says otherwise, with a token then.
    """
    from fibercouple.serve.server import resolve_token, served_roots
    from fibercouple.serve.server import serve as run_server

    roots = served_roots(list(folders or []))
    secret = resolve_token(host, token, token_file)
    try:
        run_server(roots, host, port, secret, echo=typer.echo)
    except KeyboardInterrupt:  # the way a page server is ended, by hand or by a service manager: no error
        from fibercouple.stops import stop_words

        typer.echo(f"serve stopped by {stop_words()}")
