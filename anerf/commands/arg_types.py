"""``argparse`` types for the numbers of the command line: nonsense is refused at parse time.

``type=positive_int`` and friends make argparse exit with status 2 and a message naming the flag
(``argument --iters: must be an integer >= 1, got 0``) instead of letting ``--iters 0`` or
``--minutes nan`` reach the trainers (NaN losses, empty pictures, tracebacks).
"""

from __future__ import annotations

import argparse
import math
from typing import Callable

__all__ = ["int_at_least", "positive_int", "nonnegative_int", "positive_float", "nonnegative_float",
           "float_in", "finite_float", "device_arg", "port_number"]


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") \
            from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An integer ``>= minimum``."""
    def parse(text: str) -> int:
        value = _number(text, int)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def finite_float(text: str) -> float:
    """Any finite number (no NaN, no infinity)."""
    return _number(text, float)


def positive_float(text: str) -> float:
    """A finite number ``> 0``."""
    value = _number(text, float)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number ``>= 0``."""
    value = _number(text, float)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def float_in(low: float, high: float, *, low_open: bool = True, high_open: bool = True) -> Callable[[str], float]:
    """A finite number between ``low`` and ``high`` (open ends by default)."""
    def parse(text: str) -> float:
        value = _number(text, float)
        ok = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
        if not ok:
            lo, hi = "(" if low_open else "[", ")" if high_open else "]"
            raise argparse.ArgumentTypeError(f"must be in {lo}{low:g}, {high:g}{hi}, got {text}")
        return value

    parse.__name__ = f"number in ({low:g}, {high:g})"
    return parse


def port_number(text: str) -> int:
    """A TCP port, ``0..65535`` (``0``: any free port)."""
    value = _number(text, int)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number in 0..65535 (0: any free port), got {text}")
    return value


def device_arg(text: str) -> str:
    """A torch device name; ``auto`` is ``cuda`` when CUDA is present, else ``cpu``."""
    name = text.strip().lower()
    if name == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return name
    import torch

    try:
        torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected cpu, cuda, cuda:N, auto or another torch device, got {text!r}") \
            from None
    return name
