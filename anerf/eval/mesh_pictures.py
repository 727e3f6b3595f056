"""Pictures of extracted meshes: each mesh shaded (world-fixed lights, its vertex colours, smooth
normals) from a few views around its box, rendered with pyrender (:mod:`anerf.data.render`)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

__all__ = ["mesh_views", "DEFAULT_VIEWS"]

#: (azimuth, elevation) in degrees: a front three-quarter view and the other side from higher up
DEFAULT_VIEWS: tuple[tuple[float, float], ...] = ((30.0, 20.0), (210.0, 45.0))


def mesh_views(mesh, box_min, box_max, size: int = 128, views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
               up: Sequence[float] = (0.0, 0.0, 1.0), fov_deg: float = 40.0) -> np.ndarray:
    """``(V, size, size, 3)`` float32 renders in ``[0, 1]`` of ``mesh`` (white background) from cameras
    looking at the centre of the box ``[box_min, box_max]`` from ``views`` (degrees, about ``up``),
    far enough that the whole box is in the frame. A mesh with no faces gives white images."""
    from anerf.data.render import MeshRenderer
    from anerf.geometry import Cameras, Intrinsics, look_at, spherical_to_cartesian

    lo = torch.as_tensor(np.asarray(box_min, dtype=np.float32))
    hi = torch.as_tensor(np.asarray(box_max, dtype=np.float32))
    centre, radius = (lo + hi) / 2, float((hi - lo).norm() / 2)
    if mesh is None or len(mesh.faces) == 0:
        return np.ones((len(views), size, size, 3), dtype=np.float32)
    distance = 1.05 * radius / math.sin(math.radians(fov_deg) / 2)
    az = torch.tensor([math.radians(a) for a, _ in views])
    el = torch.tensor([math.radians(e) for _, e in views])
    eyes = spherical_to_cartesian(az, el, distance).float() + centre
    c2w = look_at(eyes, centre.expand_as(eyes), up=torch.tensor(up, dtype=torch.float32))
    cams = Cameras(Intrinsics.from_fov(math.radians(fov_deg), size, size, batch=len(views)), c2w)
    with MeshRenderer(size, size, background="white", smooth=True) as renderer:
        renderer.set_mesh(mesh)
        rgba = renderer.render(cams).rgba
    return rgba[..., :3].numpy().astype(np.float32)
