"""Atomic checkpoints: ``latest.pt`` after every save, ``best.pt`` when the metric improves.

A checkpoint holds only what ``torch.load(..., weights_only=True)`` accepts (tensors, numbers,
strings, lists / tuples / dicts of them): state dicts, optimiser states, RNG states as tensors.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from anerf.io import atomic_write_bytes

__all__ = ["save_checkpoint", "load_checkpoint", "latest_checkpoint"]


def save_checkpoint(folder: str | Path, state: dict[str, Any], best: bool = False) -> Path:
    """Write ``state`` to ``folder/latest.pt`` (and ``best.pt``) atomically; a kill never leaves half a file."""
    buf = io.BytesIO()
    torch.save(state, buf)
    data = buf.getvalue()
    folder = Path(folder)
    path = atomic_write_bytes(folder / "latest.pt", data)
    if best:
        atomic_write_bytes(folder / "best.pt", data)
    return path


def latest_checkpoint(folder: str | Path) -> Path | None:
    path = Path(folder) / "latest.pt"
    return path if path.is_file() else None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint onto the CPU (tensors are moved by the caller).

    ``weights_only=True``: checkpoints hold plain tensors, numbers, strings and containers only,
    so opening one (a shared run, a download) runs no pickle code.
    """
    path = Path(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - name the file
        raise RuntimeError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc})") from exc
