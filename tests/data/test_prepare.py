"""Dataset preparation: the written dataset loads back through the Blender parser, resumes
after a kill without half-written files, and reports bad meshes by name."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from anerf.data.parsers import parse_blender
from anerf.data.prepare import (
    MeshSource, PrepareOptions, auto_fov, find_mesh_sources, prepare_object, procedural_sources,
)
from anerf.data.prepare_collection import prepare_collection
from anerf.geometry import make_pose_sampler

REPO = Path(__file__).resolve().parents[2]


def _options(**kw) -> PrepareOptions:
    base = dict(views=10, resolution=32, sampler="hemisphere", sampler_options={"radius": 2.5}, seed=3)
    base.update(kw)
    return PrepareOptions(**base)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_procedural_dataset_loads_back_with_exact_cameras(tmp_path):
    opts = _options()
    result = prepare_object(MeshSource("chair_00007", chair_seed=7), tmp_path, opts)
    assert result["status"] == "ok" and result["views_rendered"] == 10
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["views"] == {"train": 8, "val": 1, "test": 1}
    assert manifest["generator"]["seed"] == 7 and "back_style" in json.dumps(manifest["generator"]["shape"])
    assert manifest["normalisation"]["mode"] == "sphere"

    scenes = {s: parse_blender(tmp_path / f"transforms_{s}.json", require_images=True) for s in ("train", "val", "test")}
    # the cameras the parser reads are the sampled cameras, in our conventions
    gen = torch.Generator().manual_seed(manifest["object_seed"])
    c2w = make_pose_sampler("hemisphere", radius=2.5).sample(10, generator=gen, dtype=torch.float64)
    meta = json.loads((tmp_path / "transforms_train.json").read_text())
    frames = meta["frames"]
    train = scenes["train"]
    for k, frame in enumerate(frames):
        torch.testing.assert_close(train.cameras.c2w[k].double(), c2w[frame["view_index"]], atol=1e-6, rtol=0)
    fov = math.radians(auto_fov({"radius": 2.5}))
    assert train.cameras.intrinsics.fx[0].item() == pytest.approx(16 / math.tan(fov / 2), rel=1e-6)
    assert train.cameras.intrinsics.cx[0].item() == pytest.approx(15.5)  # ours: (W - 1) / 2
    # images, depth and masks agree with each other
    rgba = iio.imread(tmp_path / (frames[0]["file_path"] + ".png"))  # Blender form: no extension
    depth = np.load(tmp_path / frames[0]["depth_file_path"]) * np.float32(meta["depth_unit_scale_factor"])
    mask = iio.imread(tmp_path / frames[0]["mask_path"]) > 127
    assert rgba.shape == (32, 32, 4) and depth.shape == (32, 32) and depth.dtype == np.float32
    assert mask.any() and (depth[mask] > 0).all() and (depth[~mask] == 0).all()
    assert (rgba[..., 3][mask] > 0).all()
    # every object point is between the nearest and farthest possible distance of the unit sphere
    assert depth[mask].min() > 2.5 - 1.0 - 1e-3 and depth[mask].max() < 2.5 + 1.0
    img = train.load_image(0)
    assert img.shape == (32, 32, 4)


def test_resume_after_kill_matches_uninterrupted_run(tmp_path):
    opts = _options(views=12)
    source = MeshSource("chair_00001", chair_seed=1)
    clean = tmp_path / "clean"
    prepare_object(source, clean, opts)

    killed = tmp_path / "killed"
    done = []

    def die_after_five(n):
        done.append(n)
        if sum(done) >= 5:
            raise KeyboardInterrupt  # what a kill looks like from inside

    with pytest.raises(KeyboardInterrupt):
        prepare_object(source, killed, _options(views=12, chunk=1), progress=die_after_five)
    assert not (killed / "manifest.json").exists()
    assert not list(killed.rglob("*.tmp"))  # no half-written files
    resumed = prepare_object(source, killed, opts)
    assert resumed["status"] == "ok" and resumed["views_rendered"] == 12 - 5
    assert _files(killed) == _files(clean)  # byte-identical: rendering and sampling are deterministic
    assert prepare_object(source, killed, opts)["status"] == "skipped"


def test_collection_reports_bad_meshes_and_goes_on(tmp_path, shared_data):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "teapot.stl").write_bytes((shared_data / "meshes/trimesh/teapot.stl").read_bytes())
    (meshes / "empty.obj").write_text("# no geometry\n")
    (meshes / "garbage.ply").write_bytes(b"\x00\x01 not a mesh at all")
    (meshes / "flat.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    out = tmp_path / "out"
    index = prepare_collection(find_mesh_sources(meshes), out, _options(views=4), show_progress=False)
    assert [o["id"] for o in index["objects"]] == ["teapot"]
    failed = {f["id"]: f["error"] for f in index["failed"]}
    assert set(failed) == {"empty", "garbage", "flat"}
    for name, err in failed.items():
        assert name in err  # the message names the mesh file
    assert json.loads((out / "index.json").read_text())["failed"]
    assert (out / "teapot" / "manifest.json").is_file()


def test_resume_with_other_options_is_refused(tmp_path):
    sources = procedural_sources(1)
    prepare_collection(sources, tmp_path, _options(views=3), show_progress=False)
    with pytest.raises(ValueError, match="other options.*views"):
        prepare_collection(sources, tmp_path, _options(views=4), show_progress=False)


def test_depth_png16_round_trip(tmp_path):
    prepare_object(MeshSource("c", chair_seed=2), tmp_path / "npy", _options(views=3))
    prepare_object(MeshSource("c", chair_seed=2), tmp_path / "png", _options(views=3, depth_format="png16"))
    meta = json.loads((tmp_path / "png/transforms_train.json").read_text())
    assert meta["depth_unit_scale_factor"] == pytest.approx(1e-3)
    f = meta["frames"][0]
    d16 = iio.imread(tmp_path / "png" / f["depth_file_path"]).astype(np.float64) * meta["depth_unit_scale_factor"]
    d32 = np.load(tmp_path / "npy" / f["depth_file_path"].replace(".png", ".npy")) * 1e-3  # millimetres
    assert np.abs(d16 - d32).max() <= 0.5e-3 + 1e-6


def test_bad_options_name_the_option():
    with pytest.raises(ValueError, match="split"):
        _options(split=(0.5, 0.1, 0.1)).validate()
    with pytest.raises(ValueError, match="radius"):
        _options(sampler_options={"radius": -1.0}).validate()
    with pytest.raises(ValueError, match="inside the object's bounding sphere"):
        auto_fov({"radius": 0.9})


def test_cli_writes_collection_and_exits_nonzero_on_failures(tmp_path):
    meshes = tmp_path / "m"
    meshes.mkdir()
    (meshes / "broken.obj").write_text("v 1 2 3\n")
    out = tmp_path / "o"
    cmd = [sys.executable, str(REPO / "tools/prepare_dataset.py"), "--procedural", "2", "--out", str(out),
           "--views", "3", "--res", "16", "--sampler", "chairs3d", "--seed", "1", "--split", "0.34,0.33,0.33",
           "--quiet"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    index = json.loads((out / "index.json").read_text())
    assert [o["id"] for o in index["objects"]] == ["chair_00000", "chair_00001"]
    manifest = json.loads((out / "chair_00000/manifest.json").read_text())
    assert manifest["sampler"]["name"] == "chairs3d"
    bad = subprocess.run([sys.executable, str(REPO / "tools/prepare_dataset.py"), "--meshes", str(meshes), "--out",
                          str(tmp_path / "b"), "--views", "2", "--res", "16", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and "broken" in bad.stderr


def test_prepared_collection_passes_the_multiview_check(tmp_path, shared_data):
    """What prepare writes (cameras, depth, masks) is consistent across views to < 0.05 px."""
    from anerf.eval.dataset_check import check_dataset

    sources = procedural_sources(2) + [MeshSource("bunny", path=shared_data / "meshes/trimesh/bunny.ply")]
    prepare_collection(sources, tmp_path, _options(views=8, resolution=64), show_progress=False)
    report = check_dataset(tmp_path, pairs=6)
    assert report["passed"] and report["objects"] == 3 and not report["failed_objects"]
    assert report["median_px"] < 0.05 and report["median_depth_rel"] < 1e-3
    assert report["count"] > 1000
