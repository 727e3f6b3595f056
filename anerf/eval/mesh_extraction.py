"""Surfaces out of a density field: a sampled grid, marching cubes, vertex colours seen from outside.

The pieces ``anerf export-mesh`` and ``anerf sample``'s ``meshes.png`` put together:

- :func:`density_grid` samples a density function on a regular lattice over a box, in chunks of
  points so that memory stays bounded whatever the resolution (only the float32 grid is whole);
- :func:`level_for_step` is the default iso-level: the density at which one voxel-sized step of
  volume rendering reaches opacity 0.5, ``sigma = ln 2 / step`` (so the surface sits where a ray
  marched at the grid's resolution would call the space half-occupied);
- :func:`extract_mesh` runs ``skimage.measure.marching_cubes`` on that grid and returns a
  ``trimesh.Trimesh`` in the field's own world units and axes, outward-facing, optionally cut to
  its largest connected component, decimated to a face budget (quadric decimation through
  ``fast_simplification``) and coloured per vertex by the field's RGB seen from outside.

The grid is padded with one layer of empty space on each side before marching, so a field that is
still dense at the box's face closes there instead of leaving a hole: every mesh of a field whose
occupied region is bounded is watertight.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

from anerf.progress import progress_bar

__all__ = [
    "EmptyFieldError",
    "DensityFn",
    "ColourFn",
    "DEFAULT_RESOLUTION",
    "DEFAULT_CHUNK",
    "lattice_shape",
    "density_grid",
    "level_for_step",
    "extract_mesh",
    "vertex_colours",
    "largest_component",
    "decimate",
]

#: cells along the box's longest side
DEFAULT_RESOLUTION = 256
#: points per call of the density function (262,144 points: ~3 MB of float32 coordinates)
DEFAULT_CHUNK = 1 << 18
#: grids with more points than this show a progress bar
_PROGRESS_POINTS = 1 << 22

#: (N, 3) world points -> (N,) density
DensityFn = Callable[[torch.Tensor], torch.Tensor]
#: (N, 3) world points, (N, 3) unit view directions -> (N, 3) rgb in [0, 1]
ColourFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class EmptyFieldError(ValueError):
    """No part of the sampled field crosses the iso-level: there is no surface to extract."""


def lattice_shape(box_min: np.ndarray, box_max: np.ndarray, resolution: int) -> tuple[tuple[int, int, int], np.ndarray]:
    """The sample counts per axis and their spacing for ``resolution`` cells along the longest side.

    Each axis gets ``round(extent / h) + 1`` samples (``h = longest extent / resolution``), spread
    so the first and last sample lie on the box's faces: the spacing is ``h`` on the longest side
    and within half a cell of it on the others.

    Returns:
        ``((X, Y, Z), spacing (3,))``.
    """
    lo = np.asarray(box_min, dtype=np.float64).reshape(3)
    hi = np.asarray(box_max, dtype=np.float64).reshape(3)
    extent = hi - lo
    if not np.all(np.isfinite(extent)) or np.any(extent <= 0):
        raise ValueError(f"box_max {hi.tolist()} must exceed box_min {lo.tolist()} on every axis")
    if int(resolution) < 2:
        raise ValueError(f"resolution must be at least 2 cells, got {resolution}")
    h = float(extent.max()) / int(resolution)
    counts = np.maximum(np.round(extent / h).astype(np.int64), 1) + 1
    spacing = extent / (counts - 1)
    return (int(counts[0]), int(counts[1]), int(counts[2])), spacing


def density_grid(density_fn: DensityFn, box_min, box_max, resolution: int = DEFAULT_RESOLUTION,
                 chunk: int = DEFAULT_CHUNK, device: torch.device | str = "cpu",
                 progress: bool | None = None, desc: str = "density grid") -> tuple[np.ndarray, np.ndarray]:
    """The density on a regular lattice over ``[box_min, box_max]``, sampled ``chunk`` points at a time.

    Sample ``(i, j, k)`` lies at ``box_min + (i, j, k) * spacing``. ``density_fn`` receives float32
    points on ``device`` under ``torch.no_grad``; only the grid itself (``4 X Y Z`` bytes) and one
    chunk of points live at once.

    Args:
        density_fn: ``(N, 3)`` world points -> ``(N,)`` (or ``(N, 1)``) density.
        box_min, box_max: ``(3,)`` corners of the box.
        resolution: cells along the box's longest side.
        chunk: points per ``density_fn`` call.
        progress: show a progress bar (default: for grids over ~4 M points).

    Returns:
        ``(grid (X, Y, Z) float32, spacing (3,) float64)``.
    """
    (nx, ny, nz), spacing = lattice_shape(box_min, box_max, resolution)
    if int(chunk) < 1:
        raise ValueError(f"chunk must be a positive number of points, got {chunk}")
    chunk = int(chunk)
    lo = torch.as_tensor(np.asarray(box_min, dtype=np.float64).reshape(3), dtype=torch.float64)
    step = torch.as_tensor(spacing, dtype=torch.float64)
    total = nx * ny * nz
    grid = np.empty(total, dtype=np.float32)
    show = total > _PROGRESS_POINTS if progress is None else bool(progress)
    bar = progress_bar(total=total, desc=desc, unit="pt", disable=not show)
    try:
        with torch.no_grad():
            for start in range(0, total, chunk):
                flat = torch.arange(start, min(start + chunk, total), dtype=torch.int64)
                k = flat % nz
                j = (flat // nz) % ny
                i = flat // (ny * nz)
                ijk = torch.stack([i, j, k], dim=-1).to(torch.float64)
                points = (lo + ijk * step).to(dtype=torch.float32, device=device)
                sigma = density_fn(points).reshape(-1)
                if sigma.shape[0] != points.shape[0]:
                    raise ValueError(f"density_fn returned {sigma.shape[0]} values for {points.shape[0]} points")
                grid[start:start + flat.shape[0]] = sigma.detach().float().cpu().numpy()
                bar.update(int(flat.shape[0]))
    finally:
        bar.close()
    return grid.reshape(nx, ny, nz), spacing


def level_for_step(step: float) -> float:
    """The density at which a straight step of length ``step`` reaches opacity 0.5.

    Opacity of a step is ``1 - exp(-sigma * step)``; it equals 1/2 at ``sigma = ln 2 / step``.
    """
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    return math.log(2.0) / float(step)


def largest_component(mesh):
    """The connected component of ``mesh`` with the most faces (the mesh itself when it has one)."""
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    return max(parts, key=lambda part: len(part.faces))


def decimate(mesh, face_budget: int):
    """``mesh`` reduced to at most about ``face_budget`` faces by quadric decimation (fast_simplification).

    A mesh already within the budget is returned as it is.
    """
    if int(face_budget) < 4:
        raise ValueError(f"face budget must be at least 4 faces, got {face_budget}")
    if len(mesh.faces) <= int(face_budget):
        return mesh
    try:
        import fast_simplification  # noqa: F401  (trimesh's decimation runs on it)
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise RuntimeError("a face budget needs the fast_simplification package (pip install fast-simplification)") from exc
    return mesh.simplify_quadric_decimation(face_count=int(face_budget))


def vertex_colours(points: np.ndarray, normals: np.ndarray, colour_fn: ColourFn,
                   density_fn: DensityFn | None = None, offset: float = 0.0, samples: int = 8,
                   chunk: int = DEFAULT_CHUNK // 8, device: torch.device | str = "cpu") -> np.ndarray:
    """The field's RGB at each surface point, seen from outside along its normal.

    Each point is looked at by a short ray that starts ``offset`` outside it along the outward
    normal and travels inward (view direction ``-normal``) to ``offset`` inside. With a
    ``density_fn`` the ray's ``samples`` colours are composited by volume rendering and
    renormalised by the ray's opacity (a point whose short ray sees nothing keeps the colour at the
    point); without one, the colour is read at ``point + offset * normal`` alone.

    Args:
        points: ``(V, 3)`` surface points.
        normals: ``(V, 3)`` outward normals (need not be unit).

    Returns:
        ``(V, 3)`` float32 rgb in [0, 1].
    """
    pts = torch.as_tensor(np.asarray(points, dtype=np.float32))
    nrm = torch.as_tensor(np.asarray(normals, dtype=np.float32))
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    out = np.empty((pts.shape[0], 3), dtype=np.float32)
    use_ray = density_fn is not None and samples > 1 and offset > 0
    # distances along the inward ray from its start at point + offset * normal
    ts = torch.linspace(0.0, 2.0 * offset, samples) if use_ray else torch.zeros(1)
    delta = (2.0 * offset / (samples - 1)) if use_ray else 0.0
    per_chunk = max(1, int(chunk) // ts.shape[0])
    with torch.no_grad():
        for start in range(0, pts.shape[0], per_chunk):
            p = pts[start:start + per_chunk].to(device)
            n = nrm[start:start + per_chunk].to(device)
            t = ts.to(device)
            origin = p + offset * n
            view = -n
            ray_pts = origin[:, None, :] + t[None, :, None] * view[:, None, :]  # (C, S, 3)
            c, s = ray_pts.shape[:2]
            dirs = view[:, None, :].expand(c, s, 3)
            rgb = colour_fn(ray_pts.reshape(-1, 3), dirs.reshape(-1, 3)).reshape(c, s, 3).float()
            if use_ray:
                sigma = density_fn(ray_pts.reshape(-1, 3)).reshape(c, s).float().clamp_min(0.0)
                alpha = 1.0 - torch.exp(-sigma * delta)
                trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha[:, :-1] + 1e-10], dim=1), dim=1)
                weights = alpha * trans  # (C, S)
                acc = weights.sum(dim=1, keepdim=True)
                at_point = colour_fn(p, view).float()
                composite = (weights[..., None] * rgb).sum(dim=1) / acc.clamp_min(1e-6)
                colour = torch.where(acc > 1e-4, composite, at_point)
            else:
                colour = rgb[:, 0]
            out[start:start + c] = colour.clamp(0.0, 1.0).cpu().numpy()
    return out


def extract_mesh(density_fn: DensityFn, box_min, box_max, resolution: int = DEFAULT_RESOLUTION,
                 level: float | None = None, colour_fn: ColourFn | None = None,
                 largest_component: bool = False, face_budget: int | None = None,
                 chunk: int = DEFAULT_CHUNK, device: torch.device | str = "cpu",
                 progress: bool | None = None, grid: tuple[np.ndarray, np.ndarray] | None = None):
    """The iso-surface of a density field over a box, as an outward-facing ``trimesh.Trimesh``.

    Vertices are in the field's world units and axes. The surface is taken at ``level``
    (default :func:`level_for_step` of the grid's finest spacing); the grid is padded with a layer
    of zero density so the surface closes at the box's faces.

    Args:
        density_fn: ``(N, 3)`` world points -> ``(N,)`` density.
        box_min, box_max: ``(3,)`` corners of the sampled box.
        resolution: cells along the box's longest side.
        level: the iso-density (default: ``ln 2 / spacing``).
        colour_fn: ``(N, 3)`` points, ``(N, 3)`` view directions -> ``(N, 3)`` rgb; when given, the
            mesh gets vertex colours seen from outside along each normal (:func:`vertex_colours`).
        largest_component: keep only the connected component with the most faces.
        face_budget: decimate to at most this many faces (before colouring, so colours stay exact).
        grid: a ``(grid, spacing)`` already sampled by :func:`density_grid` over the same box.

    Raises:
        EmptyFieldError: no sample of the grid is above the level (or none below it).
    """
    import trimesh
    from skimage.measure import marching_cubes

    lo = np.asarray(box_min, dtype=np.float64).reshape(3)
    values, spacing = grid if grid is not None else density_grid(
        density_fn, lo, box_max, resolution, chunk=chunk, device=device, progress=progress)
    iso = level_for_step(float(np.min(spacing))) if level is None else float(level)
    if not np.isfinite(iso):
        raise ValueError(f"level must be a finite density, got {level}")
    finite = np.nan_to_num(values, nan=0.0, posinf=np.finfo(np.float32).max, neginf=0.0)
    peak = float(finite.max()) if finite.size else 0.0
    if not peak > iso:
        raise EmptyFieldError(
            f"nothing in the field crosses the level {iso:.4g}: the highest density on the "
            f"{'x'.join(map(str, values.shape))} grid is {peak:.4g}")
    if iso <= 0.0:
        raise EmptyFieldError(f"the level {iso:.4g} is not above the empty space's density 0: no surface separates them")
    padded = np.pad(finite, 1, mode="constant", constant_values=0.0)
    # density rises into the solid: 'ascent' orients the faces outward (counter-clockwise seen from outside)
    verts, faces, _normals, _values = marching_cubes(padded, level=iso, spacing=tuple(float(s) for s in spacing),
                                                     gradient_direction="ascent")
    # padded index 0 lies one spacing below box_min
    verts = verts + (lo - spacing)[None, :]
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=True)
    if len(mesh.faces) == 0:
        raise EmptyFieldError(f"marching cubes found no surface at the level {iso:.4g}")
    if largest_component:
        mesh = _largest(mesh)
    if face_budget is not None:
        mesh = decimate(mesh, face_budget)
    if colour_fn is not None:
        rgb = vertex_colours(mesh.vertices, mesh.vertex_normals, colour_fn, density_fn=density_fn,
                             offset=2.0 * float(np.max(spacing)), chunk=max(1, chunk // 8), device=device)
        alpha = np.full((rgb.shape[0], 1), 255, dtype=np.uint8)
        mesh.visual.vertex_colors = np.concatenate([np.round(rgb * 255.0).astype(np.uint8), alpha], axis=1)
    return mesh


_largest = largest_component
