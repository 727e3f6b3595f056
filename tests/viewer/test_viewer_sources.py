"""anerf.viewer.sources: what anerf view shows, without a server -- detection of the three kinds of path,
renders from browser cameras, shape / appearance seeds, dataset cameras and images."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from anerf.viewer.sources import (
    DatasetSource,
    FittedSceneSource,
    GeneratorSource,
    ViewCamera,
    ViewerError,
    matrix_to_wxyz,
    open_source,
    wxyz_to_matrix,
)


# ----------------------------------------------------------------------------- detection
def test_each_kind_of_path_opens_its_source(tiny_fit_run, tiny_gan_run, tiny_scene, tiny_chairs):
    assert isinstance(open_source(tiny_fit_run), FittedSceneSource)
    assert isinstance(open_source(tiny_gan_run), GeneratorSource)
    assert isinstance(open_source(tiny_scene), DatasetSource)
    assert isinstance(open_source(tiny_scene / "transforms_train.json"), DatasetSource)
    assert isinstance(open_source(tiny_chairs), DatasetSource)  # a prepared collection: its first object


def test_paths_that_are_none_of_them_are_refused_naming_the_path(tmp_path, tiny_fit_run):
    with pytest.raises(ViewerError, match=f"{tmp_path / 'nope'}: no such file or folder"):
        open_source(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ViewerError, match=f"{tmp_path / 'empty'}: nothing to view here.*anerf fit.*transforms"):
        open_source(tmp_path / "empty")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "config.json").write_text(json.dumps({"kind": "mystery"}))
    with pytest.raises(ViewerError, match=r"other/config\.json: field 'kind' is 'mystery'"):
        open_source(tmp_path / "other")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "config.json").write_text("{not json")
    with pytest.raises(ViewerError, match=r"broken/config\.json: not a readable JSON file"):
        open_source(tmp_path / "broken")
    started = tmp_path / "started"
    started.mkdir()
    shutil.copy(tiny_fit_run / "config.json", started / "config.json")  # a run without a checkpoint yet
    with pytest.raises(ViewerError, match=f"{started}.*no config.json / checkpoints"):
        open_source(started)


def test_object_picks_an_object_of_a_collection_by_name_or_index(tiny_chairs):
    index = json.loads((tiny_chairs / "index.json").read_text())
    names = [o["id"] for o in index["objects"]]
    by_index = open_source(tiny_chairs, obj="1")
    by_name = open_source(tiny_chairs, obj=names[1])
    first = open_source(tiny_chairs)
    assert names[1] in by_index.title and by_index.title == by_name.title != first.title
    with pytest.raises(ViewerError, match=r"index\.json: no object 'chair_99'"):
        open_source(tiny_chairs, obj="chair_99")


# ----------------------------------------------------------------------------- cameras
def test_quaternions_round_trip_and_match_the_rotation_they_encode():
    gen = np.random.default_rng(0)
    for q in gen.normal(size=(20, 4)):
        q /= np.linalg.norm(q)
        r = wxyz_to_matrix(q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r), 1.0)
        back = matrix_to_wxyz(r)
        assert np.allclose(back, q, atol=1e-9) or np.allclose(back, -q, atol=1e-9)
    # 90 degrees about z: x -> y
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(wxyz_to_matrix(q) @ [1, 0, 0], [0, 1, 0])


def test_view_camera_intrinsics_follow_the_vertical_fov_and_aspect():
    cam = ViewCamera(np.eye(4), np.radians(60.0), 16 / 9)
    cams = cam.cameras(90)
    assert (cams.width, cams.height) == (160, 90)
    assert np.isclose(float(cams.intrinsics.fy[0]), 45 / np.tan(np.radians(30)), rtol=1e-6)
    assert np.isclose(float(cams.intrinsics.fx[0]), float(cams.intrinsics.fy[0]), rtol=1e-6)  # square pixels
    assert float(cams.intrinsics.cx[0]) == 79.5 and float(cams.intrinsics.cy[0]) == 44.5


# ----------------------------------------------------------------------------- fitted scenes
def _train_view(source: FittedSceneSource, i: int = 0) -> ViewCamera:
    cams = source.data.train
    fov_y = float(2 * torch.atan((cams.height / 2) / cams.intrinsics.fy[i]))
    return ViewCamera(cams.c2w[i].double().numpy(), fov_y, cams.width / cams.height)


def test_a_fitted_scene_renders_a_training_camera_as_anerf_render_does(tiny_fit_run):
    from anerf.train.fitted import render_views

    source = open_source(tiny_fit_run)
    cams = source.data.train
    image = source.render(_train_view(source), cams.height)
    assert image.shape == (cams.height, cams.width, 3) and image.dtype == np.uint8
    rgb, _, _ = render_views(source.model, cams[0:1], source.data, source.background, source.chunk)
    expected = (rgb[0].numpy() * 255 + 0.5).astype(np.uint8)
    assert np.abs(image.astype(int) - expected.astype(int)).max() <= 1
    assert image.std() > 0  # not a blank frame
    # another camera, another image; any size
    assert not np.array_equal(source.render(_train_view(source, 1), cams.height), image)
    assert source.render(_train_view(source), 4).shape == (4, 4, 3)


def test_a_fitted_render_stops_between_chunks_when_the_camera_moves_on(tiny_fit_run):
    source = FittedSceneSource(tiny_fit_run, chunk=16)
    calls = []

    def abort() -> bool:
        calls.append(1)
        return len(calls) > 2

    assert source.render(_train_view(source), 10, abort=abort) is None
    assert len(calls) == 3  # checked before every chunk: 100 rays, 16 a chunk, stopped at the third


# ----------------------------------------------------------------------------- generators
def test_shape_and_appearance_seeds_set_their_own_part_of_the_code(tiny_gan_run):
    source = open_source(tiny_gan_run)
    assert source.free_camera and source.shape_dim == 4 and source.appearance_dim == 2
    zs0, za0 = source.codes()
    source.appearance_seed = 7
    zs1, za1 = source.codes()
    assert torch.equal(zs0, zs1) and not torch.equal(za0, za1)
    source.shape_seed = 7
    zs2, za2 = source.codes()
    assert not torch.equal(zs1, zs2) and torch.equal(za1, za2)


def test_a_generator_renders_its_canonical_view_as_anerf_sample_does_and_any_camera_size(tiny_gan_run):
    from anerf.geometry import look_at

    source = open_source(tiny_gan_run)
    s = source.setup
    c2w = look_at(torch.tensor(s.position), torch.tensor(s.look_at), up=torch.tensor(s.up)).numpy()
    h, w = source.G.resolution
    image = source.render(ViewCamera(c2w, s.fov_y, w / h), h)
    zs, za = source.codes()
    with torch.no_grad():
        ref = source.G.render(zs, za, torch.as_tensor(c2w, dtype=torch.float32)[None], None, training=False)
    expected = (ref["rgb"][0].permute(1, 2, 0).clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    assert np.abs(image.astype(int) - expected.astype(int)).max() <= 1
    assert source.G.intrinsics.height == h  # the swap is undone
    big = source.render(ViewCamera(c2w, s.fov_y, 2.0), 24)
    assert big.shape == (24, 48, 3)
    source.shape_seed = 5
    assert not np.array_equal(source.render(ViewCamera(c2w, s.fov_y, w / h), h), image)


# ----------------------------------------------------------------------------- datasets
def test_a_dataset_lists_every_split_with_its_cameras_and_images(tiny_scene):
    source = open_source(tiny_scene)
    meta = json.loads((tiny_scene / "transforms.json").read_text())
    expected = {s: len(meta[f"{s}_filenames"]) for s in ("train", "val", "test")}
    assert source.splits == expected
    frames = {f["file_path"]: f for f in meta["frames"]}
    for v in source.views:  # OpenCV pose = the Blender matrix with y and z flipped
        gl = np.asarray(frames[v.name]["transform_matrix"])
        assert np.allclose(v.c2w[:3, 3], gl[:3, 3]) and np.allclose(v.c2w[:3, :3], gl[:3, :3] * [1, -1, -1])
    thumb = source.thumbnail(0, height=8)
    assert thumb.shape == (8, 8, 3) and thumb.dtype == np.uint8 and thumb.std() > 0
    assert source.thumbnail(0, height=64).shape == (10, 10, 3)  # never enlarged
    # up: the cameras' mean image-up; they look at the scene box's centre
    assert source.setup.up[2] > 0.5 and np.allclose(source.setup.look_at, np.mean(meta["aabb"], 0))


def test_a_dataset_without_images_shows_empty_frustums(tiny_scene, tmp_path):
    shutil.copytree(tiny_scene, tmp_path / "s")
    shutil.rmtree(tmp_path / "s" / "train")
    source = open_source(tmp_path / "s")
    assert len(source.views) == sum(source.splits.values()) > 0
    missing = [i for i, v in enumerate(source.views) if v.image_path is None]
    assert missing and source.thumbnail(missing[0]) is None


def test_llff_cameras_split_into_train_and_held_out_views(shared_data):
    source = open_source(shared_data / "llff_fern")
    assert source.splits["train"] + source.splits["test"] == 20 and source.splits["test"] >= 1
    assert source.size == (504, 378)


def test_a_3d_chairs_tree_shows_one_model_at_a_time(tmp_path):
    import imageio.v3 as iio

    from anerf.data.parsers import parse_chairs3d

    for model, names in {"m1": ["image_000_p020_t000_r096.png", "image_001_p020_t090_r096.png"],
                         "m2": ["image_000_p030_t180_r096.png"]}.items():
        renders = tmp_path / "rendered_chairs" / model / "renders"
        renders.mkdir(parents=True)
        for n in names:
            iio.imwrite(renders / n, np.full((6, 6, 3), 128, np.uint8))
    first, second = open_source(tmp_path), open_source(tmp_path, obj="m2")
    assert len(first.views) == 2 and len(second.views) == 1 and "model m2" in second.title
    expected = parse_chairs3d(tmp_path, ["m2"]).cameras.c2w[0].double().numpy()
    assert np.allclose(second.views[0].c2w, expected)
    assert np.allclose(first.setup.look_at, 0.0)  # the renders look at the origin
    with pytest.raises(ViewerError, match="no object 'm3'"):
        open_source(tmp_path, obj="m3")
