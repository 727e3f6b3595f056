"""The multiview check of a prepared dataset (``anerf check-multiview``): random view pairs of each
object reprojected both ways with their depth (:func:`anerf.eval.multiview.reproject_pairs`), the
errors pooled and held against :class:`~anerf.eval.multiview.Thresholds`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import torch

from anerf.data.depth_views import collection_objects, load_depth_views
from anerf.eval.multiview import ReprojectionResult, Thresholds, reproject_pairs, sample_pairs

__all__ = ["check_dataset", "needs_view_dependence"]


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def check_dataset(
    dataset_dir: str | Path,
    pairs: int = 20,
    seed: int = 0,
    split: str = "train",
    thresholds: Thresholds | Mapping[str, float] | None = None,
    *,
    scene_scale: float | None = None,
    occlusion_tol: float = 0.01,
    discontinuity_tol: float = 0.05,
    max_angle_deg: float = 90.0,
    max_objects: int | None = None,
    colors: bool = True,
    interpolation: str = "quadratic",
) -> dict[str, Any]:
    """Multiview consistency of a prepared dataset (or a collection of them).

    For each object, ``pairs`` random view pairs whose optical axes are within
    ``max_angle_deg`` are drawn (a ``torch.Generator`` seeded with ``seed``), each checked both
    ways with :func:`reproject_pairs`; all points of all objects are pooled.

    Args:
        dataset_dir: a dataset folder (``transforms_{split}.json``) or a collection folder with
            ``index.json`` (``{"objects": [{"id", "path", "status"}, ...]}``; only ``"ok"`` ones).
        pairs: view pairs per object.
        seed: seed of the pair selection.
        split: which transforms file.
        thresholds: :class:`Thresholds` or a dict of its fields.
        scene_scale: overrides the datasets' own (``scene_scale`` / ``aabb`` in the json; 1.0
            when absent, right for objects normalised into the unit cube or sphere).
        occlusion_tol, discontinuity_tol, interpolation: see :func:`reproject_depth`.
        max_angle_deg: largest angle between the optical axes of a pair.
        max_objects: check at most this many objects of a collection (the first ones).
        colors: also report colour differences when the images exist.

    Returns:
        JSON-able dict with ``median_px, p95_px, median_depth_rel, p95_depth_rel,
        visible_fraction, count, pairs, objects, passed`` (pooled statistics within the thresholds and
        every object passing on its own) plus ``failed_objects``, ``thresholds``,
        ``median_color_diff``, ``skipped_objects``, ``untestable_objects`` (foreground, but no point
        testable: too thin for the discontinuity test; neither passed nor failed) and ``per_object``
        summaries. Statistics with
        no points are ``None``.
    """
    th = Thresholds.coerce(thresholds)
    root = Path(dataset_dir)
    objects, skipped = collection_objects(root)
    if max_objects is not None:
        objects = objects[:max_objects]
    gen = torch.Generator().manual_seed(int(seed))
    from anerf.data.parsers import find_transforms_file, parse_blender

    results: list[ReprojectionResult] = []
    per_object: list[dict[str, Any]] = []
    n_pairs = 0
    for obj_id, folder in objects:
        cams = parse_blender(find_transforms_file(folder, split)).cameras
        chosen = sample_pairs(cams, pairs, gen, max_angle_deg)
        if not chosen:
            per_object.append({"id": obj_id, "pairs": 0, "count": 0})
            continue
        used = sorted({i for p in chosen for i in p})
        remap = {v: k for k, v in enumerate(used)}
        views = load_depth_views(folder, split, indices=used, load_rgb=colors)
        scale = scene_scale if scene_scale is not None else (views.scene_scale or 1.0)
        res = reproject_pairs(views.depth, views.cameras, [(remap[i], remap[j]) for i, j in chosen],
                              mask=views.mask, rgb=views.rgb, scene_scale=scale,
                              occlusion_tol=occlusion_tol, discontinuity_tol=discontinuity_tol,
                              interpolation=interpolation)
        if res.color_diff is None:  # keep pooled colours only when every object has them
            colors = False
        results.append(res)
        n_pairs += len(chosen)
        summary = res.summary()
        # Foreground in view A but no A pixel lands on a continuous 2 x 2 block of B: the object is
        # thinner than the discontinuity test resolves (a stool of 1-pixel legs at 64 px). Nothing
        # about its cameras can be checked, so it neither passes nor fails. Empty depth maps
        # (num_valid 0) and points all rejected as occluded (count 0 of num_in_view > 0, the mark of
        # wrong cameras) still fail.
        untestable = res.num_valid > 0 and res.num_in_view == 0
        verdict = None if untestable else th.passed(summary["median_px"], summary["median_depth_rel"],
                                                    summary["count"], summary["visible_fraction"])
        per_object.append({"id": obj_id, "pairs": len(chosen), "scene_scale": scale, "passed": verdict,
                           "untestable": untestable,
                           **{k: _finite_or_none(v) if isinstance(v, float) else v for k, v in summary.items()}})
    if results:
        pooled = ReprojectionResult.cat(results)
        if not colors:
            pooled.color_diff = None
        s = pooled.summary()
    else:
        s = {"median_px": float("nan"), "p95_px": float("nan"), "median_depth_rel": float("nan"),
             "p95_depth_rel": float("nan"), "visible_fraction": float("nan"), "count": 0,
             "median_color_diff": None}
    # every checked object must pass on its own: a collection with one broken object is broken
    failed_objects = [o["id"] for o in per_object if o.get("passed") is False]
    untestable_objects = [o["id"] for o in per_object if o.get("untestable")]
    passed = th.passed(s["median_px"], s["median_depth_rel"], s["count"], s["visible_fraction"]) and not failed_objects
    return {
        "median_px": _finite_or_none(s["median_px"]),
        "p95_px": _finite_or_none(s["p95_px"]),
        "median_depth_rel": _finite_or_none(s["median_depth_rel"]),
        "p95_depth_rel": _finite_or_none(s["p95_depth_rel"]),
        "visible_fraction": _finite_or_none(s["visible_fraction"]),
        "count": int(s["count"]),
        "pairs": n_pairs,
        "objects": len(objects),
        "passed": passed,
        "thresholds": {"max_median_px": th.max_median_px, "max_depth_rel": th.max_depth_rel,
                       "min_visible_fraction": th.min_visible_fraction},
        "median_color_diff": _finite_or_none(s["median_color_diff"]),
        "skipped_objects": skipped,
        "failed_objects": failed_objects,
        "untestable_objects": untestable_objects,
        "per_object": per_object,
    }


def needs_view_dependence(folder: str | Path) -> bool:
    """Whether a prepared dataset needs view-dependent colour: ``False`` when its depth maps show the same
    surface point with the same colour in every view (median difference < 1/100: Lambertian renders),
    ``True`` otherwise and when it has no usable depth."""
    try:
        report = check_dataset(folder, pairs=8)
    except Exception:  # noqa: BLE001 - no usable depth: keep view dependence
        return True
    diff = report.get("median_color_diff")
    return diff is None or diff >= 0.01
