"""Silhouette metrics: does the generator make opaque objects of the right shape, or fog?

A feature-space GAN metric at small scale sees mean colour more than opacity or shape (docs/architecture.md).
These numbers look at the generator's accumulated opacity directly, against the masks of real
objects seen from the **same** camera:

* ``fake_semi_transparent`` / ``real_semi_transparent``: fraction of pixels with
  ``0.05 < opacity < 0.95`` (fog scores high; real anti-aliased masks only at their edges);
* ``fake_nn_iou``: IoU of each fake silhouette (``opacity > 0.5``) with its closest real one at
  the same view, averaged over the fakes;
* ``real_nn_iou``: the same for each real object and view against the *other* real objects
  (leave-one-out): the level a generator drawing new objects of the real distribution reaches;
* ``coverage``: fraction of real objects that are the nearest silhouette of at least one fake.

Real masks come from a :class:`SilhouetteReference`: ``K`` shared camera poses and the masks of
``O`` real objects at each of them, at the generator's resolution and intrinsics. Prepared
collections give each object its own random poses, so the masks are re-rendered from the meshes
(:func:`reference_from_meshes`); 3D Chairs renders every model at the same 62 views, so the
real images give them directly (:func:`reference_from_shared_views`).
:func:`evaluate_silhouettes` renders a generator at the reference poses and scores it.

IoU convention: ``|A & B| / |A | B|``; two empty silhouettes are identical (IoU 1), an empty
and a non-empty one have IoU 0.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from anerf.geometry import Cameras, Intrinsics

__all__ = [
    "SilhouetteReference",
    "silhouette_iou",
    "silhouette_metrics",
    "real_coverage",
    "render_reference_masks",
    "reference_from_meshes",
    "reference_from_shared_views",
    "build_reference",
    "evaluate_silhouettes",
    "SEMI_TRANSPARENT_BAND",
    "SILHOUETTE_THRESHOLD",
    "WHITE_THRESHOLD",
]

#: Opacities strictly inside this band count as semi-transparent.
SEMI_TRANSPARENT_BAND = (0.05, 0.95)
#: A pixel belongs to a silhouette where opacity (or mask coverage) exceeds this.
SILHOUETTE_THRESHOLD = 0.5
#: White-background images: a full-resolution pixel is object where some channel is below
#: ``1 - WHITE_THRESHOLD`` (10 / 255); see :func:`reference_from_shared_views`.
WHITE_THRESHOLD = 10.0 / 255.0
METRIC_KEYS = ("fake_semi_transparent", "real_semi_transparent", "fake_nn_iou", "real_nn_iou", "coverage")


# ------------------------------------------------------------------------------------ metrics
def silhouette_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of binary silhouettes.

    Args:
        a: ``(N, H, W)`` bool; b: ``(M, H, W)`` bool.

    Returns:
        ``(N, M)`` float64 IoU; 1 where both are empty, 0 where exactly one is.
    """
    a = a.reshape(a.shape[0], -1).double()
    b = b.reshape(b.shape[0], -1).double()
    inter = a @ b.T
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    return torch.where(union > 0, inter / union.clamp_min(1.0), torch.ones_like(inter))


def _semi_fraction(x: torch.Tensor) -> float:
    lo, hi = SEMI_TRANSPARENT_BAND
    return float(((x > lo) & (x < hi)).double().mean())


