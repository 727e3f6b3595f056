"""``anerf export-mesh``: a tiny box fit to PLY / OBJ / GLB (and its mesh placed exactly in the dataset's
world), an NDC fit to a point cloud in the units of ``poses_bounds.npy``, tiny GAN runs of every
generator with a density to meshes, ``anerf sample``'s ``meshes.png``, and bad input exiting 2."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import trimesh
from tiny_cli import TINY_FIT

from anerf.cli import main

#: a GAN run of one step at 16 px for each generator's own preset
TINY_GAN = ["--iters", "1", "--resolution", "16", "--batch-size", "2", "--eval-every", "0", "--quiet",
            "--set", "log_every=1", "--set", "disc_channels=8", "--set", "disc_max_channels=16",
            "--set", "shape_dim=4", "--set", "appearance_dim=2"]
GAN_PRESETS = {"mlp": ["--preset", "chairs-tiny-mlp", "--set", "field.width=16", "--set", "field.depth=2",
                       "--set", "num_samples=6"],
               "triplane": ["--preset", "chairs-tiny", "--set", "num_samples=6", "--set", "triplane.base_channels=16",
                            "--set", "triplane.mapping_width=16"],
               "platonicgan": ["--preset", "chairs-tiny-platonicgan", "--set", "num_samples=6",
                               "--set", "platonic.grid_resolution=8", "--set", "platonic.base_channels=16"],
               "hologan": ["--preset", "chairs-tiny-hologan", "--resolution", "32", "--set", "hologan.base_channels=16",
                           "--set", "hologan.volume_channels=8", "--set", "hologan.projection_channels=16",
                           "--set", "hologan.image_channels=8"],
               "gan2d": ["--preset", "chairs-tiny", "--model", "gan2d", "--set", "gan2d_channels=8"]}


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fit_run(tiny_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "run"
    assert main(["fit", str(tiny_scene), "--out", str(out), "--iters", "2", *TINY_FIT]) == 0
    return out


def test_fit_run_exports_ply_obj_glb_with_vertex_colours(fit_run, tmp_path, capsys):
    """A 2-step fit is fog: a low --level gives it a surface; the three formats hold the same coloured mesh
    (GLB in glTF's y-up frame), the decimation keeps to the face budget."""
    meshes = {}
    for ext in ("ply", "obj", "glb"):
        out = tmp_path / f"m.{ext}"
        assert main(["export-mesh", str(fit_run), "--out", str(out), "--resolution", "24", "--level", "0.05",
                     "--faces", "400", "--largest-component"]) == 0
        summary = _summary(capsys)
        assert summary["kind"] == "fit" and summary["faces"] <= 400 and summary["out"] == str(out)
        meshes[ext] = trimesh.load(out, force="mesh", process=False)
        assert meshes[ext].visual.kind == "vertex"
    ply, obj, glb = meshes["ply"], meshes["obj"], meshes["glb"]
    np.testing.assert_allclose(obj.vertices, ply.vertices, atol=1e-5)
    # glTF is y up: (x, y, z) -> (x, z, -y)
    np.testing.assert_allclose(glb.vertices, ply.vertices[:, [0, 2, 1]] * [1, 1, -1], atol=1e-5)
    np.testing.assert_array_equal(glb.visual.vertex_colors, ply.visual.vertex_colors)
    box = np.array(summary["box"])
    assert (ply.bounds[0] >= box[0] - 2 * (box[1] - box[0]).max() / 24).all()
    assert (ply.bounds[1] <= box[1] + 2 * (box[1] - box[0]).max() / 24).all()


def test_fit_mesh_lies_on_the_field_in_the_dataset_world(fit_run, tmp_path, capsys, monkeypatch):
    """The field swapped for a sphere of radius 0.3 at (0.2, -0.1, 0.15) in the dataset's world, occupancy
    everywhere: the exported mesh is that sphere, where the dataset put it (no scale, no shift)."""
    from anerf.train import fitted as fitted_module

    centre, radius = torch.tensor([0.2, -0.1, 0.15]), 0.3
    load = fitted_module.load_fitted_run

    class Sphere(torch.nn.Module):
        def density(self, x):
            return 400.0 * (radius - (x - centre).norm(dim=-1)).clamp_min(-0.05) + 20.0

        def forward(self, x, d=None):
            return self.density(x), torch.full((*x.shape[:-1], 3), 0.5)

    def with_sphere(*args, **kwargs):
        run = load(*args, **kwargs)
        run.model.field, run.model.fine_field = Sphere(), None
        if run.model.occupancy is not None:
            run.model.occupancy.binaries.fill_(True)
        return run

    monkeypatch.setattr(fitted_module, "load_fitted_run", with_sphere)
    out = tmp_path / "sphere.ply"
    assert main(["export-mesh", str(fit_run), "--out", str(out), "--resolution", "96"]) == 0
    mesh = trimesh.load(out, process=False)
    summary = _summary(capsys)
    step = json.loads((fit_run / "config.json").read_text())["derived"]["step_size"]
    assert summary["level"] == pytest.approx(math.log(2) / step)  # opacity 0.5 over one of the fit's steps
    # sigma = level at 400 (r0 - r) + 20
    r0 = radius - (summary["level"] - 20.0) / 400.0
    radii = np.linalg.norm(mesh.vertices - centre.numpy(), axis=1)
    assert np.abs(radii - r0).max() < 0.01 * r0
    np.testing.assert_allclose(mesh.vertices.mean(0), centre.numpy(), atol=2e-3)


def test_ndc_fit_exports_a_point_cloud_in_the_units_of_poses_bounds(tmp_path, capsys, monkeypatch):
    """Rendered NDC depth t' = 0.7 everywhere: z' = -1 + 2 t' = 0.4, so z = 2 / (1 - z') = 10 / 3 in the
    rescaled world (near plane 1), 1.5 x that = 5 in poses_bounds.npy's units (bd_factor 0.75, min bound 2):
    every point lies 5 in front of the camera plane z = 0, along -back."""
    from tiny_data import make_llff_scene

    from anerf.models.nerf_model import NeRFModel

    scene = make_llff_scene(tmp_path / "llff")
    run = tmp_path / "ndc"
    assert main(["fit", str(scene), "--out", str(run), "--iters", "2", "--preset", "grid", "--rays", "64",
                 "--eval-views", "1", "--quiet"]) == 0
    assert main(["export-mesh", str(run), "--out", str(tmp_path / "cloud.obj")]) == 2
    assert "point cloud" in capsys.readouterr().err

    def flat(self, origins, *args, **kwargs):
        n = origins.shape[0]
        return {"rgb": torch.full((n, 3), 0.25), "depth": torch.full((n,), 0.7), "opacity": torch.ones(n)}

    monkeypatch.setattr(NeRFModel, "render", flat)
    out = tmp_path / "cloud.ply"
    assert main(["export-mesh", str(run), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "point cloud" in captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    cloud = trimesh.load(out)
    assert summary["points"] == len(cloud.vertices) == 17 * 12 * 9  # the 17 training views of 20, every pixel
    np.testing.assert_allclose(cloud.vertices[:, 2], -5.0, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(cloud.colors)[:, :3], 64)


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    from tiny_data import prepare_posed_chairs

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs") / "c", objects=2, views=4, resolution=16)


@pytest.mark.parametrize("model", ["mlp", "triplane", "platonicgan"])
def test_generators_with_a_density_export_their_identities(model, collection, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", str(collection), "--out", str(run), *TINY_GAN, *GAN_PRESETS[model]]) == 0
    capsys.readouterr()
    out = tmp_path / "g.ply"
    assert main(["export-mesh", str(run), "--out", str(out), "--resolution", "32", "--seed", "3",
                 "--identity", "0", "2", "--level", "1e-3"]) == 0
    summary = _summary(capsys)
    assert summary["kind"] == "gan" and summary["model"] == model and summary["seed"] == 3
    assert [m["identity"] for m in summary["meshes"]] == [0, 2]
    box = np.array(summary["box"])
    paths = [tmp_path / "g_id0.ply", tmp_path / "g_id2.ply"]
    for p in paths:
        mesh = trimesh.load(p, process=False)
        assert mesh.visual.kind == "vertex" and len(mesh.faces) > 0
        pad = (box[1] - box[0]).max() / 32
        assert (mesh.bounds[0] >= box[0] - pad - 1e-6).all() and (mesh.bounds[1] <= box[1] + pad + 1e-6).all()
    # the same seed and identity give the same mesh (the codes of anerf sample --seed 3)
    assert main(["export-mesh", str(run), "--out", str(tmp_path / "again.ply"), "--resolution", "32", "--seed", "3",
                 "--identity", "2", "--level", "1e-3"]) == 0
    np.testing.assert_array_equal(trimesh.load(tmp_path / "again.ply", process=False).vertices,
                                  trimesh.load(paths[1], process=False).vertices)
    if model == "triplane":
        samples = tmp_path / "samples"
        assert main(["sample", str(run), "--n", "2", "--out", str(samples), "--no-orbit"]) == 0
        written = _summary(capsys)
        assert written.get("meshes") == str(samples / "meshes.png"), written
        from PIL import Image

        picture = np.asarray(Image.open(samples / "meshes.png"))
        assert picture.shape[1] == 4 * 96 + 3 * 2  # two identities x two views side by side


@pytest.mark.parametrize("model", ["hologan", "gan2d"])
def test_generators_without_a_density_exit_2_saying_why(model, collection, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", str(collection), "--out", str(run), *TINY_GAN, *GAN_PRESETS[model]]) == 0
    capsys.readouterr()
    assert main(["export-mesh", str(run), "--out", str(tmp_path / "g.ply")]) == 2
    err = capsys.readouterr().err
    assert "cannot be exported as a mesh" in err and ("2D GAN" in err or "HoloGAN" in err)


def test_bad_input_exits_2(fit_run, tmp_path, capsys):
    assert main(["export-mesh", str(tmp_path / "nothing"), "--out", str(tmp_path / "m.ply")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert main(["export-mesh", str(fit_run), "--out", str(tmp_path / "m.stl")]) == 2
    assert ".ply, .obj, .glb" in capsys.readouterr().err
    empty = tmp_path / "no_ckpt"
    empty.mkdir()
    (empty / "config.json").write_text((fit_run / "config.json").read_text())
    assert main(["export-mesh", str(empty), "--out", str(tmp_path / "m.ply")]) == 2
    assert "checkpoints" in capsys.readouterr().err
    # the 2-step fit is fog far below the opacity-0.5 level: nothing crosses it
    assert main(["export-mesh", str(fit_run), "--out", str(tmp_path / "m.ply"), "--resolution", "16"]) == 2
    err = capsys.readouterr().err
    assert "nothing in the field crosses the level" in err and str(fit_run) in err
