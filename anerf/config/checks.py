"""Checks of config values, shared by the schemas and the generators' own config sections.

Each raises ``ValueError`` naming the setting (``GanConfig.patch_size: ...``) and the value it got.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["DENSITY_ACTIVATIONS", "check_budget", "check_int", "check_betas", "check_nonnegative", "check_positive",
           "check_choice", "check_band", "check_auto_bool", "check_power_of_two", "check_fraction"]

DENSITY_ACTIVATIONS = ("softplus", "trunc_exp")


def check_budget(where: str, iters: int | None, minutes: float | None, min_iters: int = 0) -> None:
    """An iteration bound (``>= min_iters``; 0: a run that only writes its initial state), a time budget, or both."""
    if iters is None and minutes is None:
        raise ValueError(f"{where}.iters: None (no iteration bound) needs a time budget ({where}.minutes); "
                         "with neither the run would never end")
    if iters is not None:
        check_int(f"{where}.iters", iters, minimum=min_iters)
    if minutes is not None and not minutes > 0:
        raise ValueError(f"{where}.minutes: must be > 0, got {minutes}")


def check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def check_betas(name: str, value: Any) -> None:
    if len(value) != 2 or not all(0.0 <= b < 1.0 for b in value):
        raise ValueError(f"{name}: need two numbers in [0, 1), got {value}")


def check_nonnegative(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        raise ValueError(f"{name}: must be a number >= 0, got {value!r}")


def check_positive(name: str, value: Any, finite: bool = False) -> None:
    if (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0
            or (finite and not math.isfinite(value))):
        raise ValueError(f"{name}: must be a {'finite ' if finite else ''}number > 0, got {value!r}")


def check_fraction(name: str, value: Any) -> None:
    """``None`` or a number in ``[0, 1]``."""
    if value is not None and not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: must lie in [0, 1], got {value}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name}: must be one of {', '.join(map(repr, choices))}, got {value!r}")


def check_band(name: str, value: Any) -> None:
    if value != "auto":
        check_int(name, value, minimum=0)


def check_auto_bool(name: str, value: Any) -> None:
    if value != "auto" and not isinstance(value, bool):
        raise ValueError(f"{name}: must be true, false or 'auto', got {value!r}")


def check_power_of_two(name: str, value: Any, minimum: int) -> None:
    check_int(name, value, minimum=minimum)
    if value & (value - 1):
        raise ValueError(f"{name}: must be a power of two >= {minimum}, got {value}")
