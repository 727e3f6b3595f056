"""The pose-sampling sanity viewer on real datasets and on every sampler; the demo command."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import pytest

from anerf.cli import main
from anerf.geometry import available_pose_samplers


def _run(capsys, argv) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_lego_cameras_look_at_the_origin(tmp_path, capsys, shared_data):
    out = tmp_path / "lego.png"
    stats = _run(capsys, ["view-poses", str(shared_data / "nerf_synthetic_lego"), "--out", str(out)])
    assert stats["cameras"] == 200
    assert stats["radius_min"] == pytest.approx(4.031, abs=0.01) and stats["radius_max"] == pytest.approx(4.031, abs=0.01)
    assert stats["look_at_error_max"] < 1e-3 and max(abs(c) for c in stats["center"]) < 1e-3
    assert stats["elevation_min_deg"] > 0  # the lego cameras are all on the upper hemisphere
    assert iio.imread(out).shape[2] in (3, 4)


def test_fern_forward_facing(tmp_path, capsys, shared_data):
    stats = _run(capsys, ["view-poses", str(shared_data / "llff_fern"), "--out", str(tmp_path / "fern.png")])
    assert stats["cameras"] == 20
    # after recentring the cameras sit near the origin and look along +z at the scene in front
    assert stats["center"][2] > 1.0


@pytest.mark.parametrize("sampler", sorted(set(available_pose_samplers()) | {"chairs3d"}))
def test_every_sampler(tmp_path, capsys, sampler):
    stats = _run(capsys, ["view-poses", "--sampler", sampler, "--views", "60", "--out", str(tmp_path / "p.png")])
    assert stats["cameras"] == 60 and stats["look_at_error_max"] < 1e-4


def test_mesh_overlay_and_bad_input(tmp_path, capsys, shared_data):
    stats = _run(capsys, ["view-poses", "--sampler", "hemisphere", "--views", "20", "--out", str(tmp_path / "m.png"),
                          "--mesh", str(shared_data / "meshes/trimesh/teapot.stl"), "--normalise", "sphere",
                          "--glb", str(tmp_path / "m.glb")])
    assert stats["elevation_min_deg"] >= 0
    import trimesh

    scene = trimesh.load(tmp_path / "m.glb")
    kinds = sorted(type(g).__name__ for g in scene.geometry.values())
    assert kinds == ["Path3D", "Trimesh"]
    path = next(g for g in scene.geometry.values() if type(g).__name__ == "Path3D")
    assert len(path.vertices) == 20 * 9 * 2  # 4 rays, 4 edges and the up tick per camera
    assert main(["view-poses", str(tmp_path / "nothing_here"), "--out", str(tmp_path / "x.png")]) == 2
    assert main(["view-poses", "--out", str(tmp_path / "x.png")]) == 2


def test_demo_writes_pictures(tmp_path, capsys):
    # a few seconds of training: the whole path (prepare, train, sample) runs; quality is the demo's job
    assert main(["demo", "--out", str(tmp_path), "--views", "30", "--chairs", "2", "--chair-views", "6",
                 "--minutes", "0.05", "--samples", "2", "--quiet"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) >= {"sphere", "hemisphere", "grafprior", "chairs"}
    assert summary["hemisphere"]["elevation_min_deg"] >= 0
    assert (tmp_path / "poses_sphere.png").is_file()
    assert summary["chairs"]["objects"] == 2 and summary["chairs"]["multiview"]["passed"]
    grid = iio.imread(tmp_path / "chairs.png")
    assert grid.shape[:2] == (64, 6 * 64 + 5 * 2)  # one row: 2 chairs x (rgb, depth, mask)
    train = summary["train"]
    assert train["steps"] >= 1 and train["kid_curve"][0][0] == 0
    for key in ("identities", "depth", "swap", "orbits"):
        assert (tmp_path / "samples" / Path(train["samples"][key]).name).is_file(), key
    out = capsys.readouterr().out
    kid0, kid1 = train["kid_curve"][0][1], train["kid_curve"][-1][1]
    assert f"KID (random-conv features) {kid0:.2e} at step 0 -> {kid1:.2e}" in out  # no 0.0000 for a KID of 1e-5
    for key in train["samples"]:
        if key in ("identities", "depth", "swap", "orbits", "orbit_strip", "real_poses", "meshes"):
            assert f"[demo] {key:11s} -> " in out, key
    # a rerun whose preset differs from the run's (an older demo's folder) is refused by name, not a traceback
    capsys.readouterr()
    assert main(["demo", "--out", str(tmp_path), "--views", "30", "--chairs", "2", "--chair-views", "6",
                 "--minutes", "0.05", "--samples", "2", "--quiet", "--preset", "chairs-tiny-mlp"]) == 2
    err = capsys.readouterr().err
    assert "another config" in err and str(tmp_path / "run") in err
