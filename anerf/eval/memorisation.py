"""Memorisation: how many of a generator's samples are near-copies of a training object?

With a few dozen training objects a generator can learn to reproduce them. Each sample is compared
with every training object at ``K`` camera poses the objects share (a
:class:`~anerf.eval.silhouette.SilhouetteReference`: the real masks ray-cast from the meshes), by
two distances:

* **silhouette distance**: ``1 - `` the mean over the ``K`` views of the IoU of the two
  silhouettes (opacity / mask coverage ``> 0.5``), in ``[0, 1]``;
* **feature distance**: the mean over the ``K`` views of the Euclidean distance between the two
  images' features (a :class:`~anerf.eval.feature_extractor.FeatureExtractor`, e.g. ``chairs``),
  the real objects' images rendered at the shared poses as the training images were.

The yardstick is the same distance from each real object to its nearest *other* real object. A
sample is a **near-copy** when the distance to its nearest training object is at most the
``percentile``-th percentile of those real nearest-other distances (5 by default: the sample is
as close to a training object as only the closest 5 % of real pairs are to each other). A
generator that copies its training objects scores 100 %; one that draws new objects of the real
distribution scores about ``percentile`` % (a new real object is as close to the set as a real
object is to the others); one that draws something else scores near 0.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import torch

from anerf.eval.silhouette import SILHOUETTE_THRESHOLD, SilhouetteReference, silhouette_iou

__all__ = [
    "DEFAULT_PERCENTILE",
    "silhouette_distances",
    "feature_distances",
    "nearest_other",
    "near_copy_report",
    "render_at_views",
    "view_features",
    "render_reference_colours",
    "memorisation_of_views",
    "memorisation_report",
]

#: The near-copy threshold: this percentile of the real objects' nearest-other distances.
DEFAULT_PERCENTILE = 5.0


def _check_views(a: torch.Tensor, b: torch.Tensor, what: str, dims: int) -> None:
    if a.dim() != dims or b.dim() != dims:
        raise ValueError(f"{what} must be {dims}-dimensional, got {tuple(a.shape)} and {tuple(b.shape)}")
    if a.shape[1:] != b.shape[1:]:
        raise ValueError(f"{what}: the two sets differ in views or size: {tuple(a.shape)} vs {tuple(b.shape)}")


def silhouette_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``1 -`` mean IoU over shared views of the silhouettes of ``a`` and ``b``.

    Args:
        a: ``(S, K, H, W)`` opacity / coverage in ``[0, 1]`` at ``K`` shared views.
        b: ``(O, K, H, W)`` the same for the other set.

    Returns:
        ``(S, O)`` float64 in ``[0, 1]``; 0 for identical silhouettes at every view.
    """
    _check_views(a, b, "silhouette sets", 4)
    sa, sb = a.detach().cpu() > SILHOUETTE_THRESHOLD, b.detach().cpu() > SILHOUETTE_THRESHOLD
    iou = sum(silhouette_iou(sa[:, k], sb[:, k]) for k in range(a.shape[1])) / a.shape[1]
    return (1.0 - iou).clamp_min(0.0)


def feature_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean over shared views of the Euclidean distance between features.

    Args:
        a: ``(S, K, D)`` features of ``S`` objects at ``K`` shared views; b: ``(O, K, D)``.

    Returns:
        ``(S, O)`` float64.
    """
    _check_views(a, b, "feature sets", 3)
    a, b = a.detach().cpu().double(), b.detach().cpu().double()
    return torch.cdist(a.transpose(0, 1), b.transpose(0, 1)).mean(0)  # (K, S, O) -> (S, O)


def nearest_other(d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(distance, index)`` of each object's nearest *other* object in a square ``(O, O)`` distance
    matrix (the diagonal left out); ``O >= 2``."""
    if d.dim() != 2 or d.shape[0] != d.shape[1] or d.shape[0] < 2:
        raise ValueError(f"need a square (O, O) distance matrix with O >= 2, got {tuple(d.shape)}")
    d = d.clone().double()
    d.fill_diagonal_(math.inf)
    return d.min(1)


def _quantiles(x: torch.Tensor) -> dict[str, float]:
    q = torch.quantile(x.double(), torch.tensor([0.05, 0.25, 0.5, 0.75, 0.95], dtype=torch.float64))
    return {f"p{p}": float(v) for p, v in zip((5, 25, 50, 75, 95), q)}


