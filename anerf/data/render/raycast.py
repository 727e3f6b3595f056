"""Exact depth at pixel centres by casting one ray per pixel.

Two backends give the same answer (nearest hit along ``R K^-1 [u, v, 1]``, back faces count):

* ``"pinhole"`` (default): every ray of a pinhole camera passes through the camera centre, so
  a ray hits a triangle exactly when its pixel centre lies inside the triangle's projection
  (after clipping the triangle to the half-space in front of the camera). Triangles are
  projected, the pixel centres inside each one are found with edge functions and the depth is
  taken from the triangle's plane, all vectorised in float64: exact ray casting, without an
  acceleration structure, 100-1000x faster than trimesh's rtree backend.
* ``"trimesh"``: ``mesh.ray.intersects_id`` (rtree, or embree when ``embreex`` is installed);
  slow (seconds for 64 x 64 rays on a 10k-face mesh with rtree), kept as an independent check.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from anerf.geometry.cameras import Cameras

__all__ = ["render_depth_raycast", "pixel_rays", "as_trimesh"]

_MAX_PAIRS = 1 << 22  # (triangle, pixel) candidates per chunk: bounds peak memory (~0.5 GB)


def as_trimesh(mesh: trimesh.Trimesh | trimesh.Scene) -> trimesh.Trimesh:
    """One geometry-only ``Trimesh`` (world frame) from a mesh or a scene, for ray casting."""
    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, trimesh.Scene):
        parts = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not parts:
            raise ValueError("the scene holds no triangle meshes")
        verts, faces, offset = [], [], 0
        for p in parts:
            verts.append(p.vertices)
            faces.append(p.faces + offset)
            offset += len(p.vertices)
        return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    raise TypeError(f"expected a trimesh.Trimesh or trimesh.Scene, got {type(mesh).__name__}")


def _intrinsics_np(cameras: Cameras) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    intr = cameras.intrinsics
    as_np = lambda t: t.detach().double().cpu().numpy()  # noqa: E731
    return as_np(intr.fx), as_np(intr.fy), as_np(intr.cx), as_np(intr.cy), as_np(cameras.c2w)


def pixel_rays(cameras: Cameras) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the exact pixel centres, in float64.

    Pixel ``(i, j)`` is at ``(u, v) = (i, j)``; its direction is ``R K^-1 [u, v, 1]``, *not*
    normalised, so its component along the optical axis is 1 and a hit at ``origin + t d`` has
    z-depth exactly ``t`` (for a unit direction ``d / |d|`` the z-depth is ``t |d| cos = t``).

    Returns:
        ``(origins (B, 3), directions (B, H, W, 3))`` in world coordinates.
    """
    fx, fy, cx, cy, c2w = _intrinsics_np(cameras)
    x = (np.arange(cameras.width, dtype=np.float64)[None, None, :] - cx[:, None, None]) / fx[:, None, None]
    y = (np.arange(cameras.height, dtype=np.float64)[None, :, None] - cy[:, None, None]) / fy[:, None, None]
    x, y = np.broadcast_arrays(x, y)  # (B, H, W)
    d_cam = np.stack([x, y, np.ones_like(x)], -1)
    return c2w[:, :3, 3].copy(), np.einsum("bij,bhwj->bhwi", c2w[:, :3, :3], d_cam)


