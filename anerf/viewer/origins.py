"""The viewer's websocket talks only to its own page: a handshake from a foreign ``Origin`` is refused (403).

A browser lets any page open a websocket to ``ws://127.0.0.1:PORT``; without this check a site open
in another tab could receive every dataset image and rendered frame (cross-site WebSocket hijacking).
Browsers always send ``Origin`` on a websocket handshake, and a page cannot forge it, so the server
accepts:

* the viewer's own origins: ``http(s)://`` + ``localhost``, ``127.0.0.1``, ``[::1]``, the ``--host``
  it serves on (with a wildcard host, ``0.0.0.0`` / ``::``, also this machine's host name), each at
  the port it is bound to;
* no ``Origin`` at all: not a browser (a script, :class:`~anerf.viewer.client.BrowserLikeClient`),
  which no web page can make a user's browser be.

A list of hosts, not "Origin equals Host": a DNS-rebinding page (``evil.example`` resolved to
127.0.0.1) sends matching ``Origin`` and ``Host`` headers.

viser opens its server inside :class:`viser.ViserServer`'s constructor, with no hook of its own for
the handshake; :func:`origin_checked` puts one in for that call: while it is open, the websockets
``serve`` that viser calls chains :func:`check_origin` before viser's own ``process_request`` (its
page and assets). The check applies to the websocket upgrades only; the page itself is public.
"""

from __future__ import annotations

import contextlib
import http
import socket
import threading
from typing import Any, Iterator
from urllib.parse import urlsplit

__all__ = ["allowed_hosts", "origin_allowed", "origin_checked"]

_LOCAL = ("localhost", "127.0.0.1", "::1")
_WILDCARD = ("", "0.0.0.0", "::")
_PATCH_LOCK = threading.Lock()


def allowed_hosts(host: str) -> set[str]:
    """The host names a page of a viewer serving on ``host`` may come from (lower case, no brackets)."""
    names = set(_LOCAL)
    if host in _WILDCARD:
        for name in (socket.gethostname(), socket.getfqdn()):
            if name:
                names.add(name.lower())
    else:
        names.add(host.strip("[]").lower())
    return names


def origin_allowed(origin: str | None, hosts: set[str], port: int) -> bool:
    """Whether a handshake with ``Origin: origin`` comes from the viewer's own page (``None``: no browser)."""
    if origin is None:
        return True
    try:
        parts = urlsplit(origin.strip())
        origin_port = parts.port or {"http": 80, "https": 443}.get(parts.scheme)
    except ValueError:  # a malformed port
        return False
    return (parts.scheme in ("http", "https") and (parts.hostname or "").lower() in hosts
            and origin_port == port)


def check_origin(connection: Any, request: Any, hosts: set[str]) -> Any:
    """A websockets ``process_request`` step: a 403 response for a foreign websocket handshake, else ``None``."""
    if request.headers.get("Upgrade", "").lower() != "websocket":
        return None
    port = connection.local_address[1]
    origin = request.headers.get("Origin")
    if origin_allowed(origin, hosts, port):
        return None
    return connection.respond(http.HTTPStatus.FORBIDDEN, f"origin {origin[:100]!r} may not connect to this viewer\n")


@contextlib.contextmanager
def origin_checked(host: str) -> Iterator[None]:
    """Construct a :class:`viser.ViserServer` inside this block: its websocket then refuses foreign origins.

    ``websockets.asyncio.server.serve`` is wrapped for the block only (one block at a time); viser's
    server thread calls it, and has bound its port, before the constructor returns."""
    import websockets.asyncio.server as ws_server

    hosts = allowed_hosts(host)
    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
            def guarded(connection: Any, request: Any) -> Any:
                refused = check_origin(connection, request, hosts)
                if refused is not None or process_request is None:
                    return refused
                return process_request(connection, request)

            return original(*args, process_request=guarded, **kwargs)

        ws_server.serve = serve  # type: ignore[assignment, misc]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]
