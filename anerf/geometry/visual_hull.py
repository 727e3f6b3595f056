"""Scene bounds from silhouettes: a conservative visual hull on a voxel grid, and the box of its cells.

A cell of a box belongs to the hull unless some view sees the whole cell outside its silhouette.
The test is conservative (a cell that holds any silhouette-consistent point is kept): the cell is
bounded by the sphere around its centre ``c`` (camera frame) of radius ``r`` = half its diagonal; in
a view where ``c_z > r`` a point ``c + e`` (``|e| <= r``) projects at most
``f |c_z e_xy - c_xy e_z| / (c_z (c_z + e_z)) <= f r |c| / (c_z (c_z - r))`` pixels from the centre's
projection (``f`` the larger focal length; Cauchy-Schwarz), so the cell is carved only when that disc lies
inside the image and holds no silhouette pixel. Pixels are tested by the distance from the
centre's pixel to the nearest silhouette pixel (:func:`distance_to_mask`), plus the half
diagonal of a pixel and ``slack_px`` for soft mask edges. Views that do not see the whole disc
(it crosses the image border, or the cell reaches behind the camera) do not carve it.

Layout: ``(R, R, R)`` indexed ``[i, j, k]`` along ``x, y, z`` (the occupancy grid's), cell
``(i, j, k)`` spans ``aabb_min + ((i, j, k) + [0, 1]) * (aabb_max - aabb_min) / R``.
"""

from __future__ import annotations

import math

import torch

from anerf.geometry.cameras import Cameras

__all__ = ["box_of_cells", "distance_to_mask", "pixels_seeing_cells", "visual_hull"]


def visual_hull(cameras: Cameras, masks: torch.Tensor, aabb: torch.Tensor, resolution: int,
                slack_px: float = 1.0) -> torch.Tensor:
    """Cells of ``aabb`` that every view's silhouette can explain (see the module docstring).

    Args:
        cameras: ``B`` views (the OpenCV convention :class:`Cameras` holds).
        masks: ``(B, H, W)`` bool silhouettes, ``True`` where the object covers the pixel.
        aabb: ``(2, 3)`` box ``[min, max]``.
        resolution: cells per axis ``R``.
        slack_px: pixels of tolerance beyond the cell's projected disc: 0 suffices for coverage masks
            (alpha > 0 wherever the object covers part of a pixel); masks sampled at pixel centres need ~1.

    Returns:
        ``(R, R, R)`` bool, ``True``: the cell may hold the object.
    """
    if masks.dim() != 3 or masks.shape[0] != len(cameras):
        raise ValueError(f"masks must be (B, H, W) with B = {len(cameras)} views, got {tuple(masks.shape)}")
    if tuple(masks.shape[1:]) != (cameras.height, cameras.width):
        raise ValueError(f"masks are {tuple(masks.shape[1:])} (H, W) but the cameras are "
                         f"{cameras.height} x {cameras.width}")
    if int(resolution) < 1:
        raise ValueError(f"resolution must be >= 1, got {resolution}")
    res = int(resolution)
    box = torch.as_tensor(aabb, dtype=torch.float64).reshape(2, 3)
    cell = (box[1] - box[0]) / res
    radius = float(cell.norm()) / 2  # half the cell's diagonal
    idx = torch.arange(res, dtype=torch.float64) + 0.5
    centers = box[0] + torch.stack(torch.meshgrid(idx, idx, idx, indexing="ij"), -1).reshape(-1, 3) * cell
    keep = torch.ones(centers.shape[0], dtype=torch.bool)
    h, w = cameras.height, cameras.width
    cams = cameras.to(torch.float64)
    focal = torch.maximum(cams.intrinsics.fx, cams.intrinsics.fy)
    for b in range(len(cams)):
        m = masks[b].to(torch.bool)
        if bool(m.all()):
            continue
        dist = distance_to_mask(m).to(torch.float64).cpu()
        pix, z, disc = _projected_discs(cams, b, centers, radius, focal[b])
        front = z > radius
        # pixel (i, j) is centred at (u, v) = (i, j): the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]
        inside = front & (pix[:, 0] - disc >= -0.5) & (pix[:, 0] + disc <= w - 0.5) \
            & (pix[:, 1] - disc >= -0.5) & (pix[:, 1] + disc <= h - 0.5)
        u = (pix[:, 0] + 0.5).floor().clamp(0, w - 1).long()
        v = (pix[:, 1] + 0.5).floor().clamp(0, h - 1).long()
        near_mask = dist[v, u] <= disc + math.sqrt(0.5) + slack_px
        keep &= ~inside | near_mask
    return keep.reshape(res, res, res)