def silhouette_metrics(
    fake_opacity: torch.Tensor,
    real_masks: torch.Tensor,
    views: torch.Tensor | None = None,
) -> dict[str, float]:
    """The five silhouette numbers of fakes against real masks at shared views (module docstring).

    Args:
        fake_opacity: ``(F, H, W)`` opacities in ``[0, 1]``, fake ``f`` seen from shared view
            ``views[f]``; or ``(F, K, H, W)`` (every fake at every view; ``views`` must be None).
        real_masks: ``(O, K, H, W)`` float coverage in ``[0, 1]`` of ``O >= 2`` real objects at
            the ``K`` shared views (anti-aliased).
        views: ``(F,)`` long indices into ``K``.

    Returns:
        ``{"fake_semi_transparent", "real_semi_transparent", "fake_nn_iou", "real_nn_iou",
        "coverage"}`` as floats. The nearest real object of a fake is the one of highest IoU at
        its view (the lowest index on ties); a fake whose best IoU is 0 has no nearest object.
        With ``F`` fakes, ``coverage <= F / O``.
    """
    if real_masks.dim() != 4:
        raise ValueError(f"real_masks must be (O, K, H, W), got {tuple(real_masks.shape)}")
    o, k, h, w = real_masks.shape
    if o < 2:
        raise ValueError(f"need at least 2 real objects (real_nn_iou leaves one out), got {o}")
    if fake_opacity.dim() == 4:
        if views is not None:
            raise ValueError("pass views only with (F, H, W) fakes")
        if fake_opacity.shape[1] != k:
            raise ValueError(f"fakes have {fake_opacity.shape[1]} views, the real masks {k}")
        views = torch.arange(k).repeat(fake_opacity.shape[0])
        fake_opacity = fake_opacity.reshape(-1, *fake_opacity.shape[2:])
    if fake_opacity.dim() != 3 or tuple(fake_opacity.shape[1:]) != (h, w):
        raise ValueError(f"fake_opacity must be (F, {h}, {w}) or (F, {k}, {h}, {w}), got {tuple(fake_opacity.shape)}")
    if views is None or views.shape != (fake_opacity.shape[0],):
        raise ValueError(f"views must be ({fake_opacity.shape[0]},) indices into the {k} shared views")
    views = views.to(torch.long).cpu()
    if len(views) and (views.min() < 0 or views.max() >= k):
        raise ValueError(f"views must lie in [0, {k}), got {views.min()}..{views.max()}")
    fake_opacity, real_masks = fake_opacity.detach().cpu(), real_masks.detach().cpu()
    fake_sil, real_sil = fake_opacity > SILHOUETTE_THRESHOLD, real_masks > SILHOUETTE_THRESHOLD

    fake_best, real_best = [], []
    covered = torch.zeros(o, dtype=torch.bool)
    for v in range(k):
        reals = real_sil[:, v]
        iou_rr = silhouette_iou(reals, reals)
        iou_rr.fill_diagonal_(-1.0)  # leave itself out
        real_best.append(iou_rr.max(1).values)
        sel = views == v
        if sel.any():
            best, nearest = silhouette_iou(fake_sil[sel], reals).max(1)  # max picks the lowest index on ties
            fake_best.append(best)
            covered[nearest[best > 0]] = True
    return {
        "fake_semi_transparent": _semi_fraction(fake_opacity),
        "real_semi_transparent": _semi_fraction(real_masks),
        "fake_nn_iou": float(torch.cat(fake_best).mean()) if fake_best else math.nan,
        "real_nn_iou": float(torch.cat(real_best).mean()),
        "coverage": float(covered.double().mean()),
    }


