"""The TCP server under every emulated instrument: one thread per connection, replies sent at once."""

from __future__ import annotations

import socket
import socketserver
import threading
from collections.abc import Callable


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True  # a restarted emulator gets its fixed port back at once
    daemon_threads = True


def serve(host: str, port: int, serve_connection: Callable[[socket.socket], None], name: str) -> _Server:
    """Listen on ``host:port`` (0: a free port) and hand each connection to ``serve_connection`` in a thread.

    TCP_NODELAY is set on every connection: a real instrument answers over USB at once, while Nagle's algorithm would
    hold a reply behind an unacknowledged frame (an unsolicited MOVE_COMPLETED, say) for the client's delayed ACK,
    about 40 ms on Linux.
    """

    class Handler(socketserver.BaseRequestHandler):
        def handle(self) -> None:
            self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            serve_connection(self.request)

    server = _Server((host, port), Handler)
    threading.Thread(target=server.serve_forever, name=name, daemon=True).start()
    return server


def shut(server: socketserver.BaseServer | None) -> None:
    """Stop accepting and close the listening socket (open connections end with their threads)."""
    if server is not None:
        server.shutdown()
        server.server_close()
