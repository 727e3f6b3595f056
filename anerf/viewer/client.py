"""A headless client that talks to an ``anerf view`` server as viser's browser page does: for tests,
benchmarks and scripted checks (needs viser's own dependencies: websockets, msgspec, zstandard).

The page connects to ``ws://HOST:PORT`` with the subprotocol ``viser-v<version>`` (the server refuses
other versions), receives binary frames -- ``[8 bytes msgpack length][8 bytes compressed length][zstd
msgpack][padding to 8][binary buffers, each 8-aligned]`` whose msgpack is ``{"messages": [...],
"binaryBufferLengths": [...]}`` with arrays and images replaced by ``{"__binary_index": i}`` -- and sends
plain msgpack messages such as ``{"type": "ViewerCameraMessage", ...}`` after every camera drag.
Written against viser 1.1's wire format.
"""

from __future__ import annotations

import time
from typing import Any, Iterator

import msgspec
import numpy as np
import zstandard
from websockets.sync.client import connect

__all__ = ["BrowserLikeClient", "decode_frame"]


def _resolve(obj: Any, buffers: list[bytes]) -> Any:
    if isinstance(obj, dict):
        if "__binary_index" in obj:
            return buffers[obj["__binary_index"]]
        return {k: _resolve(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_resolve(v, buffers) for v in obj]
    return obj


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server frame, binary placeholders replaced by their bytes."""
    inner_len = int.from_bytes(frame[0:8], "little")
    comp_len = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + comp_len], max_output_size=inner_len)
    payload = msgspec.msgpack.decode(inner)
    offset = 16 + comp_len
    buffers = []
    for n in payload.get("binaryBufferLengths", []):
        offset += (8 - offset % 8) % 8
        buffers.append(bytes(frame[offset:offset + n]))
        offset += n
    return [_resolve(m, buffers) for m in payload["messages"]]


class BrowserLikeClient:
    """One connection to a viser server, speaking its protocol (a context manager)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        import viser

        self.ws = connect(f"ws://{host}:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                          open_timeout=10)
        self.received: list[dict[str, Any]] = []

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> "BrowserLikeClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, message_type: str, **fields: Any) -> None:
        self.ws.send(msgspec.msgpack.encode({"type": message_type, **fields}))

    def send_camera(self, c2w: np.ndarray, fov_y: float, width: int = 640, height: int = 360,
                    look_at=None, up=(0.0, 0.0, 1.0)) -> None:
        """The camera message the page sends after every drag (OpenCV camera-to-world pose)."""
        from anerf.viewer.sources import matrix_to_wxyz

        c2w = np.asarray(c2w, dtype=np.float64)
        if look_at is None:
            look_at = c2w[:3, 3] + c2w[:3, 2]
        self.send("ViewerCameraMessage", wxyz=[float(x) for x in matrix_to_wxyz(c2w[:3, :3])],
                  position=[float(x) for x in c2w[:3, 3]], fov=float(fov_y), near=0.01, far=1000.0,
                  image_height=int(height), image_width=int(width), look_at=[float(x) for x in look_at],
                  up_direction=[float(x) for x in up])

    def messages(self, seconds: float) -> Iterator[dict[str, Any]]:
        """Messages as they arrive, for at most ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, str):
                continue
            batch = decode_frame(frame)
            self.received.extend(batch)  # the whole frame, even when the caller stops at its first message
            yield from batch

    def wait_for(self, predicate, seconds: float = 10.0) -> dict[str, Any]:
        """The first message (already received or arriving within ``seconds``) for which ``predicate`` holds."""
        for m in self.received:
            if predicate(m):
                return m
        for m in self.messages(seconds):
            if predicate(m):
                return m
        types = sorted({m.get("type", "?") for m in self.received})
        raise AssertionError(f"no such message within {seconds} s; received types {types}")

    def collect(self, seconds: float) -> list[dict[str, Any]]:
        return list(self.messages(seconds))
