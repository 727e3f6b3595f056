"""Silhouette metrics: hand-made masks with known IoUs, the mesh reference against the stored masks,
the shared-view reference of a 3D Chairs tree, and a generator with a known silhouette."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.eval.silhouette import (
    SilhouetteReference,
    real_coverage,
    reference_from_meshes,
    reference_from_shared_views,
    silhouette_iou,
    silhouette_metrics,
)
from anerf.geometry import Intrinsics

KEYS = {"fake_semi_transparent", "real_semi_transparent", "fake_nn_iou", "real_nn_iou", "coverage"}


def square(top: int, left: int, size: int, hw: int = 8, value: float = 1.0) -> torch.Tensor:
    m = torch.zeros(hw, hw)
    m[top:top + size, left:left + size] = value
    return m


# ------------------------------------------------------------------------------- pure metrics
def test_iou_of_overlapping_squares_and_of_empty_silhouettes():
    a = square(0, 0, 4) > 0.5  # 16 px
    b = square(2, 2, 4) > 0.5  # 16 px, overlap rows 2-3 x cols 2-3 = 4 px, union 16 + 16 - 4 = 28
    c = square(0, 2, 4) > 0.5  # overlap with a: 4 rows x 2 cols = 8, union 24
    empty = torch.zeros(8, 8, dtype=torch.bool)
    iou = silhouette_iou(torch.stack([a, empty]), torch.stack([a, b, c, empty]))
    expected = torch.tensor([[1.0, 4 / 28, 8 / 24, 0.0],
                             [0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)  # empty vs empty: identical
    assert torch.allclose(iou, expected)


def test_semi_transparent_fractions():
    fake = torch.zeros(2, 8, 8)
    # 0.05 and 0.95 themselves are not inside the open band; 0.06, 0.5, 0.94 are
    fake[0, 0, :5] = torch.tensor([0.05, 0.06, 0.5, 0.94, 0.95])
    fake[1, 3, 3] = 0.3
    real = torch.zeros(2, 1, 8, 8)
    real[0, 0] = square(0, 0, 4)
    real[1, 0] = square(4, 4, 4)
    real[1, 0, 3, 4:8] = 0.25  # an anti-aliased edge of 4 px
    out = silhouette_metrics(fake, real, torch.zeros(2, dtype=torch.long))
    assert set(out) == KEYS
    assert out["fake_semi_transparent"] == pytest.approx(4 / 128)
    assert out["real_semi_transparent"] == pytest.approx(4 / 128)


def test_fake_nn_iou_uses_the_closest_real_of_the_same_view():
    # K = 2 views, O = 2 objects; view 0: objects are a and b; view 1: c and a
    a, b, c = square(0, 0, 4), square(2, 2, 4), square(0, 2, 4)
    real = torch.stack([torch.stack([a, c]), torch.stack([b, a])])  # (O=2, K=2, 8, 8)
    fakes = torch.stack([a, a, b])
    views = torch.tensor([0, 1, 1])
    out = silhouette_metrics(fakes, real, views)
    # fake 0 at view 0: best of IoU(a, a) = 1 and IoU(a, b) = 4/28 -> 1
    # fake 1 at view 1: IoU(a, c) = 8/24, IoU(a, a) = 1 -> 1
    # fake 2 at view 1: IoU(b, c) = 4 rows 2-3 x cols 2-5 ... b rows 2-5 cols 2-5, c rows 0-3 cols 2-5: 8 / 24;
    #                   IoU(b, a) = 4/28 -> 8/24
    assert out["fake_nn_iou"] == pytest.approx((1 + 1 + 8 / 24) / 3)


def test_real_nn_iou_leaves_the_object_itself_out():
    a, b = square(0, 0, 4), square(2, 2, 4)
    real = torch.stack([a, a, b])[:, None]  # (O=3, K=1)
    out = silhouette_metrics(a[None], real, torch.zeros(1, dtype=torch.long))
    # object 0's nearest other is object 1 (identical, 1), object 1's is object 0, object 2's is a (4/28);
    # including itself every object would score 1
    assert out["real_nn_iou"] == pytest.approx((1 + 1 + 4 / 28) / 3)


def test_coverage_counts_objects_nearest_to_some_fake():
    quads = [square(0, 0, 4), square(0, 4, 4), square(4, 0, 4), square(4, 4, 4)]
    real = torch.stack(quads)[:, None]  # (O=4, K=1): disjoint silhouettes
    near0 = square(0, 0, 3)  # inside quadrant 0 only
    fakes = torch.stack([quads[0], near0, quads[2], torch.zeros(8, 8)])  # the empty one has IoU 0 with all
    out = silhouette_metrics(fakes, real, torch.zeros(4, dtype=torch.long))
    assert out["coverage"] == pytest.approx(2 / 4)  # objects 0 and 2; the empty fake covers nothing
    assert out["fake_nn_iou"] == pytest.approx((1 + 9 / 16 + 1 + 0) / 4)
    assert out["real_nn_iou"] == 0.0


def test_real_coverage_of_a_hub_and_of_two_lone_objects():
    # three bars of a 4 x 4 image: A = rows 0-1, B = rows 2-3, C = rows 0-3; IoU(A, C) = IoU(B, C) = 1/2,
    # IoU(A, B) = 0. A's and B's nearest other object is C (the hub); C's is A (tie, lowest index).
    a, b, c = torch.zeros(4, 4), torch.zeros(4, 4), torch.ones(4, 4)
    a[:2], b[2:] = 1.0, 1.0
    real = torch.stack([a, b, c])[:, None]  # (O=3, K=1)
    out = real_coverage(real, fakes_per_view=3, repeats=2)
    assert out["coverage"] == pytest.approx(2 / 3) and out["coverage_std"] == 0.0  # C and A, never B
    # one stand-in per view: covers C (drawn A or B) or A (drawn C), one object each time
    assert real_coverage(real, fakes_per_view=1, repeats=20)["coverage"] == pytest.approx(1 / 3)
    # two overlapping objects are each other's nearest: both covered when both are drawn; two disjoint
    # ones have no nearest object (IoU 0), as a fake with no overlap covers nothing in silhouette_metrics
    assert real_coverage(torch.stack([a, c])[:, None], fakes_per_view=2)["coverage"] == 1.0
    assert real_coverage(torch.stack([a, b])[:, None], fakes_per_view=2)["coverage"] == 0.0
    with pytest.raises(ValueError, match="fakes_per_view"):
        real_coverage(real, fakes_per_view=4)


def test_every_fake_at_every_view_equals_explicit_views():
    g = torch.Generator().manual_seed(0)
    real = (torch.rand(3, 2, 8, 8, generator=g) > 0.5).float()
    fakes = torch.rand(4, 2, 8, 8, generator=g)
    a = silhouette_metrics(fakes, real)
    b = silhouette_metrics(fakes.reshape(8, 8, 8), real, torch.tensor([0, 1] * 4))
    assert a == b
    with pytest.raises(ValueError, match="at least 2 real objects"):
        silhouette_metrics(fakes, real[:1])
    with pytest.raises(ValueError, match="views"):
        silhouette_metrics(fakes[:, 0], real, torch.tensor([0, 1, 2, 0]))


# ------------------------------------------------------------------------ reference from meshes
@pytest.fixture(scope="module")
def prepared(tmp_path_factory) -> Path:
    """Two procedural chairs and an off-centre box mesh file, 4 views each at 32 px."""
    import trimesh

    from anerf.data.prepare import PrepareOptions, find_mesh_sources, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    tmp = tmp_path_factory.mktemp("silhouette")
    (tmp / "meshes").mkdir()
    box = trimesh.creation.box(extents=(3.0, 1.0, 2.0))
    box.apply_translation((5.0, -2.0, 1.0))  # the normalisation has work to do
    box.export(tmp / "meshes" / "box.ply")
    sources = procedural_sources(2) + find_mesh_sources(tmp / "meshes")
    out = tmp / "data"
    prepare_collection(sources, out, PrepareOptions(views=4, resolution=32, sampler="chairs3d",
                                                    sampler_options={"radius": 2.5, "mode": "continuous"}),
                       show_progress=False)
    assert len(json.loads((out / "index.json").read_text())["objects"]) == 3
    return out


def _stored_views(root: Path):
    """``(object index, pose (4, 4), stored mask (H, W) bool, stored alpha (H, W))`` of every train view."""
    from anerf.data.parsers import parse_blender

    folders = [root / o["path"] for o in json.loads((root / "index.json").read_text())["objects"]]
    views = []
    for i, folder in enumerate(folders):
        scene = parse_blender(folder / "transforms_train.json")
        frames = json.loads((folder / "transforms_train.json").read_text())["frames"]
        alpha = scene.load_images()[..., 3]
        for j, frame in enumerate(frames):
            mask = np.array(Image.open(folder / frame["mask_path"])) > 127
            views.append((i, scene.cameras.c2w[j].float(), torch.from_numpy(mask), alpha[j]))
    return views


def test_mesh_reference_matches_the_stored_masks_of_real_views(prepared):
    from anerf.data.collections import load_collection

    collection = load_collection(prepared, 32)
    stored = _stored_views(prepared)
    n = len(stored)
    assert n == len(collection) >= 6
    # every pooled real pose: each shared pose is one object's real view
    exact = reference_from_meshes(collection, 32, views=n, seed=0, supersample=1)
    soft = reference_from_meshes(collection, 32, views=n, seed=0)  # supersampled, anti-aliased
    assert exact.masks.shape == (3, n, 32, 32) and not exact.skipped
    intr = Intrinsics.from_fov(collection.fov_x, 32, 32)
    for ref in (exact, soft):
        assert torch.equal(ref.intrinsics.fx, intr.fx) and torch.equal(ref.intrinsics.cx, intr.cx)
    msaa = any(bool(((v[3] > 0.01) & (v[3] < 0.99)).any()) for v in stored)
    checked = 0
    for k in range(n):
        obj, _, mask, alpha = next(v for v in stored if torch.allclose(v[1], exact.poses[k], atol=1e-5))
        iou = float(silhouette_iou(exact.masks[obj, k][None] > 0.5, mask[None]))
        assert iou > 0.95, (k, obj, iou)  # the mesh frame is the poses' world frame (the pixel centres agree)
        # the anti-aliased mask is the coverage that pyrender's 4x MSAA alpha estimates (thin parts at
        # 32 px differ by a few samples); OSMesa has no MSAA: its alpha is the hit mask, nothing to compare
        s = soft.masks[obj, k]
        if msaa:
            assert float(torch.minimum(s, alpha).sum() / torch.maximum(s, alpha).sum()) > 0.85
            assert float((s - alpha).abs().mean()) < 0.03
        others = [o for o in range(3) if o != obj]
        assert max(float(silhouette_iou(exact.masks[o, k][None] > 0.5, mask[None])) for o in others) < iou
        checked += 1
    assert checked == n
    edge = (soft.masks > 0.05) & (soft.masks < 0.95)
    assert 0.0 < float(edge.float().mean()) < 0.2  # anti-aliased edges, not fog
    # the same reference from the folder (poses from the transforms, the stored size)
    from_path = reference_from_meshes(prepared, views=n, seed=0, supersample=1)
    assert torch.allclose(from_path.poses, exact.poses) and torch.equal(from_path.masks, exact.masks)
    # deterministic by seed, and another seed picks other poses
    assert torch.equal(reference_from_meshes(collection, 32, views=3, seed=1, supersample=1).poses,
                       reference_from_meshes(collection, 32, views=3, seed=1, supersample=1).poses)


def test_objects_whose_mesh_cannot_be_rebuilt_are_skipped(prepared, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(prepared, data)
    box = next(p for p in data.iterdir() if (p / "manifest.json").is_file()
               and json.loads((p / "manifest.json").read_text())["source"]["kind"] == "file")
    manifest = json.loads((box / "manifest.json").read_text())
    manifest["source"]["path"] = str(tmp_path / "gone.ply")
    (box / "manifest.json").write_text(json.dumps(manifest))
    ref = reference_from_meshes(data, 32, views=2, seed=0, supersample=1)
    assert ref.masks.shape[0] == 2 and ref.objects == ["chair_00000", "chair_00001"]
    assert "gone.ply" in ref.skipped[box.name] and "not found" in ref.skipped[box.name]
    chair = data / "chair_00001" / "manifest.json"
    manifest = json.loads(chair.read_text())
    del manifest["generator"]
    chair.write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="only 1 object meshes could be rebuilt"):
        reference_from_meshes(data, 32, views=2, seed=0, supersample=1)


# ------------------------------------------------------------------ reference from shared views
def _chairs_tree(root: Path) -> Path:
    """3 models at 40 px: views 0, 1, 40 (model c lacks view 1); a dark 8 x 8 square per model."""
    names = {0: "image_000_p020_t000_r096.png", 1: "image_001_p020_t011_r096.png",
             40: "image_040_p030_t135_r096.png"}
    tops = {"a": 8, "b": 16, "c": 24}
    for model, top in tops.items():
        renders = root / "rendered_chairs" / model / "renders"
        renders.mkdir(parents=True)
        for v, name in names.items():
            if model == "c" and v == 1:
                continue
            img = np.full((40, 40, 3), 255, np.uint8)
            img[top:top + 8, 4 + v % 7:12 + v % 7] = (40, 200, 250)  # one channel far from white is enough
            Image.fromarray(img).save(renders / name)
    return root


def test_shared_view_reference_reads_masks_from_white_background(tmp_path):
    from anerf.data.collections import load_collection

    collection = load_collection(_chairs_tree(tmp_path), 20)
    ref = reference_from_shared_views(collection, views=8, seed=0)
    assert ref.objects == ["a", "b"] and "2 of the 3 views" in ref.skipped["c"]  # c lacks view 1
    assert ref.info["view_indices"] == [0, 1, 40] and ref.masks.shape == (2, 3, 20, 20)
    # 40 -> 20 px area filter: the 8 px square at an even offset is 4 x 4 full pixels; view 40 is
    # shifted by 40 % 7 = 5 px, so its columns straddle pixels: 3 full columns and 2 half ones
    expected0 = torch.zeros(20, 20)
    expected0[4:8, 2:6] = 1.0
    assert torch.equal(ref.masks[0, 0], expected0)
    assert torch.equal(ref.masks[0, 2, 5], torch.tensor([0.0] * 4 + [0.5, 1, 1, 1, 0.5] + [0.0] * 11))
    assert torch.equal(ref.masks[1, 1, 9], torch.tensor([0.0] * 2 + [0.5, 1, 1, 1, 0.5] + [0.0] * 13))  # offset 1
    # poses: the collection's own (model a's renders come first)
    assert torch.allclose(ref.poses, collection.poses[:3])
    assert torch.allclose(ref.intrinsics.fx, Intrinsics.from_fov(collection.fov_x, 20, 20).fx)
    out = silhouette_metrics(ref.masks[0], ref.masks, torch.tensor([0, 1, 2]))
    assert out["fake_nn_iou"] == 1.0 and out["coverage"] == 0.5 and out["real_nn_iou"] == 0.0
    # views 1 and 40 have two half columns of 4 px per model
    assert out["real_semi_transparent"] == pytest.approx(2 * 2 * 8 / (2 * 3 * 400))
    assert reference_from_shared_views(collection, views=2, seed=0).info["view_indices"] == \
        reference_from_shared_views(tmp_path, 20, views=2, seed=0).info["view_indices"]


# ------------------------------------------------------------------------- generator evaluation
class SquareGenerator:
    """Renders an opaque 4 x 4 square with a one-pixel 0.5-opacity ring around it, at every pose."""

    def __init__(self, intrinsics: Intrinsics, opacity: bool = True) -> None:
        self.intrinsics, self.opacity = intrinsics, opacity
        self.poses_seen: list[torch.Tensor] = []
        self.pose_sampler = object()  # a 3D generator for generator_silhouettes

    @property
    def resolution(self) -> tuple[int, int]:
        return self.intrinsics.height, self.intrinsics.width

    def sample_latents(self, n: int, generator: torch.Generator):
        z = torch.randn(n, 3, generator=generator)
        return z[:, :2], z[:, 2:]

    def render(self, z_shape, z_app, c2w, grid=None, *, training=True, chunk=None):
        assert grid is None and not training
        self.poses_seen.append(c2w.clone())
        b = c2w.shape[0]
        h, w = self.resolution
        op = torch.zeros(b, h, w)
        op[:, 5:11, 5:11] = 0.5
        op[:, 6:10, 6:10] = 1.0
        return {"rgb": op[:, None].expand(b, 3, h, w), "opacity": op if self.opacity else None}


def _square_reference(k: int = 2) -> SilhouetteReference:
    intr = Intrinsics.from_fov(math.radians(50.0), 16, 16)
    same = torch.zeros(16, 16)
    same[6:10, 6:10] = 1.0  # the fake's silhouette exactly
    shifted = torch.zeros(16, 16)
    shifted[6:10, 8:12] = 1.0  # 2 columns right: IoU 8 / 24 with the fake
    shifted[6:10, 12] = 0.25  # an anti-aliased edge (4 px, outside the > 0.5 silhouette)
    masks = torch.stack([same, shifted])[:, None].expand(2, k, 16, 16).clone()
    poses = torch.eye(4).expand(k, 4, 4).clone()
    poses[:, 2, 3] = torch.arange(k, dtype=torch.float32) - 3.0
    return SilhouetteReference(poses, masks, intr, ["same", "shifted"])


def test_evaluate_silhouettes_of_a_known_generator():
    from anerf.eval.silhouette import evaluate_silhouettes

    ref = _square_reference(k=2)
    G = SquareGenerator(ref.intrinsics)
    out = evaluate_silhouettes(G, ref, n_per_view=3, seed=0, batch=2)
    assert set(out) == KEYS
    assert out["fake_semi_transparent"] == pytest.approx(20 / 256)  # the ring: 6 x 6 - 4 x 4 pixels
    assert out["real_semi_transparent"] == pytest.approx(4 / (2 * 256))  # object 1's edge, over both objects
    assert out["fake_nn_iou"] == 1.0  # nearest: the identical square
    assert out["real_nn_iou"] == pytest.approx(8 / 24)  # each object's only other one
    assert out["coverage"] == 0.5
    seen = torch.cat(G.poses_seen)
    assert seen.shape == (6, 4, 4)  # 3 per view, in batches of at most 2
    assert torch.equal(seen[:3], ref.poses[0].expand(3, 4, 4)) and torch.equal(seen[3:], ref.poses[1].expand(3, 4, 4))
    assert evaluate_silhouettes(SquareGenerator(ref.intrinsics, opacity=False), ref, 2) is None  # 2D models
    with pytest.raises(ValueError, match="intrinsics"):
        evaluate_silhouettes(SquareGenerator(Intrinsics.from_fov(math.radians(30.0), 16, 16)), ref, 2)


def test_run_metrics_hook_reports_exactly_the_five_keys(prepared, tmp_path):
    from anerf.data.collections import load_collection
    from anerf.eval.model_metrics import generator_silhouettes

    collection = load_collection(prepared, 32)
    G = SquareGenerator(Intrinsics.from_fov(collection.fov_x, 32, 32))
    out, setup = generator_silhouettes(G, collection, n=8, views=4, seed=0)
    assert set(out) == KEYS and all(isinstance(v, float) and math.isfinite(v) for v in out.values())
    assert setup["objects"] == 3 and setup["views"] == 4 and setup["fakes_per_view"] == 2
    json.dumps({"silhouette": out, "silhouette_setup": setup})
    del G.pose_sampler  # a 2D generator
    assert generator_silhouettes(G, collection, n=8)[0] is None
    # an unposed image folder: no reference
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(4):
        Image.fromarray(np.full((32, 32, 3), 255 - 10 * i, np.uint8)).save(folder / f"{i}.png")
    none, why = generator_silhouettes(SquareGenerator(G.intrinsics), load_collection(folder, 32), n=8)
    assert none is None and "no camera poses" in why["skipped"]
