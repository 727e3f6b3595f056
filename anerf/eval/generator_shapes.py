"""Generated shapes as meshes, and their shape metrics against a prepared collection's real meshes.

:func:`identity_density` gives one identity's density field (``(N, 3)`` world points -> ``(N,)``) for
the generators that have one: the GRAF MLP (its density trunk with the shape code), the tri-planes
(the planes of the shape code, computed once per identity) and Platonic GAN (its voxel grid). The 2D
GAN has no 3D field and HoloGAN's feature volume holds features, not a density: for them it raises
:class:`NoDensityError` with the reason.

:func:`generated_meshes` extracts the surfaces of ``n`` identities (the latents ``anerf sample
--seed`` draws) over the generator's object box with marching cubes
(:func:`anerf.eval.mesh_extraction.extract_mesh`) at one iso-level for every grid resolution: the
density at which one step of the generator's own ray marching (the box's longest side over
``num_samples``) reaches opacity 0.5, so a curve logged at a coarse grid and a report at a finer
one cut the same surface. :func:`generator_shape_metrics` compares them with the collection's real
meshes (:func:`anerf.data.object_meshes.collection_meshes`) by
:func:`anerf.eval.shape_metrics.compare_shape_sets`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
from torch import Tensor

from anerf.eval.mesh_extraction import EmptyFieldError, extract_mesh, level_for_step
from anerf.eval.shape_metrics import (POINTS_PER_SHAPE, ShapeError, chamfer_matrix, compare_shape_sets,
                                     shape_point_clouds)

__all__ = ["NoDensityError", "identity_density", "shape_level", "GeneratedMeshes", "generated_meshes",
           "RealShapes", "real_shapes", "generator_shape_metrics", "DEFAULT_SHAPES", "DEFAULT_SHAPE_RESOLUTION"]

DEFAULT_SHAPES = 64
#: marching-cubes cells along the box's longest side for ``anerf eval`` (the training curve uses fewer)
DEFAULT_SHAPE_RESOLUTION = 64


class NoDensityError(ValueError):
    """The generator has no density field to extract a surface from."""


def identity_density(G, z_shape: Tensor, z_app: Tensor) -> Callable[[Tensor], Tensor]:
    """The density of one identity: ``(N, 3)`` world points -> ``(N,)``, zero outside the object box.

    Args:
        G: a generator of :mod:`anerf.models.gan`.
        z_shape: ``(1, shape_dim)``; z_app: ``(1, appearance_dim)`` (Platonic GAN's grid takes both codes).

    Raises:
        NoDensityError: the 2D GAN, HoloGAN, or a generator this module does not know.
    """
    from anerf.models.gan.generator import RadianceGenerator
    from anerf.models.gan.hologan import HoloGenerator
    from anerf.models.gan.platonicgan import PlatonicGenerator, sample_volume
    from anerf.models.gan.triplane import TriplaneGenerator, sample_triplanes

    if getattr(G, "pose_sampler", None) is None:
        raise NoDensityError("a 2D generator has no 3D field")
    if isinstance(G, HoloGenerator):
        raise NoDensityError("HoloGAN's rotated volume holds features, not a density (its projection unit forms "
                             "the pixels)")

    def inside(x: Tensor) -> Tensor:
        return (x.abs() <= 1.0 + 1e-4).all(-1)

    with torch.no_grad():
        if isinstance(G, RadianceGenerator):
            zs = z_shape.reshape(1, -1) if G.shape_dim else None

            def fn(points: Tensor) -> Tensor:
                z = None if zs is None else zs.expand(points.shape[0], -1)
                return G.field.density(points, z) * inside(G.box_coordinates(points))
        elif isinstance(G, TriplaneGenerator):
            planes = G.synthesis(z_shape.reshape(1, -1))
            za = z_app.reshape(1, -1) if G.appearance_dim else None

            def fn(points: Tensor) -> Tensor:
                x = G.box_coordinates(points)[None]
                return G.decoder(sample_triplanes(planes, x), x, za)[0][0] * inside(x[0])
        elif isinstance(G, PlatonicGenerator):
            raw = G.volume(z_shape.reshape(1, -1), z_app.reshape(1, -1))

            def fn(points: Tensor) -> Tensor:
                x = G.box_coordinates(points)
                values = sample_volume(raw, x[None])[0].T  # (N, 4)
                return G.density_color(values.float())[0] * inside(x)
        else:
            raise NoDensityError(f"{type(G).__name__} exposes no density field")
    return fn


def shape_level(G) -> float:
    """The iso-density of the generated surfaces: one ray-marching step of ``G`` (the box's longest side
    over its ``num_samples``) reaches opacity 0.5 there (:func:`anerf.eval.mesh_extraction.level_for_step`)."""
    extent = float((G.aabb[1] - G.aabb[0]).max())
    return level_for_step(extent / max(1, int(G.settings.num_samples)))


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
                     chunk: int = 1 << 17) -> GeneratedMeshes:
    """Surfaces of ``n`` identities of ``G`` (module docstring; the latents of
    ``G.sample_latents(n, torch.Generator().manual_seed(seed))``, as ``anerf sample``).

    Raises:
        NoDensityError: ``G`` has no density (2D GAN, HoloGAN).
    """
    t0 = time.perf_counter()
    zs, za = G.sample_latents(n, torch.Generator().manual_seed(seed))
    level = shape_level(G)
    lo, hi = G.aabb[0].cpu().numpy(), G.aabb[1].cpu().numpy()
    out = GeneratedMeshes([], [], [], level, resolution)
    for k in range(n):
        fn = identity_density(G, zs[k:k + 1], za[k:k + 1])
        try:
            mesh = extract_mesh(fn, lo, hi, resolution=resolution, level=level, chunk=chunk, device=G.aabb.device,
                                progress=False)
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
        identity_density(G, *G.sample_latents(1, torch.Generator().manual_seed(seed)))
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
