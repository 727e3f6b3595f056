"""Multiview consistency: rendered depth + our cameras reproject onto each other to a small
fraction of a pixel, and corrupted cameras are caught (which is what makes the check mean anything)."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
import trimesh

from anerf.commands import check_multiview
from anerf.data.meshes import load_mesh, normalise_mesh, procedural_chair
from anerf.data.render import measure_depth_sample_offset, pixel_rays
from anerf.data.render.consistency_views import ConsistencyViews, consistency_views
from anerf.eval.dataset_check import check_dataset
from anerf.eval.multiview import Thresholds, overlapping_pairs, reproject_depth, reproject_pairs
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.conventions import opencv_to_opengl
from anerf.geometry.spherical import poses_looking_at

REPO = Path(__file__).resolve().parents[2]
F64 = torch.float64
MAX_MEDIAN_PX = 0.05
MAX_DEPTH_REL = 1e-3

SHARED_MESHES = ["trimesh/chair_model.obj", "trimesh/bunny.ply", "trimesh/teapot.stl", "modelnet/chair_0001.off"]
CHAIR_SEEDS = [0, 1, 2]
ALL_MESHES = SHARED_MESHES + [f"procedural:{s}" for s in CHAIR_SEEDS]


# ------------------------------------------------------------------------------- fixtures / helpers
_MESH_CACHE: dict[str, trimesh.Trimesh] = {}


@pytest.fixture
def mesh_by_name(request):
    """Load (once per session) a mesh by test name, normalised to the unit sphere (scene scale 1)."""

    def get(name: str) -> trimesh.Trimesh:
        if name not in _MESH_CACHE:
            if name.startswith("procedural:"):
                mesh = procedural_chair(int(name.split(":")[1]))[0]
            else:
                shared = request.getfixturevalue("shared_data")
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # chair_model.obj references a missing model.mtl
                    mesh = load_mesh(shared / "meshes" / name)
            _MESH_CACHE[name] = normalise_mesh(mesh, mode="sphere")[0]
        return _MESH_CACHE[name]

    return get


def _check(views: ConsistencyViews, pairs=None, **kwargs):
    pairs = overlapping_pairs(views.cameras) if pairs is None else pairs
    assert pairs, "the views must overlap"
    return reproject_pairs(views.depth, views.cameras, pairs, mask=views.mask, rgb=views.rgb, **kwargs)


def _pole_subset(res, views: ConsistencyViews, n_sampled: int):
    """The part of ``res`` (from :func:`_check` over all overlapping pairs, both ways) that
    involves at least one of the appended pole / near-pole views."""
    pairs = overlapping_pairs(views.cameras)
    ids = [k for k, (i, j) in enumerate(pairs) if max(i, j) >= n_sampled]
    return res.select_pairs(ids + [k + len(pairs) for k in ids])


def _assert_within_bounds(res, what: str) -> None:
    assert res.count > 100, f"{what}: only {res.count} visible points"
    assert res.median_px < MAX_MEDIAN_PX, f"{what}: median reprojection {res.median_px:.3g} px"
    assert res.median_depth_rel < MAX_DEPTH_REL, f"{what}: median depth error {res.median_depth_rel:.3g}"


# ------------------------------------------------------------------------------- analytic planes
def _plane_depth(cams: Cameras, point, normal) -> torch.Tensor:
    """Exact z-depth of an infinite plane at the pixel centres, ``(B, H, W)`` float64, 0 where behind."""
    origins, dirs = pixel_rays(cams)  # unit optical-axis component: t is the z-depth
    n = np.asarray(normal, float)
    t = ((np.asarray(point) - origins) @ n)[:, None, None] / (dirs @ n)
    return torch.from_numpy(np.where(t > 0, t, 0.0))


def _two_cameras(w_a=48, h_a=40, w_b=64, h_b=56) -> tuple[Cameras, Cameras]:
    eye_a = torch.tensor([[2.5, -1.0, 1.2]], dtype=F64)
    eye_b = torch.tensor([[1.0, 2.4, 1.8]], dtype=F64)
    intr_a = Intrinsics(52.0, 50.0, 22.3, 20.9, w_a, h_a).to(F64)
    intr_b = Intrinsics(70.0, 71.0, 33.1, 26.4, w_b, h_b).to(F64)
    return (Cameras(intr_a, poses_looking_at(eye_a, (0.1, 0.0, 0.0))),
            Cameras(intr_b, poses_looking_at(eye_b, (0.0, 0.2, 0.0))))


@pytest.mark.parametrize("interpolation", ["bilinear", "quadratic"])
def test_plane_is_exact_with_inverse_depth_interpolation(interpolation):
    """On a plane 1/z is affine in pixels, so the check is exact up to float64 rounding --
    with different intrinsics and image sizes in the two views."""
    cams_a, cams_b = _two_cameras()
    point, normal = (0.0, 0.0, 0.1), (0.3, -0.2, 1.0)
    da, db = _plane_depth(cams_a, point, normal), _plane_depth(cams_b, point, normal)
    res = reproject_depth(da, cams_a, db, cams_b, interpolation=interpolation)
    assert res.count > 0.5 * res.num_valid
    assert res.reprojection_px.max() < 1e-8
    assert res.depth_rel.max() < 1e-10
    assert res.visible_fraction == 1.0  # every testable point of a plane agrees
    assert res.testable_fraction == res.num_in_view / res.num_valid

    # bilinear interpolation of z itself is not exact on the same plane
    u, v = res.pixels_b[:, 0], res.pixels_b[:, 1]
    u0, v0 = u.floor().long().clamp(max=cams_b.width - 2), v.floor().long().clamp(max=cams_b.height - 2)
    fu, fv = u - u0, v - v0
    z = db[0]
    z_lin = ((1 - fu) * (1 - fv) * z[v0, u0] + fu * (1 - fv) * z[v0, u0 + 1]
             + (1 - fu) * fv * z[v0 + 1, u0] + fu * fv * z[v0 + 1, u0 + 1])
    z_true = 1.0 / ((1 - fu) * (1 - fv) / z[v0, u0] + fu * (1 - fv) / z[v0, u0 + 1]
                    + (1 - fu) * fv / z[v0 + 1, u0] + fu * fv / z[v0 + 1, u0 + 1])
    assert (z_lin - z_true).abs().max() > 1e3 * res.depth_rel.max()


def test_occluded_points_are_not_visible():
    """A point of A hidden behind an occluder in B must not count: B sees the occluder's depth."""
    cams_a, cams_b = _two_cameras(48, 40, 48, 40)
    point, normal = (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    da = _plane_depth(cams_a, point, normal)
    db = _plane_depth(cams_b, point, normal)
    occluded = db.clone()
    occluded[..., 10:30, 10:30] *= 0.7  # something in front of the plane, seen only by B
    clear = reproject_depth(da, cams_a, db, cams_b)
    res = reproject_depth(da, cams_a, occluded, cams_b)
    assert res.num_visible < clear.num_visible
    hit = (res.pixels_b[:, 0] >= 9) & (res.pixels_b[:, 0] <= 30) & (res.pixels_b[:, 1] >= 9) & (res.pixels_b[:, 1] <= 30)
    assert not hit.any()
    assert res.reprojection_px.max() < 1e-8


def test_input_validation():
    cams_a, cams_b = _two_cameras()
    da, db = _plane_depth(cams_a, (0, 0, 0), (0, 0, 1)), _plane_depth(cams_b, (0, 0, 0), (0, 0, 1))
    with pytest.raises(ValueError, match="sizes"):
        reproject_depth(db, cams_a, db, cams_b)
    with pytest.raises(ValueError, match="rgb"):
        reproject_depth(da, cams_a, db, cams_b, rgb_a=torch.zeros(1, 40, 48, 3))
    with pytest.raises(ValueError, match="interpolation"):
        reproject_depth(da, cams_a, db, cams_b, interpolation="cubic")
    empty = reproject_depth(torch.zeros_like(da), cams_a, db, cams_b)
    assert empty.count == 0 and math.isnan(empty.median_px)
    assert not Thresholds().passed(empty.median_px, empty.median_depth_rel, empty.count)


# ------------------------------------------------------------------------------- rendered meshes
@pytest.mark.parametrize("depth_mode", ["raster_centred", "raycast"])
@pytest.mark.parametrize("resolution", [64, 256])
@pytest.mark.parametrize("sampler", ["sphere", "hemisphere"])
@pytest.mark.parametrize("name", ALL_MESHES)
def test_rendered_views_reproject(name, sampler, resolution, depth_mode, mesh_by_name):
    """Depth exact at pixel centres (the renderer's default raster_centred, and ray casting) of 3
    sampled views + pole views (exactly at the pole: look_at's fallback up; 1.5 and 30 degrees
    off it) agrees to the required bounds, also on the pairs that involve the pole views."""
    n = 3
    views = consistency_views(mesh_by_name(name), sampler, n=n, resolution=resolution, radius=3.0,
                              seed=resolution, pole_views=True, depth_mode=depth_mode)
    assert torch.isfinite(views.cameras.c2w).all()
    poles = views.elevation_deg[n:].abs()
    assert (poles == 90.0).sum() == (1 if sampler == "hemisphere" else 2)  # look_at's fallback up
    assert ((poles > 88.0) & (poles < 90.0)).sum() == (1 if sampler == "hemisphere" else 2)
    res = _check(views)
    _assert_within_bounds(res, f"{name} {sampler} {resolution}px")
    _assert_within_bounds(_pole_subset(res, views, n), f"{name} {sampler} {resolution}px poles")


def test_colours_are_reported(mesh_by_name):
    """World-fixed lighting on a Lambertian-ish chair: colours agree roughly (reported, not a bound)."""
    views = consistency_views(mesh_by_name("procedural:1"), "hemisphere", n=4, resolution=64, seed=1)
    res = _check(views)
    assert res.color_diff is not None and res.color_diff.shape == res.depth_rel.shape
    assert 0.0 <= res.median_color_diff < 0.1


# ------------------------------------------------------------------------------- negative tests
def _corrupted(cams: Cameras, kind: str) -> Cameras:
    i = cams.intrinsics
    if kind == "cxcy+0.5":  # the nerfstudio half-pixel convention forgotten
        return Cameras(Intrinsics(i.fx, i.fy, i.cx + 0.5, i.cy + 0.5, i.width, i.height), cams.c2w)
    if kind == "cx+0.5":
        return Cameras(Intrinsics(i.fx, i.fy, i.cx + 0.5, i.cy, i.width, i.height), cams.c2w)
    if kind == "cy+0.5":
        return Cameras(Intrinsics(i.fx, i.fy, i.cx, i.cy + 0.5, i.width, i.height), cams.c2w)
    if kind == "kornia_resize":  # c -> s c (kornia's PinholeCamera.scale) from 64 px to 256 px
        small = i.resize(64, 64)
        s = i.width / 64
        return Cameras(Intrinsics(small.fx * s, small.fy * s, small.cx * s, small.cy * s, i.width, i.height), cams.c2w)
    if kind == "opengl_pose":  # a Blender/OpenGL c2w used as if it were OpenCV
        return Cameras(i, opencv_to_opengl(cams.c2w))
    raise ValueError(kind)


# A cx-only error shears reconstructions along the cameras' (horizontal) x axes, which leaves
# horizontal planes unchanged: on the boxy chair the median does not see it (see the module doc),
# so it is tested on the curved teapot only.
CORRUPTIONS = [(k, m) for m in ("trimesh/teapot.stl", "procedural:1")
               for k in ("cxcy+0.5", "cy+0.5", "kornia_resize", "opengl_pose")] + [("cx+0.5", "trimesh/teapot.stl")]


@pytest.mark.parametrize("kind,name", CORRUPTIONS)
def test_corrupted_cameras_fail(kind, name, mesh_by_name):
    resolution = 256 if kind == "kornia_resize" else 64
    views = consistency_views(mesh_by_name(name), "hemisphere", n=4, resolution=resolution, seed=0, pole_views=True)
    good = _check(views)
    _assert_within_bounds(good, "uncorrupted")
    bad_cams = _corrupted(views.cameras, kind)
    bad = reproject_pairs(views.depth, bad_cams, overlapping_pairs(views.cameras), mask=views.mask)
    assert not Thresholds().passed(bad.median_px, bad.median_depth_rel, bad.count), (
        f"{kind}: median {bad.median_px:.3g} px, depth {bad.median_depth_rel:.3g}")
    if kind == "opengl_pose":
        assert bad.count < 0.05 * bad.num_valid  # almost nothing of A lands consistently in B
        assert good.visible_fraction > 0.05
        strict = Thresholds(min_visible_fraction=0.05)
        assert not strict.passed(bad.median_px, bad.median_depth_rel, bad.count, bad.visible_fraction)
        assert strict.passed(good.median_px, good.median_depth_rel, good.count, good.visible_fraction)


def test_uncentred_raster_depth_is_detected(mesh_by_name):
    """pyrender's raw depth is one MSAA sample off the pixel centre; the check sees it."""
    du, dv = measure_depth_sample_offset()
    if math.hypot(du, dv) < 0.2:
        pytest.skip(f"this GL driver's depth sample is only ({du:.3f}, {dv:.3f}) px off the centre")
    views = consistency_views(mesh_by_name("trimesh/teapot.stl"), "sphere", n=4, resolution=64, seed=0,
                              pole_views=True, depth_mode="raster")
    assert _check(views).median_px > MAX_MEDIAN_PX


# ------------------------------------------------------------------------------- datasets and CLI
def _write_dataset(folder: Path, views: ConsistencyViews, depth_format: str = "npy", corrupt: bool = False,
                   scene_scale: float | None = 1.0) -> None:
    """A Blender / nerfstudio dataset as the preparation tool writes it (OpenGL poses, cx + 0.5)."""
    (folder / "train").mkdir(parents=True, exist_ok=True)
    intr = views.cameras.intrinsics
    c2w = views.cameras.c2w.clone()
    if corrupt:  # every camera moved by 2 % of the scene scale: still rigid, but wrong
        gen = torch.Generator().manual_seed(5)
        c2w[:, :3, 3] += 0.02 * torch.nn.functional.normalize(torch.randn(len(c2w), 3, generator=gen, dtype=F64), dim=-1)
    c2w_gl = opencv_to_opengl(c2w)
    frames = []
    for k in range(len(views)):
        rgb = (views.rgb[k].numpy() * 255).round().astype(np.uint8)
        iio.imwrite(folder / f"train/r_{k:03d}.png", rgb)
        iio.imwrite(folder / f"train/r_{k:03d}_mask.png", views.mask[k].numpy().astype(np.uint8) * 255)
        depth = views.depth[k].numpy().astype(np.float32)
        if depth_format == "npy":
            np.save(folder / f"train/r_{k:03d}_depth.npy", depth)
            dpath = f"./train/r_{k:03d}_depth.npy"
        else:
            iio.imwrite(folder / f"train/r_{k:03d}_depth.png", np.round(depth * 1000.0).astype(np.uint16))
            dpath = f"./train/r_{k:03d}_depth.png"
        frames.append({"file_path": f"./train/r_{k:03d}.png", "depth_file_path": dpath,
                       "mask_path": f"./train/r_{k:03d}_mask.png", "transform_matrix": c2w_gl[k].tolist()})
    meta = {"camera_angle_x": float(intr.fov_x[0]), "fl_x": float(intr.fx[0]), "fl_y": float(intr.fy[0]),
            "cx": float(intr.cx[0]) + 0.5, "cy": float(intr.cy[0]) + 0.5, "w": intr.width, "h": intr.height,
            "frames": frames}
    if scene_scale is not None:
        meta["scene_scale"] = scene_scale
    if depth_format != "npy":
        meta["depth_unit_scale_factor"] = 1e-3
    (folder / "transforms_train.json").write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def chair_views() -> ConsistencyViews:
    mesh = normalise_mesh(procedural_chair(4)[0], mode="sphere")[0]
    return consistency_views(mesh, "hemisphere", n=6, resolution=64, seed=2)


REQUIRED_KEYS = {"median_px", "p95_px", "median_depth_rel", "p95_depth_rel", "visible_fraction", "pairs",
                 "objects", "passed"}


def _run_cli(capsys, *argv: str) -> tuple[int, dict]:
    parser = argparse.ArgumentParser()
    check_multiview.add_arguments(parser)
    code = check_multiview.run(parser.parse_args(list(argv)))
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1, lines
    return code, json.loads(lines[0])


def test_cli_on_a_written_dataset(tmp_path, chair_views, capsys):
    _write_dataset(tmp_path / "chair", chair_views)
    code, out = _run_cli(capsys, str(tmp_path / "chair"), "--pairs", "8")
    assert REQUIRED_KEYS <= out.keys()
    assert code == 0 and out["passed"] is True
    assert out["objects"] == 1 and 0 < out["pairs"] <= 8
    assert out["median_px"] < MAX_MEDIAN_PX and out["median_depth_rel"] < MAX_DEPTH_REL
    assert out["median_color_diff"] is not None


def test_cli_fails_on_corrupted_poses(tmp_path, chair_views, capsys):
    _write_dataset(tmp_path / "bad", chair_views, corrupt=True)
    code, out = _run_cli(capsys, str(tmp_path / "bad"), "--pairs", "8")
    assert code != 0 and out["passed"] is False
    assert REQUIRED_KEYS <= out.keys()


def test_cli_unreadable_dataset(tmp_path, capsys):
    code, out = _run_cli(capsys, str(tmp_path / "nothing"))
    assert code == 2 and out["passed"] is False and "error" in out


def test_check_dataset_collection_png16_depth(tmp_path, chair_views):
    """A collection with index.json; 16-bit millimetre depth (quantised: still within bounds); a
    non-ok object is skipped; no scene_scale in the json falls back to 1.0."""
    _write_dataset(tmp_path / "objs" / "a", chair_views, depth_format="png16", scene_scale=None)
    _write_dataset(tmp_path / "objs" / "b", chair_views)
    (tmp_path / "index.json").write_text(json.dumps({"objects": [
        {"id": "a", "path": "objs/a", "status": "ok"},
        {"id": "b", "path": "objs/b", "status": "ok"},
        {"id": "c", "path": "objs/c", "status": "failed"}]}))
    out = check_dataset(tmp_path, pairs=5, seed=1)
    json.dumps(out, allow_nan=False)
    assert out["passed"] and out["objects"] == 2 and out["skipped_objects"] == 1
    assert [o["id"] for o in out["per_object"]] == ["a", "b"]
    assert all(o["scene_scale"] == 1.0 for o in out["per_object"])
    a, b = out["per_object"]
    assert a["median_depth_rel"] > b["median_depth_rel"]  # millimetre quantisation shows
    strict = check_dataset(tmp_path, pairs=5, seed=1, thresholds={"max_median_px": 1e-9, "max_depth_rel": 1e-3})
    assert not strict["passed"]


def test_tool_wrapper(tmp_path, chair_views):
    _write_dataset(tmp_path / "chair", chair_views)
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "check_multiview.py"), str(tmp_path / "chair"),
                           "--pairs", "4", "--no-colors"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert REQUIRED_KEYS <= out.keys() and out["median_color_diff"] is None


