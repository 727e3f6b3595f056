"""Generated shapes as meshes, and their shape metrics against a prepared collection's real meshes.

:func:`generated_meshes` extracts the surfaces of ``n`` identities (the latents ``anerf sample
--seed`` draws) over the generator's object box with marching cubes
(:func:`anerf.eval.mesh_extraction.extract_mesh`), each identity's density from
:func:`anerf.eval.field_surfaces.generator_surface_fields` (the MLP, the tri-planes, Platonic GAN; the
2D GAN and HoloGAN have none: :class:`~anerf.eval.field_surfaces.NoDensityError` says why), at the
level ``anerf export-mesh`` uses: the density at which one step of the generator's own ray marching
(the box's longest side over ``num_samples``) reaches opacity 0.5. The level does not depend on the
grid, so a curve logged at a coarse grid and a report at a finer one cut the same surface.
:func:`generator_shape_metrics` compares them with the collection's real meshes
(:func:`anerf.data.object_meshes.collection_meshes`) by
:func:`anerf.eval.shape_metrics.compare_shape_sets`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from anerf.eval.field_surfaces import NoDensityError, generator_surface_fields
from anerf.eval.mesh_extraction import EmptyFieldError, extract_mesh
from anerf.eval.shape_metrics import (POINTS_PER_SHAPE, ShapeError, chamfer_matrix, compare_shape_sets,
                                     shape_point_clouds)

__all__ = ["GeneratedMeshes", "generated_meshes", "RealShapes", "real_shapes", "generator_shape_metrics",
           "DEFAULT_SHAPES", "DEFAULT_SHAPE_RESOLUTION"]

DEFAULT_SHAPES = 64
#: marching-cubes cells along the box's longest side for ``anerf eval`` (the training curve uses fewer)
DEFAULT_SHAPE_RESOLUTION = 64


@dataclass
class GeneratedMeshes:
    """Meshes of a generator's identities: ``meshes`` (those with a surface), ``identities`` (their indices
    among the ``n`` drawn), ``empty`` (indices whose field crosses the level nowhere), the ``level`` and
    the grid ``resolution``."""

    meshes: list
    identities: list[int]
    empty: list[int] = field(default_factory=list)
    level: float = 0.0
    resolution: int = 0
    seconds: float = 0.0


def generated_meshes(G, n: int = DEFAULT_SHAPES, seed: int = 0, resolution: int = DEFAULT_SHAPE_RESOLUTION,
                     chunk: int = 1 << 17, level_scale: float = 1.0) -> GeneratedMeshes:
    """Surfaces of ``n`` identities of ``G`` (module docstring; the latents of
    ``G.sample_latents(n, torch.Generator().manual_seed(seed))``, as ``anerf sample``); ``level_scale``
    multiplies the default level (to see how much the surfaces depend on it).

    Raises:
        NoDensityError: ``G`` has no density (2D GAN, HoloGAN).
    """
    t0 = time.perf_counter()
    zs, za = G.sample_latents(n, torch.Generator().manual_seed(seed))
    out = GeneratedMeshes([], [], [], 0.0, resolution)
    for k in range(n):
        fields = generator_surface_fields(G, zs[k:k + 1], za[k:k + 1])
        out.level = fields.level * level_scale
        try:
            mesh = extract_mesh(fields.density, fields.box_min.numpy(), fields.box_max.numpy(), resolution=resolution,
                                level=out.level, chunk=chunk, device=G.aabb.device, progress=False)
        except EmptyFieldError:
            out.empty.append(k)
            continue
        out.meshes.append(mesh)
        out.identities.append(k)
    out.seconds = time.perf_counter() - t0
    return out


@dataclass
class RealShapes:
    """A collection's real shapes as normalised point clouds ``(R, P, 3)`` (``points``), their Chamfer matrix
    (``matrix``, filled by :func:`generator_shape_metrics` and kept for the next call), the object ids
    and the objects left out."""

    points: Tensor
    ids: list[str]
    skipped: dict[str, str]
    matrix: Tensor | None = None
    seconds: float = 0.0


def real_shapes(collection, n: int = DEFAULT_SHAPES, seed: int = 0,
                points: int = POINTS_PER_SHAPE) -> RealShapes | str:
    """Up to ``n`` real shapes of a collection (a random subset by ``seed``), or a string saying why there are
    none (a collection that records no meshes, fewer than 2 that could be rebuilt)."""
    from anerf.data.object_meshes import collection_meshes

    t0 = time.perf_counter()
    kind = getattr(collection, "kind", "prepared")
    if kind != "prepared":
        return f"the {kind} collection records no meshes of its objects"
    try:
        real = collection_meshes(collection.source, max_objects=n, seed=seed)
    except (ValueError, OSError) as exc:
        return str(exc)
    if len(real) < 2:
        detail = f"; left out: {real.skipped}" if real.skipped else ""
        return f"{collection.source}: {len(real)} real meshes could be rebuilt (need 2){detail}"
    clouds, ids, skipped = [], [], dict(real.skipped)
    for oid, mesh in zip(real.ids, real.meshes):
        try:
            clouds.append(shape_point_clouds([mesh], points, seed=seed + len(clouds))[0])
            ids.append(oid)
        except ShapeError as exc:
            skipped[oid] = str(exc)
    if len(clouds) < 2:
        return f"{collection.source}: {len(clouds)} real meshes have a surface (need 2); left out: {skipped}"
    return RealShapes(torch.stack(clouds), ids, skipped, seconds=time.perf_counter() - t0)


def generator_shape_metrics(G, collection=None, *, n: int = DEFAULT_SHAPES,
                            resolution: int = DEFAULT_SHAPE_RESOLUTION, seed: int = 0,
                            real: RealShapes | str | None = None, points: int = POINTS_PER_SHAPE,
                            chunk: int = 1 << 17) -> dict[str, Any]:
    """The ``"shape"`` report of a generator: COV / MMD / 1-NNA of its shapes against the collection's real
    ones, and the same for two halves of the real set (:mod:`anerf.eval.shape_metrics`).

    ``n`` bounds both sets: ``min(n, real objects)`` real shapes and as many identities (1-NNA's 0.5 holds
    for sets of one size). ``real``: the real shapes already built (:func:`real_shapes`, reused across
    calls with their Chamfer matrix), or the reason there are none.

    Returns:
        ``{"cov", "mmd", "nna", "real_cov", "real_mmd", "real_nna", "n_generated", "n_real", "n_real_half",
        "n_empty", "resolution", "level", "points", "seconds", ...}``, or ``{"skipped": reason}`` when the
        generator has no density or the collection no meshes (or every generated field is empty).
    """
    t0 = time.perf_counter()
    try:
        generator_surface_fields(G, *G.sample_latents(1, torch.Generator().manual_seed(seed)))
    except NoDensityError as exc:
        return {"skipped": str(exc)}
    if real is None:
        real = real_shapes(collection, n, seed, points)
    if isinstance(real, str):
        return {"skipped": real}
    if real.matrix is None:  # depends on the real set alone: once per collection
        t_real = time.perf_counter()
        real.matrix = chamfer_matrix(real.points)
        real.seconds += time.perf_counter() - t_real
    n_shapes = min(n, real.points.shape[0])
    gen = generated_meshes(G, n_shapes, seed=seed, resolution=resolution, chunk=chunk)
    if len(gen.meshes) < 1:
        return {"skipped": f"none of the {n_shapes} generated fields crosses the level {gen.level:.4g}",
                "n_empty": len(gen.empty), "level": gen.level, "resolution": resolution}
    t1 = time.perf_counter()
    fake = shape_point_clouds(gen.meshes, points, seed=seed + 1_000_003)
    sampling = time.perf_counter() - t1
    res = compare_shape_sets(fake, real.points[:n_shapes], seed=seed,
                             real_matrix=real.matrix[:n_shapes, :n_shapes])
    res.update({"n_empty": len(gen.empty), "resolution": resolution, "level": gen.level, "points": points,
                "mesh_seconds": gen.seconds, "sampling_seconds": sampling, "real_seconds": real.seconds,
                "seconds": time.perf_counter() - t0})
    if real.skipped:
        res["real_skipped"] = real.skipped
    return res