def real_coverage(real_masks: torch.Tensor, fakes_per_view: int, repeats: int = 5, seed: int = 0) -> dict[str, float]:
    """The ``coverage`` a generator of the real distribution itself would reach with as many samples.

    ``coverage`` grows with the number of fakes (``<= F / O``) and shrinks where a few real
    silhouettes are the nearest of many others (hubs), so its target needs this reference: at each
    of the ``K`` views, ``fakes_per_view`` real objects drawn without replacement stand in for the
    fakes; each one's nearest silhouette among the *other* real objects is covered (the rule of
    :func:`silhouette_metrics`, ties to the lowest index). Averaged over ``repeats`` seeded draws.

    Args:
        real_masks: ``(O, K, H, W)`` coverage of ``O >= 2`` real objects at ``K`` shared views.
        fakes_per_view: samples scored per view (``F / K`` of the evaluation); at most ``O``.

    Returns:
        ``{"coverage", "coverage_std", "fakes_per_view", "repeats"}``.
    """
    if real_masks.dim() != 4 or real_masks.shape[0] < 2:
        raise ValueError(f"real_masks must be (O >= 2, K, H, W), got {tuple(real_masks.shape)}")
    o, k = real_masks.shape[:2]
    if not 1 <= fakes_per_view <= o:
        raise ValueError(f"fakes_per_view must lie in [1, {o}] (the real objects), got {fakes_per_view}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    sil = real_masks.detach().cpu() > SILHOUETTE_THRESHOLD
    iou = [silhouette_iou(sil[:, v], sil[:, v]).fill_diagonal_(-1.0) for v in range(k)]  # leave itself out
    gen = torch.Generator().manual_seed(seed)
    values = []
    for _ in range(repeats):
        covered = torch.zeros(o, dtype=torch.bool)
        for v in range(k):
            drawn = torch.randperm(o, generator=gen)[:fakes_per_view]
            best, nearest = iou[v][drawn].max(1)
            covered[nearest[best > 0]] = True
        values.append(float(covered.double().mean()))
    t = torch.tensor(values, dtype=torch.float64)
    return {"coverage": float(t.mean()), "coverage_std": float(t.std(unbiased=False)),
            "fakes_per_view": int(fakes_per_view), "repeats": int(repeats)}


# ---------------------------------------------------------------------------------- reference
@dataclass
class SilhouetteReference:
    """Real masks at ``K`` camera poses shared by ``O`` real objects.

    Attributes:
        poses: ``(K, 4, 4)`` camera-to-world (OpenCV axes) float32.
        masks: ``(O, K, H, W)`` float32 coverage in ``[0, 1]`` (anti-aliased) at the training
            resolution.
        intrinsics: :class:`~anerf.geometry.Intrinsics` (batch 1, ``W x H``) of the full image, as
            the generator uses them (``Intrinsics.from_fov(fov_x, W, H)``).
        objects: ``O`` object ids (prepared folders or 3D Chairs model names).
        skipped: ``{object id: reason}`` of objects left out (mesh could not be rebuilt, ...).
        info: how it was built (``source``, ``method``, ``seconds``, ...).
    """

    poses: torch.Tensor
    masks: torch.Tensor
    intrinsics: Intrinsics
    objects: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        o, k, h, w = self.masks.shape
        if self.poses.shape != (k, 4, 4):
            raise ValueError(f"poses must be ({k}, 4, 4) for masks {tuple(self.masks.shape)}, "
                             f"got {tuple(self.poses.shape)}")
        if (self.intrinsics.height, self.intrinsics.width) != (h, w):
            raise ValueError(f"intrinsics are {self.intrinsics.width}x{self.intrinsics.height}, masks {w}x{h}")

    @property
    def resolution(self) -> tuple[int, int]:
        """``(H, W)``."""
        return int(self.masks.shape[2]), int(self.masks.shape[3])

    def setup(self) -> dict[str, Any]:
        """Counts and provenance for a report."""
        return {"objects": int(self.masks.shape[0]), "views": int(self.masks.shape[1]),
                "resolution": list(self.resolution), "skipped": dict(self.skipped), **self.info}


def render_reference_masks(mesh, poses: torch.Tensor, intrinsics: Intrinsics, supersample: int = 5) -> torch.Tensor:
    """Anti-aliased masks of a mesh: ray-cast at ``supersample`` x the resolution, area-averaged.

    Args:
        mesh: ``trimesh.Trimesh`` / ``Scene`` in the world frame of ``poses``.
        poses: ``(K, 4, 4)`` camera-to-world (OpenCV).
        intrinsics: batch-1 intrinsics of the ``W x H`` output; the supersampled camera is
            ``intrinsics.resize(s W, s H)`` (``c -> s (c + 0.5) - 0.5``), so each output pixel is
            the mean of the ``s x s`` sub-pixel centres inside it.
        supersample: ``s >= 1``.

    Returns:
        ``(K, H, W)`` float32 coverage in ``[0, 1]``.
    """
    from anerf.data.render.raycast import render_depth_raycast

    s = int(supersample)
    if s < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    intr = intrinsics.resize(intrinsics.width * s, intrinsics.height * s).to(torch.float64)
    _, hit = render_depth_raycast(mesh, Cameras(intr, poses.to(torch.float64).reshape(-1, 4, 4)))
    return F.avg_pool2d(hit.float()[:, None], s)[:, 0] if s > 1 else hit.float()


def _choose(n: int, k: int, seed: int) -> torch.Tensor:
    """``min(k, n)`` sorted distinct indices into ``n``, deterministic by ``seed``."""
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed))[:k].sort().values


