"""Memory estimates checked before allocating: a setting that cannot fit is refused by name.

A size read from a file or a flag (an image size, a focal length that makes the marching step tiny,
``--rays``) can ask for terabytes; torch then fails deep inside an allocation, or the machine swaps.
:func:`check_memory` compares an estimate with the memory there is and raises :class:`TooLarge`
(a ``ValueError``: the commands exit 2) naming what needs it, the estimate, and what to change.

Estimates count the largest tensors a step holds, not all of them (they err low), so a refusal
is not wrong about a run that would fit. The limit is the machine's physical memory or the
address-space cap (``ulimit -v``), or ``ANERF_MEMORY_LIMIT`` (bytes, or ``8G``, ``512M``) when set.
"""

from __future__ import annotations

import os

__all__ = ["TooLarge", "memory_limit", "check_memory", "format_bytes"]

_SUFFIXES = {"": 1, "K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}


class TooLarge(ValueError):
    """A setting whose memory estimate exceeds the memory there is."""


def memory_limit() -> int:
    """Bytes a run may use: ``ANERF_MEMORY_LIMIT`` when set, else the machine's physical memory or the
    process's address-space cap (``ulimit -v``), whichever is lower."""
    text = os.environ.get("ANERF_MEMORY_LIMIT", "").strip().upper().removesuffix("B")
    if text:
        unit = text[-1] if text[-1] in _SUFFIXES else ""
        try:
            return int(float(text[:len(text) - len(unit)]) * _SUFFIXES[unit])
        except ValueError:
            raise ValueError(f"ANERF_MEMORY_LIMIT: expected bytes or a size such as 8G, got "
                             f"{os.environ['ANERF_MEMORY_LIMIT']!r}") from None
    limit = 2 ** 62  # nothing known: no limit
    try:
        limit = int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        pass
    try:  # a cap on the address space (ulimit -v) binds before the machine's memory does
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            limit = min(limit, int(soft))
    except (ImportError, OSError, ValueError):
        pass
    return limit


def format_bytes(n: float) -> str:
    """``n`` bytes as ``"1.5 GB"`` (powers of 1024)."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_memory(what: str, nbytes: float, change: str, limit: int | None = None) -> None:
    """Raise :class:`TooLarge` when ``nbytes`` (an estimate of what ``what`` allocates) exceeds ``limit``
    (default :func:`memory_limit`).

    Args:
        what: what needs the memory, with its sizes (``"the 100 training images at 8000x8000"``).
        nbytes: the estimate, in bytes (a float: estimates of absurd settings overflow no integer).
        change: the flag or field that sets the size (``"--downscale, or 'w' / 'h' of FILE"``).
    """
    limit = memory_limit() if limit is None else limit
    if not nbytes <= limit:  # NaN: refused too
        raise TooLarge(f"{what} needs at least {format_bytes(nbytes)}, more than the {format_bytes(limit)} of "
                       f"memory here; change {change}")
