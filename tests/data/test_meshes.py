"""Mesh loading and normalisation (anerf.data.meshes.loading), on the shared real meshes."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from trimesh.visual import ColorVisuals, TextureVisuals

from anerf.data.meshes import (
    DEFAULT_COLOR,
    MeshError,
    MeshNormalisation,
    load_mesh,
    normalise_mesh,
    rotate_y_up_to_z_up,
)

# (path under shared/data/meshes, faces, vertices as stored in the file); numbers from the README
SHARED_MESHES = [
    ("trimesh/chair_model.obj", 12756, None),
    ("trimesh/chair.zip", 3006, 1509),
    ("trimesh/bunny.ply", 16301, 8171),
    ("trimesh/fuze.obj", 1000, None),
    ("trimesh/teapot.stl", 894, None),
    ("modelnet/chair_0001.off", 2234, 2382),
    ("modelnet/sofa_0005.off", 284, 546),
]


@pytest.fixture(scope="module")
def meshes_dir(shared_data: Path) -> Path:
    path = shared_data / "meshes"
    if not path.is_dir():
        pytest.skip(f"shared meshes not found at {path}")
    return path


def _load_quiet(path: Path, **kwargs) -> trimesh.Trimesh:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # chair_model.obj's missing .mtl
        return load_mesh(path, **kwargs)


# --------------------------------------------------------------------------- real files


@pytest.mark.parametrize("rel, n_faces, n_vertices", SHARED_MESHES)
def test_shared_meshes_load_with_file_face_counts(meshes_dir, rel, n_faces, n_vertices):
    mesh = _load_quiet(meshes_dir / rel)
    assert isinstance(mesh, trimesh.Trimesh)
    assert len(mesh.faces) == n_faces
    assert np.all(np.isfinite(mesh.vertices))
    assert mesh.visual.kind in ("texture", "vertex", "face")  # always something to render
    assert Path(mesh.metadata["file_path"]) == (meshes_dir / rel).resolve()
    if n_vertices is not None:  # process=False keeps the file's vertices
        assert len(_load_quiet(meshes_dir / rel, process=False).vertices) == n_vertices


def test_missing_mtl_warns_and_loads_with_default_colour(meshes_dir):
    path = meshes_dir / "trimesh/chair_model.obj"
    with pytest.warns(UserWarning, match=r"model\.mtl"):
        mesh = load_mesh(path)
    assert len(mesh.faces) == 12756
    assert isinstance(mesh.visual, ColorVisuals) and mesh.visual.kind == "vertex"
    assert np.all(mesh.visual.vertex_colors == np.array(DEFAULT_COLOR, np.uint8))


def test_fuze_keeps_its_uv_texture_without_warnings(meshes_dir):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = load_mesh(meshes_dir / "trimesh/fuze.obj")
    assert isinstance(mesh.visual, TextureVisuals)
    image = mesh.visual.material.image
    assert image is not None and image.size == (1024, 1024)
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
    # the texture is really sampled: not a uniform colour
    colors = mesh.visual.to_color().vertex_colors
    assert np.unique(colors, axis=0).shape[0] > 10


def test_zip_archive_loads_the_obj_inside(meshes_dir):
    mesh = load_mesh(meshes_dir / "trimesh/chair.zip")
    assert len(mesh.faces) == 3006
    # its vertices carry colours in the file (all white), which are kept
    assert mesh.visual.kind == "vertex"
    assert np.all(mesh.visual.vertex_colors[:, :3] == 255)


def test_untextured_mesh_gets_default_colour(meshes_dir):
    mesh = load_mesh(meshes_dir / "trimesh/teapot.stl")
    assert mesh.visual.kind == "vertex"
    assert np.all(mesh.visual.vertex_colors == np.array(DEFAULT_COLOR, np.uint8))


def test_modelnet_keeps_original_units(meshes_dir):
    mesh = load_mesh(meshes_dir / "modelnet/chair_0001.off")
    np.testing.assert_allclose(mesh.bounds[1], [10.2, 11.64, 18.36], atol=0.05)
    np.testing.assert_allclose(mesh.bounds[0], -mesh.bounds[1], atol=1e-6)


# --------------------------------------------------------------------------- scenes


def _box(color, at) -> trimesh.Trimesh:
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.visual.vertex_colors = color
    box.apply_translation(at)
    return box


def test_glb_scene_is_flattened_with_node_transforms(tmp_path):
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="a", transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    rot[:3, 3] = [-5, 0, 0]
    scene.add_geometry(box, node_name="b", transform=rot)  # same geometry, second instance
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 24
    # instance b is rotated 90 degrees about z: its x extent is 2
    np.testing.assert_allclose(mesh.bounds, [[-6.0, -1.0, -1.5], [5.5, 1.0, 1.5]], atol=1e-6)


def test_scene_mixing_texture_and_colours_packs_one_texture(meshes_dir, tmp_path):
    fuze = load_mesh(meshes_dir / "trimesh/fuze.obj")
    red = _box([255, 0, 0, 255], [1.0, 0.0, 0.0])
    path = tmp_path / "mixed.glb"
    trimesh.Scene([red, fuze]).export(path)
    mesh = load_mesh(path, process=False)
    assert isinstance(mesh.visual, TextureVisuals) and len(mesh.faces) == 12 + 1000
    colors = mesh.visual.to_color().vertex_colors
    is_box = mesh.vertices[:, 0] > 0.4  # the fuze bottle lies within |x| < 0.04
    assert is_box.sum() == len(red.vertices)
    assert np.all(colors[is_box, :3] == [255, 0, 0])
    np.testing.assert_allclose(colors[~is_box].mean(0), fuze.visual.to_color().vertex_colors.mean(0), atol=3)


def test_up_axis_option_rotates_y_up_to_z_up(meshes_dir):
    path = meshes_dir / "trimesh/chair.zip"
    plain = load_mesh(path)
    z_up = load_mesh(path, up_axis="y")
    rotated = rotate_y_up_to_z_up(plain)
    np.testing.assert_allclose(z_up.vertices, rotated.vertices, atol=1e-12)
    # +y becomes +z, +z becomes -y
    np.testing.assert_allclose(z_up.bounds[:, 2], plain.bounds[:, 1], atol=1e-12)
    np.testing.assert_allclose(z_up.bounds[:, 1], -plain.bounds[::-1, 2], atol=1e-12)
    assert rotated is not plain and not np.allclose(plain.vertices, rotated.vertices)


# --------------------------------------------------------------------------- bad input


def _write(tmp_path: Path, name: str, data: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


@pytest.mark.parametrize(
    "name, data, match",
    [
        ("garbage.obj", "this is not\na mesh at all {]\n\x00\x01 v v v f 1 2\n", "no triangle faces"),
        ("empty.obj", "", "empty"),
        ("comments_only.obj", "# nothing here\n", "no triangle faces"),
        ("points_only.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangle faces"),
        ("degenerate.obj", "v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 3\n", "degenerate"),
        ("nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "non-finite"),
        ("inf.off", "OFF\n3 1 0\n0 0 0\n1 0 0\ninf 1 0\n3 0 1 2\n", "non-finite"),
        ("bad_index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "could not read"),
        ("truncated.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n", "could not read"),
        ("mesh.unknownext", "1 2 3", "could not read"),
    ],
)
def test_bad_files_raise_mesh_error_naming_the_file(tmp_path, name, data, match):
    path = _write(tmp_path, name, data)
    with pytest.raises(MeshError, match=match) as info:
        load_mesh(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_missing_file_raises_mesh_error(tmp_path):
    path = tmp_path / "does_not_exist.obj"
    with pytest.raises(MeshError, match="not found") as info:
        load_mesh(path)
    assert str(path) in str(info.value)


def test_missing_texture_image_warns(tmp_path):
    _write(tmp_path, "m.mtl", "newmtl red\nKd 1 0 0\nmap_Kd missing.png\n")
    path = _write(
        tmp_path, "tri.obj",
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl red\nf 1/1 2/2 3/3\n",
    )
    with pytest.warns(UserWarning, match=r"missing\.png"):
        mesh = load_mesh(path)
    assert len(mesh.faces) == 1


def test_mtl_colour_without_texture_becomes_vertex_colour(tmp_path):
    _write(tmp_path, "m.mtl", "newmtl red\nKd 1 0 0\n")
    path = _write(tmp_path, "tri.obj", "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = load_mesh(path)
    assert mesh.visual.kind in ("vertex", "face")
    assert np.all(mesh.visual.vertex_colors[:, :3] == [255, 0, 0])


def test_bad_up_axis_is_rejected(meshes_dir):
    with pytest.raises(ValueError, match="up_axis"):
        load_mesh(meshes_dir / "trimesh/teapot.stl", up_axis="x")


# --------------------------------------------------------------------------- normalisation


@pytest.fixture(scope="module")
def real_meshes(meshes_dir) -> dict[str, trimesh.Trimesh]:
    return {rel: _load_quiet(meshes_dir / rel) for rel, _, _ in SHARED_MESHES}


@pytest.mark.parametrize("rel", [m[0] for m in SHARED_MESHES])
def test_cube_normalisation_fits_unit_cube(real_meshes, rel):
    mesh = real_meshes[rel]
    before = mesh.vertices.copy()
    out, norm = normalise_mesh(mesh, mode="cube")
    np.testing.assert_array_equal(mesh.vertices, before)  # input untouched
    lo, hi = out.bounds
    assert np.all(lo >= -1 - 1e-9) and np.all(hi <= 1 + 1e-9)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert np.isclose(np.max(hi - lo) / 2, 1.0, atol=1e-9)
    # the visual survives the transform
    assert out.visual.kind == mesh.visual.kind
    # invert() undoes it (relative to the object size)
    size = np.max(mesh.extents)
    assert np.max(np.abs(norm.invert(out.vertices) - mesh.vertices)) <= 1e-6 * size
    np.testing.assert_allclose(norm.apply(mesh.vertices), out.vertices, atol=1e-12)


@pytest.mark.parametrize("rel", [m[0] for m in SHARED_MESHES])
def test_sphere_normalisation_fits_unit_ball(real_meshes, rel):
    mesh = real_meshes[rel]
    out, norm = normalise_mesh(mesh, mode="sphere")
    r = np.linalg.norm(out.vertices, axis=1)
    assert np.isclose(r.max(), 1.0, atol=1e-9)
    np.testing.assert_allclose(out.bounds.mean(0), 0.0, atol=1e-9)  # bounding-box centre
    assert np.all(np.abs(out.vertices) <= 1 + 1e-9)
    size = np.max(mesh.extents)
    assert np.max(np.abs(norm.invert(out.vertices) - mesh.vertices)) <= 1e-6 * size


def test_normalisation_padding_serialisation_and_torch(real_meshes):
    mesh = real_meshes["modelnet/sofa_0005.off"]
    out, norm = normalise_mesh(mesh, mode="cube", padding=0.1)
    assert np.isclose(np.max(out.extents) / 2, 0.9)
    restored = MeshNormalisation.from_dict(json.loads(json.dumps(norm.to_dict())))
    assert restored == norm
    np.testing.assert_array_equal(restored.apply(mesh.vertices), norm.apply(mesh.vertices))
    # homogeneous matrices agree with apply / invert
    hom = np.column_stack([mesh.vertices, np.ones(len(mesh.vertices))])
    np.testing.assert_allclose((hom @ norm.matrix().T)[:, :3], out.vertices, atol=1e-12)
    np.testing.assert_allclose(norm.inverse_matrix() @ norm.matrix(), np.eye(4), atol=1e-12)
    # torch tensors in, torch tensors out (float32 kept)
    pts = torch.from_numpy(mesh.vertices).float()
    t = norm.apply(pts)
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
    np.testing.assert_allclose(t.numpy(), out.vertices, atol=1e-5)
    np.testing.assert_allclose(norm.invert(t).numpy(), mesh.vertices, rtol=1e-5, atol=1e-4)


def test_normalisation_rejects_bad_arguments(real_meshes):
    mesh = real_meshes["trimesh/teapot.stl"]
    with pytest.raises(ValueError, match="mode"):
        normalise_mesh(mesh, mode="box")
    with pytest.raises(ValueError, match="padding"):
        normalise_mesh(mesh, padding=1.0)
    point = trimesh.Trimesh(vertices=np.ones((3, 3)), faces=[[0, 1, 2]], process=False)
    with pytest.raises(MeshError):
        normalise_mesh(point)
    with pytest.raises(ValueError):
        MeshNormalisation(center=np.zeros(3), scale=0.0)