def near_copy_report(d_samples: torch.Tensor, d_real: torch.Tensor, percentile: float = DEFAULT_PERCENTILE
                     ) -> dict[str, Any]:
    """Near-copies among samples, from their distances to the training objects.

    Args:
        d_samples: ``(S, O)`` distance of each sample to each training object.
        d_real: ``(O, O)`` distances among the training objects (the same measure).
        percentile: the threshold is this percentile (``0 < p < 100``) of the real objects'
            nearest-other distances (linear interpolation between order statistics).

    Returns:
        ``threshold``, ``near_copy_fraction`` (samples whose nearest distance is ``<= threshold``),
        ``real_below_threshold`` (the same fraction for the real objects' nearest-other distances:
        the level of a generator of new objects), the per-sample nearest distance and object index,
        the real nearest-other distances, their quantiles, and how many distinct objects are some
        sample's nearest (``distinct_nearest``; ``most_nearest``: the object most often nearest
        and its count).
    """
    if not 0.0 < percentile < 100.0:
        raise ValueError(f"percentile must lie in (0, 100), got {percentile}")
    if d_samples.dim() != 2 or d_samples.shape[1] != d_real.shape[0] or d_samples.shape[0] < 1:
        raise ValueError(f"d_samples must be (S >= 1, {d_real.shape[0]}) for {d_real.shape[0]} real objects, "
                         f"got {tuple(d_samples.shape)}")
    real_nn, real_idx = nearest_other(d_real)
    threshold = float(torch.quantile(real_nn, percentile / 100.0))
    best, idx = d_samples.double().min(1)
    counts = torch.bincount(idx, minlength=d_real.shape[0])
    return {
        "percentile": float(percentile), "threshold": threshold, "samples": int(best.numel()),
        "objects": int(d_real.shape[0]),
        "near_copies": int((best <= threshold).sum()), "near_copy_fraction": float((best <= threshold).double().mean()),
        "real_below_threshold": float((real_nn <= threshold).double().mean()),
        "sample_nearest": best.tolist(), "sample_nearest_index": idx.tolist(),
        "real_nearest_other": real_nn.tolist(), "real_nearest_other_index": real_idx.tolist(),
        "sample_quantiles": _quantiles(best), "real_quantiles": _quantiles(real_nn),
        "distinct_nearest": int((counts > 0).sum()),
        "most_nearest": {"index": int(counts.argmax()), "count": int(counts.max())},
    }


def render_at_views(G, poses: torch.Tensor, n: int, seed: int = 0, chunk: int | None = 16384, batch: int = 16
                    ) -> dict[str, torch.Tensor | None]:
    """``n`` samples of ``G`` (latents from ``torch.Generator().manual_seed(seed)``), each rendered at every
    one of the ``K`` poses ``(K, 4, 4)``: ``opacity (n, K, H, W)`` (None for a generator without it) and
    ``rgb (n, K, 3, H, W)`` in ``[0, 1]``."""
    zs, za = G.sample_latents(n, torch.Generator().manual_seed(seed))
    rgb, opacity = [], []
    with torch.no_grad():
        for k in range(poses.shape[0]):
            rk, ok = [], []
            for start in range(0, n, batch):
                b = min(batch, n - start)
                out = G.render(zs[start:start + b], za[start:start + b], poses[k].to(zs.device).expand(b, 4, 4),
                               None, training=False, chunk=chunk)
                rk.append(out["rgb"].float().clamp(0, 1).cpu())
                if out.get("opacity") is not None:
                    ok.append(out["opacity"].float().cpu())
            rgb.append(torch.cat(rk))
            opacity.append(torch.cat(ok) if ok else None)
    return {"rgb": torch.stack(rgb, 1),
            "opacity": None if any(o is None for o in opacity) else torch.stack(opacity, 1)}


def view_features(extractor: Callable[[torch.Tensor], torch.Tensor], rgb: torch.Tensor) -> torch.Tensor:
    """Features of images at shared views: ``(S, K, 3, H, W)`` in ``[0, 1]`` -> ``(S, K, D)``."""
    if rgb.dim() != 5 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (S, K, 3, H, W), got {tuple(rgb.shape)}")
    s, k = rgb.shape[:2]
    return extractor(rgb.reshape(s * k, *rgb.shape[2:])).detach().cpu().reshape(s, k, -1)