def _projected_discs(cams: Cameras, b: int, centers: torch.Tensor, radius: float, focal: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """View ``b``'s pixels ``(M, 2)`` and depths ``(M,)`` of the cell centres ``(M, 3)``, and the radius ``(M,)``
    in pixels of the disc that holds the projection of each cell's bounding sphere (the module docstring's bound;
    meaningful where ``z > radius``)."""
    pix, z = cams[b:b + 1].project(centers[None])
    pix, z = pix[0], z[0]
    dist_cam = (centers - cams.centers[b]).norm(dim=-1)
    return pix, z, focal * radius * dist_cam / (z * (z - radius)).clamp_min(1e-12)


def pixels_seeing_cells(cameras: Cameras, cells: torch.Tensor, aabb: torch.Tensor) -> torch.Tensor:
    """The pixels whose ray (through the pixel centre) may pass through a ``True`` cell of ``cells``.

    The converse of :func:`visual_hull`, with the same bound: a cell lies in the sphere of radius ``r``
    (half its diagonal) around its centre ``c``, whose projection lies within ``f r |c| / (c_z (c_z - r))``
    pixels of the centre's; every pixel centre within that disc is marked. Conservative: a ray that
    meets a cell always marks its pixel; views with a cell reaching behind the camera mark every pixel.

    Args:
        cameras: ``B`` views.
        cells: ``(R, R, R)`` bool over ``aabb`` (the layout of :func:`visual_hull`).
        aabb: ``(2, 3)`` box ``[min, max]``.

    Returns:
        ``(B, H, W)`` bool, ``False`` where the ray meets no ``True`` cell.
    """
    if cells.dim() != 3 or len(set(cells.shape)) != 1:
        raise ValueError(f"cells must be (R, R, R), got {tuple(cells.shape)}")
    res = cells.shape[0]
    box = torch.as_tensor(aabb, dtype=torch.float64).reshape(2, 3)
    cell = (box[1] - box[0]) / res
    radius = float(cell.norm()) / 2
    centers = box[0] + (cells.cpu().nonzero().to(torch.float64) + 0.5) * cell  # (M, 3)
    h, w = cameras.height, cameras.width
    out = torch.zeros(len(cameras), h * w, dtype=torch.bool)
    if centers.shape[0] == 0:
        return out.reshape(-1, h, w)
    cams = cameras.to(torch.float64)
    focal = torch.maximum(cams.intrinsics.fx, cams.intrinsics.fy)
    for b in range(len(cams)):
        pix, z, disc = _projected_discs(cams, b, centers, radius, focal[b])
        if bool((z <= radius).any()):
            out[b] = True
            continue
        seen = (pix[:, 0] + disc >= 0) & (pix[:, 0] - disc <= w - 1) & (pix[:, 1] + disc >= 0) \
            & (pix[:, 1] - disc <= h - 1)
        pix, disc = pix[seen], disc[seen]
        if pix.shape[0] == 0:
            continue
        reach = int(math.ceil(float(disc.max()))) + 1
        offsets = torch.arange(-reach, reach + 1, dtype=torch.float64)
        # every pixel centre of the square around each cell's disc, kept when inside the disc
        u = pix[:, 0].round()[:, None, None] + offsets[None, None, :]
        v = pix[:, 1].round()[:, None, None] + offsets[None, :, None]
        hit = ((u - pix[:, 0, None, None]) ** 2 + (v - pix[:, 1, None, None]) ** 2 <= disc[:, None, None] ** 2) \
            & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        out[b, (v * w + u)[hit].long()] = True
    return out.reshape(-1, h, w)


def distance_to_mask(mask: torch.Tensor) -> torch.Tensor:
    """Exact Euclidean distance transform: ``mask (H, W)`` bool -> ``(H, W)`` float32 distance (pixels) from
    every pixel centre to the nearest ``True`` pixel centre (0 on the mask, inf everywhere without one).

    Separable (as Felzenszwalb and Huttenlocher): the distance to the nearest mask pixel of the same row,
    from running maxima / minima of the mask's column indices, then per column the minimum over rows of
    ``(y - y')^2 + row_distance(y', x)^2`` (an ``(H, H, W)`` reduction).
    """
    if mask.dim() != 2:
        raise ValueError(f"mask must be (H, W), got {tuple(mask.shape)}")
    h, w = mask.shape
    x = torch.arange(w, device=mask.device, dtype=torch.float32).expand(h, w)
    inf = torch.tensor(math.inf, device=mask.device)
    left = torch.where(mask, x, -inf).cummax(dim=1).values  # nearest mask column at or left of x
    right = torch.where(mask, x, inf).flip(1).cummin(dim=1).values.flip(1)  # ... at or right of x
    row = torch.minimum(x - left, right - x)  # (H, W), inf in rows without mask pixels
    y = torch.arange(h, device=mask.device, dtype=torch.float32)
    d2 = ((y[:, None, None] - y[None, :, None]) ** 2 + row[None] ** 2).amin(dim=1)  # over y' (dim 1)
    return d2.sqrt()


def box_of_cells(cells: torch.Tensor, aabb_min: torch.Tensor, aabb_max: torch.Tensor,
                 pad_cells: float = 0.0) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The box of the ``True`` cells of ``cells (R, R, R)`` over ``[aabb_min, aabb_max]``, grown by
    ``pad_cells`` cells on every side and kept inside the grid's box: ``(lo (3,), hi (3,))``, or
    ``None`` when no cell is ``True``."""
    axes = [cells.any(dim=(1, 2)), cells.any(dim=(0, 2)), cells.any(dim=(0, 1))]  # along x, y, z
    if not bool(axes[0].any()):
        return None
    res = torch.tensor(cells.shape, device=aabb_min.device)
    first = torch.stack([a.float().argmax() for a in axes]).to(aabb_min.device)
    last = res - 1 - torch.stack([a.flip(0).float().argmax() for a in axes]).to(aabb_min.device)
    cell = (aabb_max - aabb_min) / res.to(aabb_min.dtype)
    lo = torch.maximum(aabb_min + (first.to(cell.dtype) - pad_cells) * cell, aabb_min)
    hi = torch.minimum(aabb_min + (last.to(cell.dtype) + 1 + pad_cells) * cell, aabb_max)
    return lo, hi

