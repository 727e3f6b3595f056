"""Near-copies of training objects: closed-form distances and thresholds, and generators with known answers
(exact copies of the training masks: all near-copies; random blobs: none)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from anerf.eval.memorisation import (feature_distances, memorisation_report, near_copy_report, nearest_other,
                                     silhouette_distances)
from anerf.eval.silhouette import SilhouetteReference
from anerf.geometry import Intrinsics

H = W = 24
K = 3
O = 12


def _rectangles(seed: int = 0) -> torch.Tensor:
    """``(O, K, H, W)`` masks: object ``o`` is a rectangle of its own size at each view, roughly centred."""
    gen = torch.Generator().manual_seed(seed)
    masks = torch.zeros(O, K, H, W)
    for o in range(O):
        for k in range(K):
            h, w = (int(v) for v in torch.randint(6, 18, (2,), generator=gen))
            top, left = (H - h) // 2 + int(torch.randint(-2, 3, (1,), generator=gen)), (W - w) // 2
            masks[o, k, top:top + h, left:left + w] = 1.0
    return masks


def _reference(masks: torch.Tensor) -> SilhouetteReference:
    poses = torch.eye(4).repeat(K, 1, 1)
    poses[:, 0, 3] = torch.arange(K, dtype=torch.float32)  # K distinct poses the fake generator recognises
    return SilhouetteReference(poses, masks, Intrinsics.from_fov(math.radians(45.0), W, H),
                               [f"obj{o}" for o in range(O)])


def _colour(masks: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)``: a colour per object over white."""
    tint = torch.stack([(index % 3) / 3.0, (index % 4) / 4.0, (index % 5) / 5.0], 1)[:, :, None, None]
    m = masks[:, None]
    return m * tint + (1.0 - m)


class _FakeGenerator:
    """Renders, at reference pose ``k``, either training object ``z``'s mask (``copies``) or a random blob."""

    def __init__(self, reference: SilhouetteReference, copies: bool) -> None:
        self.reference, self.copies = reference, copies
        self.resolution = reference.resolution

    def sample_latents(self, n: int, gen: torch.Generator):
        z = torch.randint(0, O, (n, 1), generator=gen).float()
        return z, torch.rand(n, 1, generator=gen)

    def render(self, zs, za, c2w, rays, training=False, chunk=None):
        k = int(round(float(c2w[0, 0, 3])))
        idx = zs[:, 0].long()
        if self.copies:
            op = self.reference.masks[idx, k]
        else:  # a disk of radius 2 at a place drawn from the appearance code and the view
            yy, xx = torch.meshgrid(torch.arange(H).float(), torch.arange(W).float(), indexing="ij")
            cy = (za[:, 0] * 97.0 + 13.0 * k) % (H - 4) + 2
            cx = (za[:, 0] * 61.0 + 7.0 * k) % (W - 4) + 2
            op = (((yy - cy[:, None, None]) ** 2 + (xx - cx[:, None, None]) ** 2) <= 4.0).float()
        return {"rgb": _colour(op, idx), "opacity": op}


def _pixels(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, 4).flatten(1)


def test_silhouette_distance_closed_form():
    a = torch.zeros(1, 2, 8, 8)
    a[0, :, :4, :4] = 1.0  # 16 pixels at both views
    b = torch.zeros(2, 2, 8, 8)
    b[0, :, :4, :2] = 1.0  # inside a: IoU 8 / 16
    b[1, 0, :4, :4] = 1.0  # view 0 identical (IoU 1), view 1 empty (IoU 0)
    d = silhouette_distances(a, b)
    assert d.shape == (1, 2)
    assert d[0, 0] == pytest.approx(0.5)
    assert d[0, 1] == pytest.approx(0.5)
    assert silhouette_distances(b, b).diagonal().tolist() == [0.0, 0.0]


def test_feature_distance_is_mean_over_views():
    a = torch.zeros(1, 2, 2)
    b = torch.tensor([[[3.0, 4.0], [0.0, 1.0]]])  # distance 5 at view 0, 1 at view 1
    assert feature_distances(a, b).item() == pytest.approx(3.0)


def test_near_copy_threshold_is_the_percentile_of_nearest_other():
    # objects on a line at 0, 0.1, 0.3, 0.6, 1.0: nearest-other distances 0.1, 0.1, 0.2, 0.3, 0.4
    x = torch.tensor([0.0, 0.1, 0.3, 0.6, 1.0], dtype=torch.float64)
    d_real = (x[:, None] - x[None, :]).abs()
    nn, idx = nearest_other(d_real)
    assert nn.tolist() == pytest.approx([0.1, 0.1, 0.2, 0.3, 0.4])
    assert idx.tolist()[2] == 1
    samples = torch.tensor([0.05, 0.0, 0.5, 0.95], dtype=torch.float64)  # nearest 0.05, 0.0, 0.1, 0.05
    rep = near_copy_report((samples[:, None] - x[None, :]).abs(), d_real, percentile=50.0)
    assert rep["threshold"] == pytest.approx(0.2)  # the median of 0.1, 0.1, 0.2, 0.3, 0.4
    assert rep["near_copies"] == 4 and rep["near_copy_fraction"] == 1.0
    assert rep["real_below_threshold"] == pytest.approx(3 / 5)
    assert rep["sample_nearest_index"] == [0, 0, 3, 4]
    assert rep["distinct_nearest"] == 3 and rep["most_nearest"] == {"index": 0, "count": 2}
    rep5 = near_copy_report((samples[:, None] - x[None, :]).abs(), d_real)
    assert rep5["threshold"] == pytest.approx(0.1)  # 5th percentile: between the two 0.1s
    assert rep5["near_copies"] == 4  # 0.05, 0.0, 0.1 (<=), 0.05
    with pytest.raises(ValueError, match="percentile"):
        near_copy_report(d_real, d_real, percentile=100.0)
    with pytest.raises(ValueError, match="d_samples"):
        near_copy_report(d_real[:, :3], d_real)


