"""A prepared collection's meshes rebuilt from its manifests, in the dataset's (the generator's) frame."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import trimesh

from anerf.data.meshes import build_chair_mesh, normalise_mesh, sample_chair_params
from anerf.data.object_meshes import collection_meshes
from anerf.data.prepare import MeshSource, PrepareOptions, procedural_sources
from anerf.data.prepare_collection import prepare_collection


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """Two procedural chairs and a box read through a path relative to the directory prepare ran in."""
    root = tmp_path_factory.mktemp("object_meshes")
    (root / "meshes").mkdir()
    trimesh.creation.box(extents=(2.0, 1.0, 0.5)).export(root / "meshes" / "box.ply")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        sources = procedural_sources(2) + [MeshSource("box", path=root.joinpath("meshes/box.ply").relative_to(root))]
        assert not sources[-1].path.is_absolute()
        prepare_collection(sources, root / "data", PrepareOptions(views=1, resolution=8, split=(1.0, 0.0, 0.0)),
                           show_progress=False)
    finally:
        os.chdir(cwd)
    return root / "data"


def test_the_meshes_come_back_in_the_dataset_frame(prepared):
    manifest = json.loads((prepared / "box" / "manifest.json").read_text())
    assert os.path.isabs(manifest["source"]["path"])  # a relative path would be lost with the working directory
    real = collection_meshes(prepared)
    assert real.ids == ["chair_00000", "chair_00001", "box"] and real.skipped == {}
    for seed, mesh in enumerate(real.meshes[:2]):  # the chair built from its recorded parameters, normalised
        expected, _ = normalise_mesh(build_chair_mesh(sample_chair_params(seed), normalise=False), mode="sphere")
        assert np.allclose(mesh.vertices, expected.vertices, atol=1e-9)
    box = real.meshes[2]
    # sphere normalisation: centred, the farthest corner at radius 1 (half-diagonal of 2 x 1 x 0.5 -> 1)
    assert np.allclose(box.bounds, np.array([[-2.0, -1.0, -0.5], [2.0, 1.0, 0.5]]) / np.sqrt(5.25), atol=1e-9)
    # a subset, deterministic by seed
    two = collection_meshes(prepared, max_objects=2, seed=3)
    assert len(two) == 2 and two.ids == collection_meshes(prepared, max_objects=2, seed=3).ids


def test_objects_that_cannot_be_rebuilt_are_left_out_with_the_reason(prepared, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(prepared, old)
    path = old / "chair_00001" / "manifest.json"
    manifest = json.loads(path.read_text())
    del manifest["normalisation"]  # as written before the normalisation was recorded
    path.write_text(json.dumps(manifest))
    path = old / "box" / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["source"]["path"] = str(tmp_path / "moved.ply")
    path.write_text(json.dumps(manifest))
    real = collection_meshes(old)
    assert real.ids == ["chair_00000"]
    assert real.skipped == {"chair_00001": "manifest records no mesh normalisation",
                            "box": f"mesh file {tmp_path / 'moved.ply'} not found"}
    with pytest.raises(ValueError, match="not a prepared dataset"):
        collection_meshes(tmp_path)