def reference_from_meshes(
    collection_or_path,
    resolution: int | None = None,
    views: int = 8,
    seed: int = 0,
    *,
    supersample: int = 5,
    max_objects: int | None = 256,
) -> SilhouetteReference:
    """Masks of a prepared collection's objects at ``views`` shared poses, ray-cast from their meshes.

    Each object's mesh is rebuilt from its ``manifest.json`` (procedural chairs from the recorded
    parameters, mesh files from the recorded path, checked against the recorded sha256) and put
    in the dataset's world frame with the recorded normalisation; objects whose mesh cannot be
    rebuilt are left out and listed in ``skipped`` with the reason. The shared poses are
    ``views`` of the collection's own real train poses (all objects pooled), chosen by ``seed``.
    Masks: :func:`render_reference_masks` (CPU ray caster, ``supersample`` x, area-averaged) at
    ``Intrinsics.from_fov(fov_x, resolution, resolution)``, the generator's camera.

    Cost, measured on the 2-core development machine while another job shared it: 128 procedural
    chairs (~550 faces) x 8 views at 32 px took 16-31 s with ``supersample=5`` (ray casting
    160 x 160 rays, 12-25 ms a view; rebuilding the 128 meshes 0.3 s) and 12-14 s with
    ``supersample=4``; the cost grows with the number of rays (``(s * resolution)^2``). Built once
    per evaluation, so there is no disk cache. ``s = 5`` (odd) is the default because an even
    ``s`` puts many edge pixels at exactly 0.5 coverage (``s = 4``: IoU 0.96 of the ``> 0.5``
    silhouettes with ``s = 16``; ``s = 5``: 0.99; ``s = 3``: 0.98, twice as fast).

    Args:
        collection_or_path: an :class:`~anerf.data.collections.ImageCollection` of kind
            ``"prepared"`` or the prepared folder.
        resolution: square mask size; default the collection's resolution (for a path: its stored
            image size).
        views: ``K`` shared poses.
        seed: choice of the poses (and of the objects when there are more than ``max_objects``).
        supersample: ray-casting factor per axis.
        max_objects: keep at most this many objects (a seeded subset); ``None`` for all.

    Raises:
        ValueError: not a prepared collection, or fewer than 2 objects could be rebuilt.
    """
    from anerf.data.object_meshes import object_folders, rebuild_object_mesh
    from anerf.data.parsers import parse_blender

    t0 = time.perf_counter()
    kind = getattr(collection_or_path, "kind", None)
    if kind is not None:
        if kind != "prepared":
            raise ValueError(f"reference_from_meshes needs a prepared collection, got kind {kind!r}")
        root = Path(collection_or_path.source)
    else:
        root = Path(collection_or_path)
        if not ((root / "index.json").is_file() or (root / "manifest.json").is_file()):
            raise ValueError(f"{root}: not a prepared dataset (no index.json or manifest.json)")
    folders = object_folders(root)
    if max_objects is not None and len(folders) > max_objects:
        folders = [folders[i] for i in _choose(len(folders), max_objects, seed + 1).tolist()]
    meshes, ids, skipped, pool, fovs, size = [], [], {}, [], [], None
    for folder in folders:
        oid = folder.name if folder != root else root.name
        manifest_path = folder / "manifest.json"
        if not manifest_path.is_file():
            skipped[oid] = "no manifest.json"
            continue
        manifest = json.loads(manifest_path.read_text())
        try:
            mesh = rebuild_object_mesh(manifest, root)
        except Exception as exc:  # noqa: BLE001 - one unreadable mesh leaves only that object out
            mesh = f"{type(exc).__name__}: {exc}"
        if isinstance(mesh, str):
            skipped[oid] = mesh
            continue
        scene = parse_blender(folder / "transforms_train.json").available()
        pool.append(scene.cameras.c2w.float())
        fovs.append(float(scene.cameras.intrinsics.fov_x[0]))
        size = size or scene.width
        meshes.append(mesh)
        ids.append(manifest.get("object_id", oid))
    if len(meshes) < 2:
        raise ValueError(f"{root}: only {len(meshes)} object meshes could be rebuilt (need 2); skipped: {skipped}")
    if kind is not None:
        fov, poses_all = float(collection_or_path.fov_x), collection_or_path.poses
        resolution = resolution or collection_or_path.resolution
    else:
        fov, poses_all = fovs[0], torch.cat(pool)
        resolution = resolution or int(size)
    if max(fovs) - min(fovs) > 1e-4:
        raise ValueError(f"{root}: objects have different fields of view")
    poses = poses_all[_choose(len(poses_all), views, seed)].float()
    intr = Intrinsics.from_fov(fov, resolution, resolution)
    masks = torch.stack([render_reference_masks(m, poses, intr, supersample) for m in meshes])
    info = {"source": str(root), "method": "meshes", "supersample": supersample, "seed": seed,
            "seconds": round(time.perf_counter() - t0, 3)}
    return SilhouetteReference(poses, masks, intr, ids, skipped, info)


