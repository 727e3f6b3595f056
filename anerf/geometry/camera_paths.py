"""Deterministic camera paths: orbits and spirals about a target, and NeRF's LLFF spiral render path
(with the average pose and the optical axes' focus point it is built on).

Conventions (z up, azimuth / elevation in radians, OpenCV camera-to-world poses):
:mod:`anerf.geometry.poses`.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from anerf.geometry.pose_options import (
    ANGLE_SLACK,
    HALF_PI,
    TWO_PI,
    Vec3,
    check_count,
    check_elevation_range,
    check_radius,
    resolve_placement,
)
from anerf.geometry.spherical import poses_looking_at, spherical_to_cartesian

__all__ = [
    "average_pose",
    "llff_spiral_path",
    "optical_axes_focus",
    "orbit_poses",
    "spiral_poses",
]


def _path_fraction(n: int, endpoint: bool, dtype, device) -> torch.Tensor:
    """``(n,)`` fractions ``i / n`` (a closed loop, the first frame not repeated) or ``i / (n - 1)``."""
    denom = max(n - 1, 1) if endpoint else max(n, 1)
    return torch.arange(n, dtype=torch.float64, device=device).div(denom).to(dtype)


def orbit_poses(n: int, radius: float = 4.0, elevation: float = math.radians(30.0), azimuth_start: float = 0.0,
                target: Vec3 = (0.0, 0.0, 0.0), up: Vec3 = (0.0, 0.0, 1.0), endpoint: bool = False, *,
                dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> torch.Tensor:
    """A circle of cameras at fixed elevation and radius about ``target``, azimuth increasing.

    Frame ``i`` has azimuth ``azimuth_start + 2 pi i / n`` (``endpoint=False``: loops without
    repeating the first frame) or ``2 pi i / (n - 1)`` (``endpoint=True``: last frame = first).

    Returns:
        ``(n, 4, 4)`` OpenCV camera-to-world poses looking at ``target``.
    """
    n = check_count(n)
    r, _ = check_radius(radius)
    if not abs(elevation) <= HALF_PI + ANGLE_SLACK:
        raise ValueError(f"option 'elevation' must lie in [-pi/2, pi/2], got {elevation!r}")
    dtype, device = resolve_placement(None, dtype, device)
    t = _path_fraction(n, endpoint, torch.float64, device)
    az = azimuth_start + TWO_PI * t
    el = torch.full_like(az, max(-HALF_PI, min(HALF_PI, float(elevation))))
    pos = spherical_to_cartesian(az, el, r).to(dtype) + torch.as_tensor(target, dtype=dtype, device=device)
    return poses_looking_at(pos, target, up)


def spiral_poses(n: int, radius: float = 4.0, elevation_range: Sequence[float] = (math.radians(10.0),
                 math.radians(50.0)), turns: float = 2.0, mode: str = "oscillate", azimuth_start: float = 0.0,
                 target: Vec3 = (0.0, 0.0, 0.0), up: Vec3 = (0.0, 0.0, 1.0), endpoint: bool = False, *,
                 dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> torch.Tensor:
    """Cameras sweeping ``turns`` full turns of azimuth while the elevation moves in a range.

    With ``t = i / n`` (or ``i / (n - 1)`` with ``endpoint=True``) the azimuth is
    ``azimuth_start + 2 pi turns t`` and the elevation

    * ``mode="oscillate"``: ``mid + half * sin(2 pi t)`` -- one full up-and-down cycle over
      the path, so a whole number of turns loops seamlessly;
    * ``mode="ramp"``: ``e0 + (e1 - e0) t`` -- a helix from ``e0`` towards ``e1``.

    Returns:
        ``(n, 4, 4)`` OpenCV camera-to-world poses looking at ``target``.
    """
    n = check_count(n)
    r, _ = check_radius(radius)
    e0, e1 = check_elevation_range(elevation_range)
    if mode not in ("oscillate", "ramp"):
        raise ValueError(f"option 'mode' must be 'oscillate' or 'ramp', got {mode!r}")
    if not math.isfinite(turns):
        raise ValueError(f"option 'turns' must be finite, got {turns!r}")
    dtype, device = resolve_placement(None, dtype, device)
    t = _path_fraction(n, endpoint, torch.float64, device)
    az = azimuth_start + TWO_PI * turns * t
    if mode == "oscillate":
        el = 0.5 * (e0 + e1) + 0.5 * (e1 - e0) * torch.sin(TWO_PI * t)
    else:
        el = e0 + (e1 - e0) * t
    pos = spherical_to_cartesian(az, el, r).to(dtype) + torch.as_tensor(target, dtype=dtype, device=device)
    return poses_looking_at(pos, target, up)


def _normalize(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


def average_pose(c2w: torch.Tensor) -> torch.Tensor:
    """The NeRF/LLFF "average pose" of OpenCV camera-to-world poses.

    Centre: the mean camera centre; forward (z): the normalised sum of the cameras' z axes;
    x: ``normalize(sum(y) x z)``; y: ``z x x`` -- the OpenCV-axes form of LLFF's ``poses_avg``
    (which works in OpenGL axes with the summed up vector ``-sum(y)``).

    Args:
        c2w: ``(N, 4, 4)`` or ``(N, 3, 4)``.

    Returns:
        ``(4, 4)``.
    """
    centre = c2w[:, :3, 3].mean(0)
    forward = _normalize(c2w[:, :3, 2].sum(0))
    down_sum = c2w[:, :3, 1].sum(0)
    right = _normalize(torch.linalg.cross(down_sum, forward, dim=-1))
    down = torch.linalg.cross(forward, right, dim=-1)
    out = torch.eye(4, dtype=c2w.dtype, device=c2w.device)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = right, down, forward, centre
    return out


def optical_axes_focus(c2w: torch.Tensor) -> torch.Tensor:
    """The point closest (least squares) to all cameras' optical axes, ``(3,)``.

    Solves ``sum_i (I - d_i d_i^T) (p - o_i) = 0`` for centres ``o_i`` and unit viewing
    directions ``d_i``: the scene centre a ring of cameras looks at. When the axes are all
    parallel (a forward-facing rig with no convergence) the system is singular and the mean
    camera centre is returned.

    Args:
        c2w: ``(N, 4, 4)`` camera-to-world poses (OpenCV axes).
    """
    d = _normalize(c2w[:, :3, 2])
    o = c2w[:, :3, 3]
    proj = torch.eye(3, dtype=c2w.dtype, device=c2w.device) - d[:, :, None] * d[:, None, :]
    a = proj.sum(0)
    b = (proj @ o[..., None]).sum(0)[:, 0]
    if torch.linalg.matrix_rank(a) < 3:
        return o.mean(0)
    return torch.linalg.solve(a, b)


def llff_spiral_path(c2w: torch.Tensor, bounds: torch.Tensor, n_frames: int | None = None,
                     n_rots: float | None = None, zrate: float = 0.5, path_zflat: bool = False) -> torch.Tensor:
    """NeRF's LLFF spiral render path (``render_path_spiral``), re-derived in OpenCV camera axes.

    The original works in OpenGL axes (camera looks along -z, y up). With the average pose
    ``A`` (:func:`average_pose`) and ``t_k = 2 pi n_rots k / n_frames``:

    * focus depth ``f = 1 / ((1 - 0.75) / close + 0.75 / inf)``, ``close = 0.9 min(bounds)``,
      ``inf = 5 max(bounds)``;
    * radii ``r`` = 90th percentile (linear interpolation, as ``np.percentile``) of the
      absolute camera centres expressed in ``A``'s frame (NeRF uses the world centres of
      recentred poses, where ``A`` is the identity -- the same values; ours is also
      invariant to a rigid change of world frame);
    * frame centre ``c_k = A @ [cos(t) r_x, +sin(t) r_y, +sin(t zrate) r_z, 1]`` (OpenGL:
      ``-sin``, ``-sin``; both y and z flip between the conventions), looking at the focus
      point ``A @ [0, 0, +f, 1]`` (OpenGL ``-f``), with up vector ``-normalize(sum of the
      cameras' y axes)`` -- the OpenGL ``up`` exactly, so the roll matches too.

    ``path_zflat=True`` (NeRF's flat variant for forward-facing scenes) moves ``A`` forward
    by ``0.1 close``, sets ``r_z = 0`` and, unless given, uses one rotation and 60 frames.

    Args:
        c2w: ``(N, 4, 4)`` or ``(N, 3, 4)`` OpenCV camera-to-world poses (recentred or not).
        bounds: ``(N, 2)`` per-image near / far depths.
        n_frames: path length (default 120, or 60 with ``path_zflat``).
        n_rots: turns around the spiral (default 2, or 1 with ``path_zflat``).
        zrate: frequency of the z oscillation relative to the turns.

    Returns:
        ``(n_frames, 4, 4)`` OpenCV camera-to-world poses.
    """
    if c2w.ndim != 3 or c2w.shape[-2:] not in ((4, 4), (3, 4)) or c2w.shape[0] < 1:
        raise ValueError(f"llff_spiral_path: expected c2w of shape (N, 4, 4), got {tuple(c2w.shape)}")
    bounds = torch.as_tensor(bounds, dtype=c2w.dtype, device=c2w.device)
    if bounds.numel() == 0 or bounds.min() <= 0:
        raise ValueError("llff_spiral_path: option 'bounds' must be non-empty and positive")
    if n_frames is None:
        n_frames = 60 if path_zflat else 120
    if n_rots is None:
        n_rots = 1.0 if path_zflat else 2.0
    n_frames = check_count(n_frames)

    avg = average_pose(c2w)
    close_depth, inf_depth = 0.9 * bounds.min(), 5.0 * bounds.max()
    dt = 0.75
    focal = 1.0 / ((1.0 - dt) / close_depth + dt / inf_depth)

    # Camera centres in the average camera's frame.
    rel = (c2w[:, :3, 3] - avg[:3, 3]) @ avg[:3, :3]
    rads = torch.quantile(rel.abs(), 0.9, dim=0)
    if path_zflat:
        avg = avg.clone()
        avg[:3, 3] = avg[:3, 3] + 0.1 * close_depth * avg[:3, 2]  # OpenGL: -0.1 close along its +z (back)
        rads = rads * torch.tensor([1.0, 1.0, 0.0], dtype=rads.dtype, device=rads.device)

    up = -_normalize(c2w[:, :3, 1].sum(0))
    theta = TWO_PI * n_rots * torch.arange(n_frames, dtype=c2w.dtype, device=c2w.device) / max(n_frames, 1)
    local = torch.stack([torch.cos(theta) * rads[0], torch.sin(theta) * rads[1],
                         torch.sin(theta * zrate) * rads[2]], -1)
    centres = local @ avg[:3, :3].T + avg[:3, 3]
    focus = avg[:3, 3] + focal * avg[:3, 2]
    return poses_looking_at(centres, focus, up)