def test_too_thin_objects_are_untestable_not_failed(tmp_path, chair_views):
    """Foreground only on a checkerboard (no continuous 2 x 2 block anywhere: as thin as the
    discontinuity test can see) cannot be checked: reported, neither passing nor failing. Empty
    depth maps still fail the collection."""
    v, u = torch.meshgrid(torch.arange(64), torch.arange(64), indexing="ij")
    board = ((u + v) % 2 == 0)[None]
    thin = ConsistencyViews(chair_views.cameras, chair_views.depth * board, chair_views.mask & board,
                            chair_views.rgb, chair_views.elevation_deg)
    empty = ConsistencyViews(chair_views.cameras, torch.zeros_like(chair_views.depth),
                             torch.zeros_like(chair_views.mask), chair_views.rgb, chair_views.elevation_deg)
    for name, views in (("good", chair_views), ("thin", thin), ("empty", empty)):
        _write_dataset(tmp_path / "objs" / name, views)

    def collection(names):
        (tmp_path / "index.json").write_text(json.dumps({"objects": [
            {"id": n, "path": f"objs/{n}", "status": "ok"} for n in names]}))
        return check_dataset(tmp_path, pairs=5, seed=1)

    out = collection(["good", "thin"])
    assert out["passed"] and out["untestable_objects"] == ["thin"] and out["failed_objects"] == []
    thin_summary = out["per_object"][1]
    assert thin_summary["passed"] is None and thin_summary["num_valid"] > 0 and thin_summary["num_in_view"] == 0
    out = collection(["good", "empty"])
    assert not out["passed"] and out["failed_objects"] == ["empty"] and out["untestable_objects"] == []
    out = collection(["thin"])  # nothing testable at all: no evidence, no pass
    assert not out["passed"] and out["count"] == 0