def _area_resize(x: torch.Tensor, resolution: int) -> torch.Tensor:
    """``(N, H, W)`` -> ``(N, r, r)``: area filter for integer factors, antialiased bilinear otherwise
    (the filter :func:`anerf.data.collections.load_collection` resizes the images with)."""
    h, w = x.shape[-2:]
    if (h, w) == (resolution, resolution):
        return x
    if h % resolution == 0 and w % resolution == 0:
        return F.interpolate(x[:, None], size=(resolution, resolution), mode="area")[:, 0]
    out = F.interpolate(x[:, None], size=(resolution, resolution), mode="bilinear", antialias=True,
                        align_corners=False)[:, 0]
    return out.clamp(0.0, 1.0)


def reference_from_shared_views(
    collection_or_path,
    resolution: int | None = None,
    views: int = 8,
    seed: int = 0,
    *,
    max_objects: int | None = 256,
) -> SilhouetteReference:
    """Masks of a 3D Chairs collection straight from its images (every model has the same views).

    The ``K`` shared views are chosen by ``seed`` among the view indices every model has (within
    the collection's images, which may be the first ``max_images`` of the tree); models with fewer
    views than the most complete ones (the one cut by ``max_images``) are left out (``skipped``). Each model's
    render at a chosen view is read at full size; its mask is the alpha channel when the PNG has
    one, else ``max_c (1 - rgb_c) > WHITE_THRESHOLD`` (10/255 from white in some channel: the
    renders' background is pure white), and is resized to ``resolution`` with the images' filter
    (area / antialiased bilinear), so edges are anti-aliased. Poses are the collection's (the
    distance rescaled as in :func:`anerf.data.collections.load_collection`).

    Args:
        collection_or_path: an :class:`~anerf.data.collections.ImageCollection` of kind
            ``"chairs3d"``, or the 3D Chairs folder.
        resolution: mask size; default the collection's (for a path: the first render's size).
        views: ``K``; seed: choice of views and (beyond ``max_objects``) of models.

    Raises:
        ValueError: not a 3D Chairs collection, no view shared by all models, or fewer than 2 models.
    """
    from anerf.data.collections import CHAIRS3D_VIEW_HALF_WIDTH
    from anerf.data.parsers import CHAIRS3D_DISTANCE, CHAIRS3D_FOV_DEG, parse_chairs3d

    t0 = time.perf_counter()
    kind = getattr(collection_or_path, "kind", None)
    if kind is not None and kind != "chairs3d":
        raise ValueError(f"reference_from_shared_views needs a 3D Chairs collection, got kind {kind!r}")
    path = Path(collection_or_path.source if kind is not None else collection_or_path)
    root = path / "rendered_chairs" if (path / "rendered_chairs").is_dir() else path
    radius = CHAIRS3D_VIEW_HALF_WIDTH / math.tan(math.radians(CHAIRS3D_FOV_DEG) / 2)
    scene = parse_chairs3d(root, distance_scale=radius / CHAIRS3D_DISTANCE)
    n = len(scene) if kind is None else min(len(scene), len(collection_or_path))
    fov = float(collection_or_path.fov_x) if kind is not None else math.radians(CHAIRS3D_FOV_DEG)
    resolution = resolution or (collection_or_path.resolution if kind is not None else scene.width)
    index: dict[str, dict[int, int]] = {}
    for i in range(n):
        index.setdefault(scene.view_data["model"][i], {})[scene.view_data["view_index"][i]] = i
    most = max(len(v) for v in index.values())
    skipped = {m: f"has {len(v)} of the {most} views of the other models" for m, v in index.items() if len(v) < most}
    models = sorted(m for m in index if m not in skipped)
    common = sorted(set.intersection(*(set(index[m]) for m in models)))
    if not common:
        raise ValueError(f"{root}: no view index is shared by all {len(models)} models")
    chosen = [common[i] for i in _choose(len(common), views, seed).tolist()]
    if max_objects is not None and len(models) > max_objects:
        models = [models[i] for i in _choose(len(models), max_objects, seed + 1).tolist()]
    if len(models) < 2:
        raise ValueError(f"{root}: need at least 2 models, found {len(models)}")
    masks = torch.empty(len(models), len(chosen), resolution, resolution)
    for o, m in enumerate(models):
        full = []
        for v in chosen:
            img = scene.load_image(index[m][v])
            full.append(img[..., 3] if img.shape[-1] == 4 else ((1.0 - img).amax(-1) > WHITE_THRESHOLD).float())
        masks[o] = _area_resize(torch.stack(full), resolution)
    first = index[models[0]]
    poses = torch.stack([scene.cameras.c2w[first[v]] for v in chosen]).float()
    info = {"source": str(path), "method": "shared_views", "view_indices": chosen, "seed": seed,
            "seconds": round(time.perf_counter() - t0, 3)}
    return SilhouetteReference(poses, masks, Intrinsics.from_fov(fov, resolution, resolution), models, skipped, info)


