"""The viewer's websocket accepts its own page only: real handshakes against a started server, with the
``Origin`` a browser would send from the viewer's page, from another site, and from a DNS-rebinding host."""

from __future__ import annotations

import pytest

pytest.importorskip("viser", reason="anerf view needs viser (pip install 'anerf[viewer]')")

import viser  # noqa: E402
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from anerf.viewer.app import Viewer  # noqa: E402
from anerf.viewer.origins import origin_allowed  # noqa: E402
from anerf.viewer.sources import open_source  # noqa: E402


@pytest.fixture(scope="module")
def viewer(tiny_scene):
    v = Viewer(open_source(tiny_scene), port=0)
    yield v
    v.stop()


def _handshake(port: int, origin: str | None) -> int:
    """The HTTP status of a websocket handshake with ``Origin: origin`` (101: connected)."""
    headers = {} if origin is None else {"Origin": origin}
    try:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                     additional_headers=headers, open_timeout=10) as ws:
            ws.recv(timeout=10)  # the server talks: the scene arrives
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code


def test_a_foreign_origin_is_refused(viewer):
    for origin in ("http://evil.example", f"http://evil.example:{viewer.port}", "null",
                   f"http://127.0.0.1:{viewer.port + 1}", f"file://localhost:{viewer.port}"):
        assert _handshake(viewer.port, origin) == 403, origin


def test_the_viewers_own_page_connects(viewer):
    for origin in (f"http://localhost:{viewer.port}", f"http://127.0.0.1:{viewer.port}",
                   f"http://[::1]:{viewer.port}", viewer.url, None):  # None: a script, not a browser
        assert _handshake(viewer.port, origin) == 101, origin


def test_the_page_itself_is_still_served(viewer):
    import urllib.request

    with urllib.request.urlopen(viewer.url, timeout=10) as res:
        assert res.status == 200 and b"<html" in res.read().lower()


def test_origin_rules():
    hosts = {"localhost", "127.0.0.1", "::1", "myhost"}
    assert origin_allowed("http://myhost:8080", hosts, 8080)
    assert origin_allowed("https://LOCALHOST:8080", hosts, 8080)
    assert not origin_allowed("http://myhost:8081", hosts, 8080)
    assert not origin_allowed("http://myhost.evil.example:8080", hosts, 8080)
    assert not origin_allowed("http://localhost:notaport", hosts, 8080)
    assert not origin_allowed("ftp://localhost:8080", hosts, 8080)
