"""The TCP server under every emulated instrument: one thread per connection, replies sent at once."""

from __future__ import annotations

import contextlib
import socket
import socketserver
import threading
from collections.abc import Callable


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True  # a restarted emulator gets its fixed port back at once
    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler: type[socketserver.BaseRequestHandler]) -> None:
        super().__init__(address, handler)
        self.connections: set[socket.socket] = set()


def serve(host: str, port: int, serve_connection: Callable[[socket.socket], None], name: str) -> _Server:
    """Listen on ``host:port`` (0: a free port) and hand each connection to ``serve_connection`` in a thread.

    TCP_NODELAY is set on every connection: a real instrument answers over USB at once, while Nagle's algorithm would
    hold a reply behind an unacknowledged frame (an unsolicited MOVE_COMPLETED, say) for the client's delayed ACK,
    about 40 ms on Linux.
    """

    class Handler(socketserver.BaseRequestHandler):
        def handle(self) -> None:
            self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            server.connections.add(self.request)
            try:
                serve_connection(self.request)
            except OSError:  # the client went away (or the instrument was unplugged): the connection just ends
                pass
            finally:
                server.connections.discard(self.request)

    server = _Server((host, port), Handler)
    # A short poll interval: shutting an emulator down waits for one (socketserver's default of 0.5 s adds up in tests).
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.02}, name=name, daemon=True).start()
    return server


def shut(server: socketserver.BaseServer | None) -> None:
    """Stop accepting, close the listening socket and cut every open connection (an instrument unplugged)."""
    if server is not None:
        server.shutdown()
        server.server_close()
        for connection in list(getattr(server, "connections", ())):
            with contextlib.suppress(OSError):
                connection.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                connection.close()
