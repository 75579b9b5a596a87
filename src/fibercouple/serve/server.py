"""Running the page: the served folders and the token checked, the socket bound, uvicorn serving until Ctrl-C."""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable
from pathlib import Path

from fibercouple.errors import ConfigError

#: The folders served when none is named, where the commands write by default.
DEFAULT_ROOTS = ("runs", "studies", "commission")
#: A token shorter than this is refused: it would be guessed.
MIN_TOKEN_CHARS = 16
#: A token with fewer different characters than this is refused too (aaaaaaaaaaaaaaaa, 1212121212121212).
MIN_TOKEN_DISTINCT = 8


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def served_roots(named: list[Path]) -> list[Path]:
    """The folders to serve: those named (each must be a folder), else those of :data:`DEFAULT_ROOTS` that exist."""
    if named:
        for folder in named:
            if not folder.is_dir():
                what = "is a file" if folder.exists() else "does not exist"
                raise ConfigError(f"serve {folder}: the folder {what}; give folders that hold runs or sessions")
        return [folder.absolute() for folder in named]
    found = [Path(name).absolute() for name in DEFAULT_ROOTS if Path(name).is_dir()]
    if not found:
        raise ConfigError(
            f"serve: none of the default folders ({', '.join(DEFAULT_ROOTS)}) is here; run it where they are or "
            "name the folders to serve"
        )
    return found


def resolve_token(host: str, token: str | None, token_file: Path | None) -> str | None:
    """The token requests must carry: given, read from ``token_file``, or None (loopback only).

    :raises ConfigError: both given, an unreadable or short token, or a non-loopback host without one.
    """
    if token is not None and token_file is not None:
        raise ConfigError("serve: give --token or --token-file, not both")
    if token_file is not None:
        try:
            token = token_file.read_text()
        except (OSError, UnicodeDecodeError) as err:
            reason = err.strerror if isinstance(err, OSError) else "not text"
            raise ConfigError(f"--token-file {token_file} cannot be read: {reason or err}") from None
    if token is not None:
        token = token.strip()  # from any source: a space or a newline around it is not part of it
        make = "make one with `python -c 'import secrets; print(secrets.token_urlsafe())'`"
        if len(token) < MIN_TOKEN_CHARS:
            raise ConfigError(
                f"the token has {len(token)} characters (spaces around it left out): expected at least "
                f"{MIN_TOKEN_CHARS}; {make}"
            )
        if len(set(token)) < MIN_TOKEN_DISTINCT:
            raise ConfigError(
                f"the token has only {len(set(token))} different characters: expected at least "
                f"{MIN_TOKEN_DISTINCT}, it would be guessed; {make}"
            )
    if token is None and not is_loopback(host):
        raise ConfigError(
            f"--host {host} lets other machines reach the page: give --token-file FILE (or --token) so that only "
            "those who have it can read it, or keep the default --host 127.0.0.1"
        )
    return token


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host``:``port`` (``port`` 0: a free one).

    :raises ConfigError: the address is not this machine's or the port is taken.
    """
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port {port}: expected a port number from 1 to 65535 (0: any free port)")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)[0]
        sock = socket.socket(family, kind, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(128)
    except OSError as err:
        raise ConfigError(f"serve cannot listen on {host}:{port}: {err.strerror or err}") from None
    return sock


def serve(roots: list[Path], host: str, port: int, token: str | None, echo: Callable[[str], None] = print) -> None:
    """Serve the page over ``roots`` on ``host``:``port`` until Ctrl-C (or SIGTERM)."""
    import uvicorn

    from fibercouple.serve.app import make_app

    sock = bind(host, port)
    bound = sock.getsockname()[1]
    shown = f"[{host.strip('[]')}]" if ":" in host else host
    echo(f"serving {', '.join(str(r) for r in roots)} read-only on http://{shown}:{bound}/ (Ctrl-C stops)")
    if token is not None:
        echo(f"  open it as http://{shown}:{bound}/?token=… with the token; requests without it are refused")
    config = uvicorn.Config(make_app(roots, token), log_level="warning", access_log=False, lifespan="off")
    try:
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        sock.close()
