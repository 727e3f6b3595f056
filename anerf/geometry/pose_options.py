"""The options of the pose samplers and camera paths, checked: angle ranges, radii, counts, placement.

Shared by :mod:`anerf.geometry.poses` (the samplers) and :mod:`anerf.geometry.camera_paths` (orbits,
spirals). Angles are in radians (conventions: :mod:`anerf.geometry.poses`); every check raises a
``ValueError`` naming the option (and, given ``where``, the sampler).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

__all__ = [
    "ANGLE_SLACK",
    "HALF_PI",
    "TWO_PI",
    "Radius",
    "Vec3",
    "check_azimuth_range",
    "check_count",
    "check_elevation_range",
    "check_radius",
    "check_range",
    "resolve_placement",
]

Radius = float | Sequence[float]
Vec3 = torch.Tensor | Sequence[float]

HALF_PI = math.pi / 2.0
TWO_PI = 2.0 * math.pi
# Slack for user-given angle ranges typed as rounded numbers (e.g. 1.5708 for pi/2).
ANGLE_SLACK = 1e-6


def check_range(name: str, value: Sequence[float], lo: float | None = None, hi: float | None = None,
                where: str = "") -> tuple[float, float]:
    """Validate a ``(low, high)`` option; ``low == high`` is allowed (a fixed value)."""
    prefix = f"{where}: " if where else ""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{prefix}option {name!r} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{prefix}option {name!r} must be finite, got {value!r}")
    if a > b:
        raise ValueError(f"{prefix}option {name!r} is an empty range: low {a} > high {b}")
    if lo is not None and a < lo - ANGLE_SLACK:
        raise ValueError(f"{prefix}option {name!r} must lie in [{lo:.6g}, {hi:.6g}], got {value!r}")
    if hi is not None and b > hi + ANGLE_SLACK:
        raise ValueError(f"{prefix}option {name!r} must lie in [{lo:.6g}, {hi:.6g}], got {value!r}")
    if lo is not None:
        a = max(a, lo)
    if hi is not None:
        b = min(b, hi)
    return a, b


def check_radius(radius: Radius, where: str = "") -> tuple[float, float]:
    """``(r_min, r_max)`` from a float or a pair; both must be positive."""
    prefix = f"{where}: " if where else ""
    if isinstance(radius, (int, float)) or (isinstance(radius, torch.Tensor) and radius.numel() == 1):
        r = float(radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"{prefix}option 'radius' must be positive and finite, got {radius!r}")
        return r, r
    r0, r1 = check_range("radius", radius, where=where)
    if r0 <= 0:
        raise ValueError(f"{prefix}option 'radius' must be positive, got {radius!r}")
    return r0, r1


def check_azimuth_range(value: Sequence[float], where: str = "") -> tuple[float, float]:
    """An ``azimuth_range`` option: a range at most 2 pi wide (it may extend past [-pi, pi])."""
    a0, a1 = check_range("azimuth_range", value, where=where)
    if a1 - a0 > TWO_PI + ANGLE_SLACK:
        raise ValueError(f"{where + ': ' if where else ''}option 'azimuth_range' spans more than 2 pi "
                         f"({a1 - a0:.6g} rad), which would cover some directions twice")
    return a0, a1


def check_elevation_range(value: Sequence[float], where: str = "") -> tuple[float, float]:
    """An ``elevation_range`` option: a range within [-pi/2, pi/2] (up to :data:`ANGLE_SLACK` outside, clipped)."""
    return check_range("elevation_range", value, -HALF_PI, HALF_PI, where=where)


def check_count(n: int) -> int:
    """The number of samples or frames ``n``, a non-negative integer."""
    if int(n) != n or n < 0:
        raise ValueError(f"the number of samples n must be a non-negative integer, got {n!r}")
    return int(n)


def resolve_placement(generator: torch.Generator | None, dtype: torch.dtype | None,
                      device: torch.device | str | None) -> tuple[torch.dtype, torch.device]:
    """``(dtype, device)`` of sampled tensors: ``dtype`` or torch's default; ``device`` or the generator's, else CPU."""
    dtype = dtype if dtype is not None else torch.get_default_dtype()
    if device is None:
        device = generator.device if generator is not None else torch.device("cpu")
    return dtype, torch.device(device)