def build_reference(collection, resolution: int | None = None, views: int = 8, seed: int = 0,
                    **kwargs) -> SilhouetteReference | None:
    """The reference a collection supports: meshes for prepared data, images for 3D Chairs, else None."""
    if collection.kind == "prepared":
        return reference_from_meshes(collection, resolution, views, seed, **kwargs)
    if collection.kind == "chairs3d":
        return reference_from_shared_views(collection, resolution, views, seed, **kwargs)
    return None


# --------------------------------------------------------------------------------- evaluation
def evaluate_silhouettes(G, reference: SilhouetteReference, n_per_view: int = 8, seed: int = 0,
                         chunk: int | None = 16384, batch: int = 16) -> dict[str, float] | None:
    """Render ``n_per_view`` fresh samples of ``G`` at each reference pose and score their silhouettes.

    Args:
        G: a generator (pass the EMA one) with ``sample_latents``, ``render``, ``resolution`` and
            ``intrinsics``; its camera must be the reference's.
        reference: the real masks.
        n_per_view: fakes per shared view (``F = n_per_view * K`` in all).
        seed: latents come from ``torch.Generator().manual_seed(seed)``, view by view.
        chunk: rays per render call; batch: images per render call.

    Returns:
        :func:`silhouette_metrics` of the fakes, or ``None`` when ``G`` renders no opacity (2D models).
    """
    h, w = reference.resolution
    if tuple(G.resolution) != (h, w):
        raise ValueError(f"generator renders {tuple(G.resolution)}, the reference masks are {(h, w)}")
    intr = getattr(G, "intrinsics", None)
    if intr is not None:
        ref = reference.intrinsics
        mine = torch.stack([ref.fx[0], ref.cx[0], ref.cy[0]]).double()
        theirs = torch.stack([intr.fx[0], intr.cx[0], intr.cy[0]]).double().cpu()
        if not torch.allclose(mine, theirs, rtol=1e-4, atol=1e-3):
            raise ValueError(f"generator intrinsics (fx, cx, cy) = {theirs.tolist()} differ from the reference's "
                             f"{mine.tolist()}")
    gen = torch.Generator().manual_seed(seed)
    opacity, views = [], []
    with torch.no_grad():
        for k in range(reference.poses.shape[0]):
            for start in range(0, n_per_view, batch):
                b = min(batch, n_per_view - start)
                zs, za = G.sample_latents(b, gen)
                c2w = reference.poses[k].to(zs.device).expand(b, 4, 4)
                op = G.render(zs, za, c2w, None, training=False, chunk=chunk).get("opacity")
                if op is None:
                    return None
                opacity.append(op.float().cpu())
                views.append(torch.full((b,), k, dtype=torch.long))
    return silhouette_metrics(torch.cat(opacity), reference.masks, torch.cat(views))
