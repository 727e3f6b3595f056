"""Metrics of a trained generator or a fitted scene (what ``anerf eval RUN`` reports).

The models come in loaded (evaluating a run *folder* is the command layer's:
:mod:`anerf.commands.eval` loads it through :mod:`anerf.train`); nothing here imports train.

Generators (:func:`gan_metrics`): ``n`` samples at poses drawn from the generator's pose prior
against ``n`` real images, in one feature space (named in the report, since numbers compare only
within one): FID, KID (mean and std over subsets), Gaussian MMD, precision / recall; plus **3D
consistency** (:func:`generator_consistency`): each sample rendered from a pose and from the same
pose turned by ``delta_deg`` of azimuth about the target, the first view warped into the second
with the generator's own depth (:func:`anerf.eval.generator_consistency.warp_consistency`), the
masked photometric error averaged. A 2D generator (and HoloGAN, whose projection unit forms pixels
without a depth) has no depth: consistency is reported as ``None``.
**Silhouettes** (:func:`generator_silhouettes`, :mod:`anerf.eval.silhouette`): when the real
collection is posed and real masks at shared poses can be built (prepared data: ray-cast from the
meshes; 3D Chairs: its images), ``"silhouette"`` holds the five opacity / shape numbers and
``"silhouette_setup"`` the views and counts; otherwise ``"silhouette"`` is ``None`` and
``"silhouette_setup"`` says why.
**Shapes** (:mod:`anerf.eval.generator_shapes`): ``"shape"`` holds COV / MMD / 1-NNA by Chamfer distance
of meshes of the generator's identities against the collection's real meshes, beside the same numbers
for two halves of the real set; ``{"skipped": reason}`` for a generator without a density (2D GAN,
HoloGAN) or a collection that records no meshes.

Fitted scenes (:func:`fit_metrics`): PSNR / SSIM of the test renders against the test images,
and the same generative metrics between the two sets.
"""

from __future__ import annotations

import math
from typing import Any

import torch

__all__ = ["feature_extractor", "gan_metrics", "fit_metrics", "generator_consistency", "generator_silhouettes"]


def feature_extractor(name: str, weights: str | None = None):
    """The feature space ``name`` of :func:`anerf.eval.features.make_feature_extractor`; ``weights``
    for the spaces that load a weights file (``inception``, ``chairs``)."""
    from anerf.eval.features import make_feature_extractor

    return make_feature_extractor(name, weights=weights) if name in ("inception", "chairs") else make_feature_extractor(name)


def generator_consistency(G, n: int = 16, delta_deg: float = 15.0, seed: int = 0, chunk: int = 16384
                          ) -> dict[str, Any] | None:
    """Mean photometric agreement of ``n`` samples seen from two poses ``delta_deg`` apart (None for 2D models
    and for posed models that render no depth, such as HoloGAN)."""
    from anerf.eval.generator_consistency import warp_consistency
    from anerf.geometry import Cameras, look_at, pose_angles, spherical_to_cartesian

    if not hasattr(G, "pose_sampler"):
        return None
    gen = torch.Generator().manual_seed(seed)
    zs, za = G.sample_latents(n, gen)
    c2w = G.sample_poses(n, gen)
    target = torch.tensor(G.pose_sampler.target, dtype=c2w.dtype)
    az, el, r = pose_angles(c2w, target=tuple(G.pose_sampler.target))
    eye = spherical_to_cartesian(az + math.radians(delta_deg), el, r) + target
    c2w_b = look_at(eye, target.expand_as(eye), up=torch.tensor(G.pose_sampler.up, dtype=c2w.dtype))
    with torch.no_grad():
        a = G.render(zs, za, c2w, None, training=False, chunk=chunk)
        if a["depth"] is None or a["opacity"] is None:  # posed but depthless (HoloGAN): nothing to warp with
            return None
        b = G.render(zs, za, c2w_b, None, training=False, chunk=chunk)
    rep = warp_consistency(a["rgb"].permute(0, 2, 3, 1), a["depth"], Cameras(G.intrinsics, c2w),
                           b["rgb"].permute(0, 2, 3, 1), b["depth"], Cameras(G.intrinsics, c2w_b),
                           opacity_a=a["opacity"], opacity_b=b["opacity"])
    keys = ("l1", "mse", "psnr", "valid_fraction", "num_valid", "num_foreground", "median_depth_rel")
    return {"delta_deg": delta_deg, "samples": n, **{k: float(rep[k]) for k in keys}}