# ------------------------------------------------------------------------------------ pinhole
def _clip_near(tri: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip camera-frame triangles ``(T, 3, 3)`` to ``z >= eps``.

    Returns:
        ``(triangles (T', 3, 3), source index (T',))``; a triangle with one vertex behind
        becomes a quad (two triangles), with two behind a smaller triangle.
    """
    inside = tri[..., 2] >= eps
    n_in = inside.sum(1)
    keep = n_in == 3
    out, src = [tri[keep]], [np.nonzero(keep)[0]]
    for count in (1, 2):
        sel = np.nonzero(n_in == count)[0]
        if len(sel) == 0:
            continue
        # roll each triangle so that the odd vertex out (the inside one for count 1, the
        # outside one for count 2) comes first; rolling keeps the winding
        first = np.argmax(inside[sel], 1) if count == 1 else np.argmin(inside[sel], 1)
        idx = (first[:, None] + np.arange(3)) % 3
        t = np.take_along_axis(tri[sel], idx[..., None], 1)
        v0, v1, v2 = t[:, 0], t[:, 1], t[:, 2]
        lerp = lambda a, b: a + ((eps - a[:, 2]) / (b[:, 2] - a[:, 2]))[:, None] * (b - a)  # noqa: E731
        p01, p02 = lerp(v0, v1), lerp(v0, v2)
        if count == 1:
            out.append(np.stack([v0, p01, p02], 1))
            src.append(sel)
        else:
            out += [np.stack([p01, v1, v2], 1), np.stack([p01, v2, p02], 1)]
            src += [sel, sel]
    return np.concatenate(out), np.concatenate(src)


def _pinhole_depth(
    tm: trimesh.Trimesh, fx: float, fy: float, cx: float, cy: float, c2w: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """z-depth ``(H, W)`` (inf where missed) and face index ``(H, W)`` (-1) of one camera."""
    rot, centre = c2w[:3, :3], c2w[:3, 3]
    verts = (np.asarray(tm.vertices, dtype=np.float64) - centre) @ rot  # world -> camera: R^T (x - c)
    scale = max(float(np.abs(verts).max()), 1e-300)
    tri, src = _clip_near(verts[np.asarray(tm.faces)], eps=1e-9 * scale)
    depth = np.full(height * width, np.inf)
    face = np.full(height * width, -1, dtype=np.int64)
    if len(tri) == 0:
        return depth.reshape(height, width), face.reshape(height, width)
    # plane of each triangle: n . X = d; along the ray z (x, y, 1): z = d / (n . (x, y, 1))
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    plane_d = np.einsum("ij,ij->i", normal, tri[:, 0])
    uv = np.stack([fx * tri[..., 0] / tri[..., 2] + cx, fy * tri[..., 1] / tri[..., 2] + cy], -1)  # (T, 3, 2)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    lo = np.ceil(uv.min(1))
    hi = np.floor(uv.max(1))
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    span = (hi - lo + 1).clip(0)
    count = (span[:, 0] * span[:, 1]).astype(np.int64)
    count[np.abs(area) <= 1e-300] = 0  # edge-on: rays graze it at most
    live = np.nonzero(count)[0]
    if len(live) == 0:
        return depth.reshape(height, width), face.reshape(height, width)
    # chunks of triangles whose candidate pixels fit the pair budget (at least one triangle)
    ends = np.cumsum(count[live])
    start = 0
    while start < len(live):
        base = ends[start] - count[live[start]]
        stop = max(int(np.searchsorted(ends, base + _MAX_PAIRS, side="right")), start + 1)
        ids = live[start:stop]
        start = stop
        n = count[ids]
        t = np.repeat(ids, n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        w_box = span[t, 0].astype(np.int64)
        u = lo[t, 0] + local % w_box
        v = lo[t, 1] + local // w_box
        # edge functions, signed by the triangle's orientation (back faces count too)
        sgn = np.sign(area[t])
        tol = -1e-12 * np.abs(area[t])  # pixel centres exactly on a shared edge go to both sides
        ok = np.ones(len(t), bool)
        for k in range(3):
            a, b = uv[t, k], uv[t, (k + 1) % 3]
            ok &= sgn * ((b[:, 0] - a[:, 0]) * (v - a[:, 1]) - (b[:, 1] - a[:, 1]) * (u - a[:, 0])) >= tol
        t, u, v = t[ok], u[ok], v[ok]
        denom = normal[t, 0] * (u - cx) / fx + normal[t, 1] * (v - cy) / fy + normal[t, 2]
        z = plane_d[t] / denom
        good = np.isfinite(z) & (z > 0)
        t, z, pix = t[good], z[good], (v[good] * width + u[good]).astype(np.int64)
        if len(z) == 0:
            continue
        order = np.lexsort((z, pix))  # by pixel, nearest first
        pix, z, t = pix[order], z[order], t[order]
        first = np.r_[True, pix[1:] != pix[:-1]]
        pix, z, t = pix[first], z[first], t[first]
        closer = z < depth[pix]
        depth[pix[closer]] = z[closer]
        face[pix[closer]] = src[t[closer]]
    return depth.reshape(height, width), face.reshape(height, width)


# ------------------------------------------------------------------------------------ trimesh
def _trimesh_depth(tm: trimesh.Trimesh, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z-depth ``(N,)`` (inf where missed) and face index ``(N,)`` for rays ``dirs (N, 3)``."""
    n_rays = len(dirs)
    depth = np.full(n_rays, np.inf)
    face = np.full(n_rays, -1, dtype=np.int64)
    tri, ray = tm.ray.intersects_id(np.broadcast_to(origin, dirs.shape), dirs, multiple_hits=True,
                                    return_locations=False)
    if len(tri) == 0:
        return depth, face
    # t from each hit triangle's plane in float64; d . axis = 1, so t is the z-depth
    n = tm.face_normals[tri]
    denom = np.einsum("ij,ij->i", n, dirs[ray])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", n, tm.triangles[tri, 0] - origin) / denom
    good = np.isfinite(t) & (t > 0)
    tri, ray, t = tri[good], ray[good], t[good]
    order = np.lexsort((t, ray))
    tri, ray, t = tri[order], ray[order], t[order]
    first = np.r_[True, ray[1:] != ray[:-1]] if len(ray) else np.zeros(0, bool)
    depth[ray[first]] = t[first]
    face[ray[first]] = tri[first]
    return depth, face


def render_depth_raycast(
    mesh: trimesh.Trimesh | trimesh.Scene,
    cameras: Cameras,
    backend: str = "pinhole",
    return_faces: bool = False,
) -> tuple[torch.Tensor, torch.Tensor] | tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact z-depth at the pixel centres: the nearest hit of each ray ``R K^-1 [u, v, 1]``.

    Args:
        mesh: a ``Trimesh`` or a ``Scene`` (flattened to world coordinates).
        cameras: ``B`` cameras of one image size ``H x W`` (OpenCV axes, our pixel convention).
        backend: ``"pinhole"`` (exact, vectorised) or ``"trimesh"`` (``mesh.ray``; slow).
        return_faces: also return the index of the face hit.

    Returns:
        ``(depth (B, H, W) float32, mask (B, H, W) bool)`` and, with ``return_faces``,
        ``faces (B, H, W) int64`` (-1 where missed); depth is 0 where nothing is hit.
    """
    if backend not in ("pinhole", "trimesh"):
        raise ValueError(f"backend must be 'pinhole' or 'trimesh', got {backend!r}")
    tm = as_trimesh(mesh)
    b, h, w = len(cameras), cameras.height, cameras.width
    depth = np.empty((b, h, w))
    faces = np.empty((b, h, w), dtype=np.int64)
    if backend == "pinhole":
        fx, fy, cx, cy, c2w = _intrinsics_np(cameras)
        for k in range(b):
            depth[k], faces[k] = _pinhole_depth(tm, fx[k], fy[k], cx[k], cy[k], c2w[k], w, h)
    else:
        origins, dirs = pixel_rays(cameras)
        for k in range(b):
            d, f = _trimesh_depth(tm, origins[k], dirs[k].reshape(-1, 3))
            depth[k], faces[k] = d.reshape(h, w), f.reshape(h, w)
    hit = np.isfinite(depth)
    depth_t = torch.from_numpy(np.where(hit, depth, 0.0).astype(np.float32))
    mask_t = torch.from_numpy(hit)
    if return_faces:
        return depth_t, mask_t, torch.from_numpy(faces)
    return depth_t, mask_t
