"""The web application of ``fibercouple serve``: one page and a small read-only JSON API, on Starlette.

Every route answers ``GET`` (and ``HEAD``) only: nothing here moves the table, changes a run or writes a file.

- ``/``: the page (``static/index.html`` with its script, style and uPlot, all shipped in the wheel);
- ``/api/entries``: every entry under the served roots (:mod:`fibercouple.serve.catalog`);
- ``/api/entry?id=ID``: one entry's page (:mod:`fibercouple.serve.details`);
- ``/api/file?id=ID&name=NAME``: a figure or report in an entry's folder, sent sandboxed (it cannot run a script
  in the page's origin, nor load anything).

With a token, every request must carry it (``Authorization: Bearer``, the cookie set after ``/?token=…``, or
``?token=``); without one the server is on loopback only, and it answers only to a loopback ``Host`` so that a web
site that rebinds its name to 127.0.0.1 cannot read the page from a browser of this machine.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
from collections.abc import Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.requests import Request
from starlette.responses import PlainTextResponse, RedirectResponse, Response
from starlette.routing import Route

from fibercouple.serve.catalog import LIST_WAIT_S, Catalog
from fibercouple.serve.details import detail
from fibercouple.serve.files import UnreadableFileError, read_bytes

COOKIE = "fibercouple_token"
#: The page's own files (``static/``) and their types.
STATIC = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
    "uPlot.iife.min.js": "text/javascript; charset=utf-8",
    "uPlot.min.css": "text/css; charset=utf-8",
}
#: What an entry's files are sent as; any other file is not sent.
FILE_TYPES = {
    ".png": "image/png",
    ".html": "text/html; charset=utf-8",
    ".md": "text/plain; charset=utf-8",
    ".csv": "text/plain; charset=utf-8",
    ".toml": "text/plain; charset=utf-8",
    ".json": "text/plain; charset=utf-8",
}
FILE_LIMIT_BYTES = 50_000_000
_PAGE_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
    "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)
# A file of a run folder is untrusted: sandboxed (an origin of its own, no scripts), its figures inline only.
_FILE_POLICY = "sandbox; default-src 'none'; img-src data:; style-src 'unsafe-inline'"
LOOPBACK_NAMES = {"127.0.0.1", "localhost", "::1", "[::1]"}


def _json(data: Any, request: Request) -> Response:
    body = json.dumps(data, allow_nan=False, separators=(",", ":")).encode()
    tag = '"' + hashlib.blake2b(body, digest_size=12).hexdigest() + '"'
    headers = {"ETag": tag, "Cache-Control": "no-cache"}
    if request.headers.get("if-none-match") == tag:
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="application/json", headers=headers)


def _loopback_name(name: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.2 as well as 127.0.0.1): never a name a web page could rebind."""
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name.strip("[]")).is_loopback
    except ValueError:
        return False


def _host_name(host_header: str) -> str:
    """The name in a ``Host`` header, without its port (``[::1]:8050`` → ``[::1]``)."""
    if host_header.startswith("["):
        return host_header.split("]", 1)[0] + "]"
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


class _Guard(BaseHTTPMiddleware):
    """Read-only methods, the token or a loopback Host, and the security headers of every answer."""

    def __init__(self, app: Any, token: str | None) -> None:
        super().__init__(app)
        self.token = token

    def _has_token(self, request: Request) -> bool:
        assert self.token is not None
        expected = self.token.encode()
        given = [
            request.headers.get("authorization", "").removeprefix("Bearer ").strip(),
            request.cookies.get(COOKIE, ""),
            request.query_params.get("token", ""),
        ]
        return any(g and hmac.compare_digest(g.encode(), expected) for g in given)

    async def dispatch(self, request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        if request.method not in ("GET", "HEAD"):
            response: Response = PlainTextResponse(
                "this page only shows: it takes no requests that change anything", status_code=405
            )
        elif self.token is not None and not self._has_token(request):
            response = PlainTextResponse(
                "this page needs its token: open it as http://HOST:PORT/?token=TOKEN (the token given to "
                "`fibercouple serve --token` or --token-file)",
                status_code=401,
            )
        elif self.token is None and not _loopback_name(_host_name(request.headers.get("host", ""))):
            response = PlainTextResponse(
                "this page answers to 127.0.0.1 or localhost only; serve it with --token to reach it by another name",
                status_code=421,
            )
        elif self.token is not None and request.url.path == "/" and "token" in request.query_params:
            # Keep the token out of the address bar and the history: a cookie of this site only, then a clean URL.
            response = RedirectResponse("/", status_code=303)
            response.set_cookie(COOKIE, self.token, httponly=True, samesite="strict")
        else:
            response = await call_next(request)
        response.headers.setdefault("Content-Security-Policy", _PAGE_POLICY)
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Referrer-Policy"] = "no-referrer"
        return response


def make_app(roots: list[Path], token: str | None = None) -> Starlette:
    """The application over ``roots`` (folders); ``token`` None means loopback only (see the module docstring)."""
    # The endpoints run in Starlette's thread pool, side by side: one viewer of a slow entry never holds up another.
    catalog = Catalog(roots, list_wait_s=LIST_WAIT_S)

    def static(name: str) -> Response:
        data = resources.files("fibercouple.serve").joinpath("static", name).read_bytes()
        return Response(data, media_type=STATIC[name], headers={"Cache-Control": "no-cache"})

    def index(request: Request) -> Response:
        return static("index.html")

    def asset(request: Request) -> Response:
        name = request.path_params["name"]
        if name not in STATIC:
            return PlainTextResponse("no such file", status_code=404)
        return static(name)

    def entries(request: Request) -> Response:
        found = [e.public() for e in catalog.entries()]
        return _json({"entries": found, "roots": [r.name or str(r) for r in catalog.roots]}, request)

    def entry(request: Request) -> Response:
        found = catalog.resolve(request.query_params.get("id", ""))
        page = None if found is None else detail(catalog, found)
        if page is None:
            return PlainTextResponse("no such entry under the served folders", status_code=404)
        return _json(page, request)

    def file(request: Request) -> Response:
        name = request.query_params.get("name", "")
        suffix = Path(name).suffix.lower()
        found = catalog.resolve(request.query_params.get("id", ""))
        if found is None or suffix not in FILE_TYPES:
            return PlainTextResponse("no such file under the served folders", status_code=404)
        try:
            data = read_bytes(found.folder, name, FILE_LIMIT_BYTES)
        except UnreadableFileError:
            return PlainTextResponse("no such file under the served folders", status_code=404)
        headers = {"Content-Security-Policy": _FILE_POLICY, "Cache-Control": "no-cache"}
        return Response(data, media_type=FILE_TYPES[suffix], headers=headers)

    routes = [
        Route("/", index),
        Route("/static/{name}", asset),
        Route("/api/entries", entries),
        Route("/api/entry", entry),
        Route("/api/file", file),
    ]
    return Starlette(routes=routes, middleware=[Middleware(_Guard, token=token)])
