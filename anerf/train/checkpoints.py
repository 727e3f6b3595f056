"""Atomic checkpoints: ``latest.pt`` after every save, ``best.pt`` when the metric improves.

A checkpoint holds only what ``torch.load(..., weights_only=True)`` accepts (tensors, numbers,
strings, lists / tuples / dicts of them): state dicts, optimiser states, RNG states as tensors.

A checkpoint that cannot be read (empty, truncated, not a checkpoint: a disk that filled up, a copy cut
short) is named with what is wrong with it (:class:`UnreadableCheckpoint`); :func:`load_intact_checkpoint`
falls back to the next checkpoint of the folder with a warning naming the bad file.
"""

from __future__ import annotations

import io
import json
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from anerf.io import atomic_write_bytes

__all__ = ["save_checkpoint", "load_checkpoint", "latest_checkpoint", "load_intact_checkpoint",
           "UnreadableCheckpoint", "CheckpointFallback", "check_derived_matches"]


class UnreadableCheckpoint(ValueError):
    """A checkpoint file that does not load (the message names the file and why)."""


class CheckpointFallback(UserWarning):
    """An unreadable checkpoint was passed over for the next one of its folder."""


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


def _why_unreadable(path: Path, exc: BaseException) -> str:
    """What is wrong with a checkpoint torch did not load, in our words (torch's advice to load it with
    ``weights_only=False``, which would run whatever code the file holds, is not passed on)."""
    try:
        size = path.stat().st_size
    except OSError as err:
        return f"cannot be read ({err.strerror or err})"
    if size == 0:
        return "the file is empty (0 bytes)"
    if not zipfile.is_zipfile(path):
        return f"truncated or not a torch checkpoint ({size} bytes, no complete zip archive)"
    if "weights_only" in str(exc) or "Weights only" in str(exc):
        return "it holds objects other than tensors, numbers and strings (not loaded: that could run code)"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"corrupted ({type(exc).__name__}{': ' + first[:200] if first else ''})"


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint onto the CPU (tensors are moved by the caller).

    ``weights_only=True``: checkpoints hold plain tensors, numbers, strings and containers only,
    so opening one (a shared run, a download) runs no pickle code.

    Raises:
        UnreadableCheckpoint: naming the file and what is wrong with it.
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - name the file
        raise UnreadableCheckpoint(f"{path}: unreadable checkpoint: {_why_unreadable(path, exc)}") from None
    if not isinstance(state, dict) or "step" not in state:
        raise UnreadableCheckpoint(f"{path}: not a checkpoint of anerf (no 'step' entry)")
    return state


def load_intact_checkpoint(folder: str | Path, names: tuple[str, ...] = ("latest", "best")
                           ) -> tuple[Path, dict[str, Any]] | None:
    """The first of ``folder/<name>.pt`` (in the order of ``names``) that loads, and its state; ``None``
    when none of them exists. Each unreadable one on the way is named in a :class:`CheckpointFallback`
    warning.

    Raises:
        UnreadableCheckpoint: checkpoints exist but none of them loads (each named).
    """
    bad: list[str] = []
    for name in names:
        path = Path(folder) / f"{name}.pt"
        if not path.is_file():
            continue
        try:
            state = load_checkpoint(path)
        except UnreadableCheckpoint as exc:
            bad.append(str(exc))
            continue
        if bad:
            warnings.warn(f"{'; '.join(bad)}; using {path} (step {state['step']}) instead", CheckpointFallback,
                          stacklevel=2)
        return path, state
    if bad:
        raise UnreadableCheckpoint("; ".join(bad) + "; no intact checkpoint is left in " + str(folder))
    return None


def check_derived_matches(config_path: Path, derived: Any, state: dict[str, Any]) -> None:
    """Refuse a ``config.json`` whose ``derived`` values differ from those the checkpoint was trained with
    (a hand edit would build another model than the weights'; checkpoints without them pass).

    Raises:
        ValueError: naming the file and the keys that differ.
    """
    saved = state.get("derived")
    if not isinstance(saved, dict) or not isinstance(derived, dict):
        return
    a, b = json.loads(json.dumps(derived)), json.loads(json.dumps(saved))  # as config.json holds them
    diff = sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>"))
    if diff:
        raise ValueError(f"{config_path}: its derived values differ from those of the checkpoint (derived."
                         + ", derived.".join(diff) + "); the weights were trained with the checkpoint's: restore "
                         "them in config.json")