def generator_silhouettes(G, collection, n: int = 128, views: int = 8, seed: int = 0, chunk: int | None = 16384
                          ) -> tuple[dict[str, float] | None, dict[str, Any]]:
    """``(silhouette metrics or None, setup)``: ``n // views`` fakes at each of ``views`` shared poses.

    ``None`` (with the reason in ``setup["skipped"]``) for a 2D generator, an unposed collection, or
    a collection whose real masks at shared poses cannot be built.
    """
    from anerf.eval.silhouette import build_reference, evaluate_silhouettes

    if getattr(G, "pose_sampler", None) is None:
        return None, {"skipped": "the generator renders no opacity (2D model)"}
    if collection.poses is None:
        return None, {"skipped": f"the {collection.kind} collection has no camera poses"}
    try:
        reference = build_reference(collection, collection.resolution, views, seed)
        if reference is None:
            return None, {"skipped": f"no shared-view masks for a {collection.kind} collection"}
        per_view = max(2, n // reference.poses.shape[0])
        metrics = evaluate_silhouettes(G, reference, per_view, seed=seed, chunk=chunk)
    except (ValueError, OSError) as exc:  # DatasetError is a ValueError
        return None, {"skipped": str(exc)}
    if metrics is None:
        return None, {"skipped": "the generator renders no opacity (HoloGAN: pixels from a projection unit)"}
    return metrics, {**reference.setup(), "fakes_per_view": per_view, "fakes": per_view * reference.poses.shape[0]}


def gan_metrics(G, collection, *, features: str = "random-conv", n: int = 256, weights: str | None = None,
                seed: int = 0, chunk: int | None = 16384, shapes: int = 64,
                shape_resolution: int = 64) -> dict[str, Any]:
    """Generative metrics of ``n`` samples of ``G`` against ``min(n, len(collection))`` real images
    of a :class:`~anerf.data.collections.ImageCollection`, plus 3D consistency, silhouettes and the
    shape metrics of ``shapes`` identities meshed at ``shape_resolution`` cells
    (:func:`anerf.eval.generator_shapes.generator_shape_metrics`; ``shapes = 0``: skipped)."""
    from anerf.eval.gan_metrics import generation_metrics

    gen = torch.Generator().manual_seed(seed)
    n_real = min(n, len(collection))
    real_imgs = (collection.batch(torch.randperm(len(collection), generator=gen)[:n_real]) + 1.0) * 0.5
    fakes = []
    with torch.no_grad():
        for start in range(0, n, 16):
            b = min(16, n - start)
            zs, za = G.sample_latents(b, gen)
            fakes.append(G.render(zs, za, G.sample_poses(b, gen), None, training=False,
                                  chunk=chunk)["rgb"].clamp(0, 1))
    fx = feature_extractor(features, weights)
    res = generation_metrics(fx(real_imgs), fx(torch.cat(fakes)), feature_space=features,
                             # subsets of half the samples when there are fewer than 2000: with subsets as
                             # large as the sets every subset is the whole set and the KID std is 0
                             kid_subset_size=min(1000, max(2, min(n_real, n) // 2)),
                             generator=torch.Generator().manual_seed(seed))
    res["consistency"] = generator_consistency(G, n=min(n, 16), seed=seed, chunk=chunk)
    res["silhouette"], res["silhouette_setup"] = generator_silhouettes(G, collection, n=min(n, 128), seed=seed,
                                                                       chunk=chunk)
    if shapes > 0:
        from anerf.eval.generator_shapes import generator_shape_metrics

        res["shape"] = generator_shape_metrics(G, collection, n=shapes, resolution=shape_resolution, seed=seed)
    else:
        res["shape"] = {"skipped": "not asked for (0 shapes)"}
    return res


def fit_metrics(rgb: torch.Tensor, target: torch.Tensor, *, features: str = "random-conv",
                weights: str | None = None, seed: int = 0) -> dict[str, Any]:
    """PSNR (and SSIM from 11 px on) of renders ``rgb`` against ``target`` ``(B, H, W, 3)`` in
    ``[0, 1]``; with at least 4 views also the generative metrics between the two sets."""
    from anerf.eval.gan_metrics import generation_metrics
    from anerf.eval.metrics import psnr, ssim

    res: dict[str, Any] = {"psnr": float(psnr(rgb, target).mean())}
    if min(rgb.shape[1:3]) >= 11:
        res["ssim"] = float(ssim(rgb, target).mean())
    if len(rgb) >= 4:
        fx = feature_extractor(features, weights)
        res.update(generation_metrics(fx(target.permute(0, 3, 1, 2)), fx(rgb.permute(0, 3, 1, 2)),
                                      feature_space=features, kid_subset_size=len(rgb),
                                      generator=torch.Generator().manual_seed(seed)))
    return res
