"""Spherical coordinates of cameras about a target: angles -> positions -> poses looking at it, and back.

Conventions (z up, azimuth from +x towards +y, elevation above the xy-plane, radians, OpenCV
camera axes): :mod:`anerf.geometry.poses`.
"""

from __future__ import annotations

import torch

from anerf.geometry.look_at import look_at
from anerf.geometry.pose_options import Vec3

__all__ = ["pose_angles", "poses_looking_at", "spherical_to_cartesian"]


def spherical_to_cartesian(azimuth: torch.Tensor, elevation: torch.Tensor,
                           radius: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Points ``radius * (cos el cos az, cos el sin az, sin el)`` (z up).

    Args:
        azimuth, elevation: ``(...)`` radians (azimuth from +x towards +y, elevation above
            the xy-plane).
        radius: ``(...)`` or a float.

    Returns:
        ``(..., 3)``.
    """
    cos_el = torch.cos(elevation)
    xyz = torch.stack([cos_el * torch.cos(azimuth), cos_el * torch.sin(azimuth), torch.sin(elevation)], -1)
    return xyz * torch.as_tensor(radius, dtype=xyz.dtype, device=xyz.device).unsqueeze(-1)


def poses_looking_at(positions: torch.Tensor, target: Vec3 = (0.0, 0.0, 0.0),
                     up: Vec3 = (0.0, 0.0, 1.0)) -> torch.Tensor:
    """Camera-to-world OpenCV poses of cameras at ``positions`` looking at ``target``.

    Args:
        positions: ``(N, 3)`` camera centres (world).
        target: ``(3,)`` or ``(N, 3)`` points looked at.
        up: ``(3,)`` or ``(N, 3)`` world up, sets the roll; pole-safe (see :func:`look_at`).

    Returns:
        ``(N, 4, 4)``.
    """
    return look_at(positions, target=target, up=up, convention="opencv")


def pose_angles(c2w: torch.Tensor, target: Vec3 = (0.0, 0.0, 0.0)
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Azimuth, elevation and radius of camera centres relative to ``target`` (z up).

    ``azimuth = atan2(y, x)`` in ``(-pi, pi]``, ``elevation = atan2(z, hypot(x, y))`` in
    ``[-pi/2, pi/2]`` (positive above the target), ``radius = |centre - target|``.

    Args:
        c2w: ``(..., 4, 4)`` (or ``(..., 3, 4)``) camera-to-world poses.
        target: ``(3,)`` or ``(..., 3)``.

    Returns:
        ``(azimuth (...), elevation (...), radius (...))``.
    """
    centre = c2w[..., :3, 3]
    rel = centre - torch.as_tensor(target, dtype=centre.dtype, device=centre.device)
    x, y, z = rel.unbind(-1)
    return torch.atan2(y, x), torch.atan2(z, torch.hypot(x, y)), rel.norm(dim=-1)