def render_reference_colours(root, reference: SilhouetteReference) -> torch.Tensor:
    """The colour images of a reference's objects at its shared poses, rendered from the meshes of the
    prepared collection ``root`` as ``anerf prepare`` renders its views (pyrender, the fixed world lights,
    transparent background composited over white, as :func:`anerf.data.collections.load_collection` does).

    Returns:
        ``(O, K, 3, H, W)`` float32 in ``[0, 1]``, objects in ``reference.objects`` order.

    Raises:
        ValueError: an object of the reference whose mesh cannot be rebuilt, or a collection whose
            objects were prepared with another lighting or with random lights.
    """
    import json
    from pathlib import Path

    from anerf.data.object_meshes import object_folders, rebuild_object_mesh
    from anerf.data.render import MeshRenderer
    from anerf.geometry import Cameras

    root = Path(root)
    manifests = {}
    for folder in object_folders(root):
        if (folder / "manifest.json").is_file():
            m = json.loads((folder / "manifest.json").read_text())
            manifests[m.get("object_id", folder.name)] = m
    h, w = reference.resolution
    cams = Cameras(reference.intrinsics, reference.poses.float())  # batch-1 intrinsics serve every pose
    out = torch.empty(len(reference.objects), reference.poses.shape[0], 3, h, w)
    with MeshRenderer(w, h, background="transparent", lighting="fixed") as renderer:
        for o, oid in enumerate(reference.objects):
            manifest = manifests.get(oid)
            if manifest is None:
                raise ValueError(f"{root}: no manifest.json for object {oid!r}")
            options = manifest.get("options") or {}
            if options.get("random_lighting") or options.get("lighting", "fixed") != "fixed":
                raise ValueError(f"{root}: object {oid!r} was prepared with lighting {options.get('lighting')!r}"
                                 f"{' (random lights)' if options.get('random_lighting') else ''}; "
                                 "only the fixed world lights are re-rendered")
            mesh = rebuild_object_mesh(manifest, root)
            if isinstance(mesh, str):
                raise ValueError(f"{root}: object {oid!r}: {mesh}")
            renderer.set_mesh(mesh)
            rgba = renderer.render(cams).rgba.float()
            alpha = rgba[..., 3:]
            rgb = rgba[..., :3] + (1.0 - alpha)  # premultiplied colour over white
            out[o] = rgb.clamp(0, 1).permute(0, 3, 1, 2)
    return out


def memorisation_of_views(opacity: torch.Tensor, rgb: torch.Tensor | None, reference: SilhouetteReference, *,
                          extractor: Callable[[torch.Tensor], torch.Tensor] | None = None,
                          real_rgb: torch.Tensor | None = None, percentile: float = DEFAULT_PERCENTILE
                          ) -> dict[str, Any]:
    """Near-copies among samples already rendered at the reference's poses (module docstring): by
    silhouettes, and with an ``extractor`` and the real objects' colours ``real_rgb (O, K, 3, H, W)`` at
    the shared views, by features.

    Args:
        opacity: ``(S, K, H, W)`` the samples' opacity at the ``K`` reference poses.
        rgb: ``(S, K, 3, H, W)`` their colours in ``[0, 1]`` (needed with an ``extractor``).

    Returns:
        ``{"silhouette": near_copy_report, "features": near_copy_report or None, "both": fraction of
        samples that are near-copies by both measures (of the same object or not) or None, "objects": ids,
        "views": K, "samples": S}``.
    """
    if opacity.dim() != 4 or opacity.shape[1:] != reference.masks.shape[1:]:
        raise ValueError(f"opacity must be (S, {', '.join(map(str, reference.masks.shape[1:]))}) at the reference's "
                         f"views, got {tuple(opacity.shape)}")
    sil = near_copy_report(silhouette_distances(opacity, reference.masks),
                           silhouette_distances(reference.masks, reference.masks), percentile)
    feats = None
    if extractor is not None:
        if real_rgb is None or real_rgb.shape[:2] != reference.masks.shape[:2]:
            raise ValueError(f"real_rgb must be (O, K, 3, H, W) for the reference's {tuple(reference.masks.shape[:2])} "
                             "objects and views")
        if rgb is None or rgb.shape[:2] != opacity.shape[:2]:
            raise ValueError("rgb must be (S, K, 3, H, W), the samples' colours at the opacity's views")
        fr, fs = view_features(extractor, real_rgb), view_features(extractor, rgb)
        feats = near_copy_report(feature_distances(fs, fr), feature_distances(fr, fr), percentile)
    both = None
    if feats is not None:
        a = torch.tensor(sil["sample_nearest"]) <= sil["threshold"]
        b = torch.tensor(feats["sample_nearest"]) <= feats["threshold"]
        both = float((a & b).double().mean())
    return {"silhouette": sil, "features": feats, "both": both, "objects": list(reference.objects),
            "views": int(reference.poses.shape[0]), "samples": int(opacity.shape[0])}


def memorisation_report(G, reference: SilhouetteReference, *, n: int = 64, seed: int = 0,
                        chunk: int | None = 16384, extractor: Callable[[torch.Tensor], torch.Tensor] | None = None,
                        real_rgb: torch.Tensor | None = None, percentile: float = DEFAULT_PERCENTILE
                        ) -> dict[str, Any]:
    """:func:`memorisation_of_views` of ``n`` samples of ``G`` rendered at the reference's poses
    (:func:`render_at_views` with ``seed``)."""
    h, w = reference.resolution
    if tuple(G.resolution) != (h, w):
        raise ValueError(f"generator renders {tuple(G.resolution)}, the reference masks are {(h, w)}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    views = render_at_views(G, reference.poses, n, seed=seed, chunk=chunk)
    if views["opacity"] is None:
        raise ValueError("the generator renders no opacity: its silhouettes cannot be compared")
    return memorisation_of_views(views["opacity"], views["rgb"], reference, extractor=extractor, real_rgb=real_rgb,
                                 percentile=percentile)
