"""Rendered views of a mesh with exact cameras, depth and masks, for testing multiview checks.

:func:`consistency_views` renders ``n`` views from a registered pose sampler (plus, on request,
views at and near the poles) with :class:`~anerf.data.render.MeshRenderer`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.poses import make_pose_sampler
from anerf.geometry.spherical import poses_looking_at, spherical_to_cartesian

__all__ = ["ConsistencyViews", "consistency_views"]


@dataclass
class ConsistencyViews:
    """Rendered views of a mesh.

    Attributes:
        cameras: ``V`` cameras.
        depth: ``(V, H, W)`` float32 z-depth, 0 = background.
        mask: ``(V, H, W)`` bool.
        rgb: ``(V, H, W, 3)`` float32 in ``[0, 1]``.
        elevation_deg: ``(V,)`` camera elevation above the target (degrees).
    """

    cameras: Cameras
    depth: torch.Tensor
    mask: torch.Tensor
    rgb: torch.Tensor
    elevation_deg: torch.Tensor

    def __len__(self) -> int:
        return len(self.cameras)


def _pole_positions(sampler_name: str, radius: float, gen: torch.Generator,
                    near_pole_deg: float) -> torch.Tensor:
    """Cameras at the pole(s) exactly (look_at's fallback up), ``near_pole_deg`` off them and 30 degrees off."""
    signs = (1.0, -1.0) if sampler_name == "sphere" else (1.0,)
    pos = []
    for s in signs:
        pos.append(torch.tensor([0.0, 0.0, s * radius], dtype=torch.float64))
        for off in (near_pole_deg, 30.0):
            az = torch.rand((), generator=gen, dtype=torch.float64) * 2 * math.pi
            el = torch.tensor(s * math.radians(90.0 - off), dtype=torch.float64)
            pos.append(spherical_to_cartesian(az, el, radius))
    return torch.stack(pos)


def consistency_views(
    mesh,
    sampler_name: str = "sphere",
    n: int = 4,
    resolution: int = 64,
    radius: float = 3.0,
    seed: int = 0,
    *,
    pole_views: bool = False,
    near_pole_deg: float = 1.5,
    fov_deg: float = 40.0,
    depth_mode: str = "raster_centred",
    lighting: str = "fixed",
    renderer=None,
) -> ConsistencyViews:
    """Render ``n`` views of ``mesh`` (plus pole views) from a registered pose sampler.

    Args:
        mesh: a ``trimesh.Trimesh`` / ``Scene`` (ignored when ``renderer`` already holds one
            and ``mesh`` is ``None``).
        sampler_name: :func:`~anerf.geometry.poses.make_pose_sampler` name (``"sphere"``,
            ``"hemisphere"``, ...), about the origin at ``radius``.
        n: number of sampled views.
        resolution: square image size.
        radius: camera distance from the origin.
        seed: seeds the sampler's ``torch.Generator``.
        pole_views: append cameras exactly at the pole(s) (``look_at``'s fallback up vector),
            ``near_pole_deg`` from them, and 30 degrees from them (the upper pole only for
            samplers other than ``"sphere"``).
        fov_deg: horizontal field of view.
        depth_mode: the renderer's depth mode (``"raster_centred"`` or ``"raycast"`` are exact
            at pixel centres).
        lighting: renderer lighting (``"fixed"``: world-fixed lights).
        renderer: an existing :class:`~anerf.data.render.MeshRenderer` of this size to reuse
            (its ``depth_mode`` and lighting are kept).

    Returns:
        :class:`ConsistencyViews` of ``n`` (+ pole) views.
    """
    from anerf.data.render import MeshRenderer

    gen = torch.Generator().manual_seed(int(seed))
    c2w = make_pose_sampler(sampler_name, radius=radius).sample(n, gen, dtype=torch.float64)
    if pole_views:
        c2w = torch.cat([c2w, poses_looking_at(_pole_positions(sampler_name, radius, gen, near_pole_deg))])
    cams = Cameras(Intrinsics.from_fov(math.radians(fov_deg), resolution, resolution, dtype=torch.float64), c2w)
    own = renderer is None
    r = MeshRenderer(resolution, resolution, depth_mode=depth_mode, lighting=lighting) if own else renderer
    try:
        if mesh is not None:
            r.set_mesh(mesh)
        out = r.render(cams)
    finally:
        if own:
            r.close()
    centres = c2w[:, :3, 3]
    elev = torch.rad2deg(torch.atan2(centres[:, 2], centres[:, :2].norm(dim=-1)))
    rgb = out.rgb.float() / 255.0 if out.rgba.dtype == torch.uint8 else out.rgb
    return ConsistencyViews(cameras=cams, depth=out.depth, mask=out.mask, rgb=rgb, elevation_deg=elev)