def test_copies_of_training_masks_are_all_near_copies():
    masks = _rectangles()
    ref = _reference(masks)
    real_rgb = torch.stack([_colour(masks[o], torch.full((K,), o)) for o in range(O)])
    rep = memorisation_report(_FakeGenerator(ref, copies=True), ref, n=64, extractor=_pixels, real_rgb=real_rgb)
    sil, feats = rep["silhouette"], rep["features"]
    assert sil["threshold"] > 0.05  # distinct rectangles: the yardstick is not degenerate
    assert sil["near_copy_fraction"] == 1.0 and max(sil["sample_nearest"]) == 0.0
    assert feats["near_copy_fraction"] == 1.0 and max(feats["sample_nearest"]) == pytest.approx(0.0, abs=1e-6)
    assert rep["both"] == 1.0
    assert sil["samples"] == 64 and rep["views"] == K and rep["objects"][0] == "obj0"


def test_random_blobs_are_no_near_copies():
    masks = _rectangles()
    ref = _reference(masks)
    real_rgb = torch.stack([_colour(masks[o], torch.full((K,), o)) for o in range(O)])
    rep = memorisation_report(_FakeGenerator(ref, copies=False), ref, n=64, extractor=_pixels, real_rgb=real_rgb)
    assert rep["silhouette"]["near_copy_fraction"] == 0.0
    assert min(rep["silhouette"]["sample_nearest"]) > 0.8  # a 13-pixel disk against rectangles of 36+ pixels
    assert rep["features"]["near_copy_fraction"] == 0.0
    assert rep["both"] == 0.0
    # the real objects' own rate sits at the percentile: about 5 % of 12 objects, at least one
    assert 0 < rep["silhouette"]["real_below_threshold"] <= 0.2


def test_wrong_resolution_is_refused():
    ref = _reference(_rectangles())

    class Small(_FakeGenerator):
        resolution = (16, 16)

        def __init__(self):
            pass

    with pytest.raises(ValueError, match="reference masks"):
        memorisation_report(Small(), ref, n=4)


def test_reference_colours_match_the_prepared_views(tmp_path):
    """Re-rendered at an object's own training poses, the colours are its training images."""
    from anerf.data.collections import load_collection
    from anerf.data.prepare import PrepareOptions, procedural_sources
    from anerf.data.prepare_collection import prepare_collection
    from anerf.eval.memorisation import render_reference_colours

    options = PrepareOptions(views=4, resolution=16, sampler="chairs3d",
                             sampler_options={"radius": 2.5, "mode": "continuous"}, split=(1.0, 0.0, 0.0))
    prepare_collection(procedural_sources(2), tmp_path, options, show_progress=False)
    collection = load_collection(tmp_path, 16)
    first = load_collection(tmp_path / "chair_00000", 16)
    poses = first.poses
    ref = SilhouetteReference(poses, torch.zeros(2, len(poses), 16, 16),
                              Intrinsics.from_fov(collection.fov_x, 16, 16), ["chair_00001", "chair_00000"])
    rgb = render_reference_colours(tmp_path, ref)
    assert rgb.shape == (2, len(poses), 3, 16, 16)
    own = first.images.permute(0, 3, 1, 2).float() / 255.0
    assert (rgb[1] - own).abs().max() < 2.5 / 255  # the training images (uint8) of chair_00000
    assert (rgb[0] - own).abs().mean() > 0.01  # another chair looks different from the same poses
    with pytest.raises(ValueError, match="no manifest"):
        render_reference_colours(tmp_path, SilhouetteReference(poses, torch.zeros(1, len(poses), 16, 16),
                                                               ref.intrinsics, ["nobody"]))


def test_views_must_match_the_reference():
    from anerf.eval.memorisation import memorisation_of_views

    ref = _reference(_rectangles())
    with pytest.raises(ValueError, match="opacity must be"):
        memorisation_of_views(torch.zeros(4, K + 1, H, W), None, ref)
    with pytest.raises(ValueError, match="rgb must be"):
        memorisation_of_views(torch.zeros(4, K, H, W), None, ref, extractor=_pixels,
                              real_rgb=torch.zeros(O, K, 3, H, W))
