"""load_scene_data (what ``anerf fit`` reads): nerfstudio's split lists in a folder that has only ``transforms.json``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from anerf.data.parsers import DatasetError, parse_blender
from anerf.data.scene_data import load_scene_data


def _nerfstudio_only(scene: Path, out: Path) -> Path:
    """A copy of a prepared scene with its nerfstudio transforms.json only (no transforms_*.json)."""
    shutil.copytree(scene, out)
    for f in out.glob("transforms_*.json"):
        f.unlink()
    return out


def _poses_of(folder: Path, listed: list[str]) -> torch.Tensor:
    scene = parse_blender(folder / "transforms.json")  # a file path: every frame, in file order
    keep = [i for i, n in enumerate(scene.names) if Path(n).as_posix() in {Path(x).as_posix() for x in listed}]
    return scene.cameras.c2w[keep]


def test_fit_data_of_a_nerfstudio_folder_follows_its_split_lists(tiny_scene, tmp_path):
    folder = _nerfstudio_only(tiny_scene, tmp_path / "ns")
    meta = json.loads((folder / "transforms.json").read_text())
    train_list, test_list = meta["train_filenames"], meta["test_filenames"]
    assert 0 < len(train_list) < len(meta["frames"])  # else the test could not tell
    assert not set(train_list) & set(test_list)
    data, _ = load_scene_data(folder)
    assert len(data.train) == len(train_list) and len(data.test) == len(test_list)
    assert torch.allclose(data.train.c2w, _poses_of(folder, train_list))
    assert torch.allclose(data.test.c2w, _poses_of(folder, test_list))
    # the same through the file itself
    data_f, _ = load_scene_data(folder / "transforms.json")
    assert torch.equal(data_f.train.c2w, data.train.c2w) and torch.equal(data_f.test.c2w, data.test.c2w)


def test_val_list_stands_in_for_a_missing_test_list(tiny_scene, tmp_path):
    folder = _nerfstudio_only(tiny_scene, tmp_path / "ns")
    meta = json.loads((folder / "transforms.json").read_text())
    meta["val_filenames"] = meta.pop("test_filenames")
    (folder / "transforms.json").write_text(json.dumps(meta))
    data, _ = load_scene_data(folder)
    assert torch.allclose(data.test.c2w, _poses_of(folder, meta["val_filenames"]))
    assert len(data.train) == len(meta["train_filenames"])


def test_split_lists_without_the_training_list_are_refused(tiny_scene, tmp_path):
    folder = _nerfstudio_only(tiny_scene, tmp_path / "ns")
    meta = json.loads((folder / "transforms.json").read_text())
    del meta["train_filenames"]
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"transforms\.json.*train_filenames"):
        load_scene_data(folder)


def test_without_split_lists_every_frame_trains(tiny_scene, tmp_path):
    folder = _nerfstudio_only(tiny_scene, tmp_path / "ns")
    meta = json.loads((folder / "transforms.json").read_text())
    for s in ("train", "val", "test"):
        meta.pop(f"{s}_filenames", None)
    (folder / "transforms.json").write_text(json.dumps(meta))
    data, _ = load_scene_data(folder)
    assert len(data.train) == len(meta["frames"]) and len(data.test) == len(meta["frames"])


def test_anerf_fit_trains_on_the_listed_frames_only(tiny_scene, tmp_path, capsys):
    from tiny_cli import TINY_FIT

    from anerf.cli import main

    folder = _nerfstudio_only(tiny_scene, tmp_path / "ns")
    meta = json.loads((folder / "transforms.json").read_text())
    assert main(["fit", str(folder), "--out", str(tmp_path / "run"), "--iters", "2", *TINY_FIT]) == 0
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["data_fingerprint"]["train_views"] == len(meta["train_filenames"]) < len(meta["frames"])


@pytest.mark.parametrize("count,keep,expected", [(100, 8, [0, 14, 28, 42, 57, 71, 85, 99]), (5, 3, [0, 2, 4]),
                                                 (5, 1, [0]), (5, 5, [0, 1, 2, 3, 4]), (5, 9, [0, 1, 2, 3, 4]),
                                                 (5, None, [0, 1, 2, 3, 4])])
def test_spread_subset_keeps_evenly_spaced_views(count, keep, expected):
    from anerf.data.scene_data import spread_subset

    assert spread_subset(count, keep) == expected


def test_sparse_train_views_keep_the_spread_cameras_and_every_test_view(tiny_scene):
    full, _ = load_scene_data(tiny_scene)
    assert len(full.train) == 4
    sparse, _ = load_scene_data(tiny_scene, train_views=2)
    assert len(sparse.train) == 2 and sparse.train_rgb.shape[0] == 2
    assert torch.equal(sparse.train.c2w, full.train.c2w[[0, 3]])
    assert torch.equal(sparse.train_rgb, full.train_rgb[[0, 3]])
    assert torch.equal(sparse.test.c2w, full.test.c2w)
    assert sparse.fingerprint()["train_views"] == 2


def test_anerf_fit_train_views_and_progress_renders(tiny_scene, tmp_path):
    from tiny_cli import TINY_FIT

    from anerf.cli import main

    run = tmp_path / "run"
    assert main(["fit", str(tiny_scene), "--out", str(run), "--iters", "4", "--eval-every", "2",
                 "--train-views", "3", *TINY_FIT]) == 0
    saved = json.loads((run / "config.json").read_text())
    assert saved["data_fingerprint"]["train_views"] == 3 and saved["config"]["train_views"] == 3
    # one progress picture per evaluation: the first test view at the test image size
    import imageio.v3 as iio

    pictures = sorted((run / "progress").glob("step_*.png"))
    assert [p.name for p in pictures] == ["step_0000002.png", "step_0000004.png"]
    assert iio.imread(pictures[0]).shape == (10, 10, 3)


def test_auto_background_of_images_with_alpha_follows_alpha_background(tiny_scene):
    data, background = load_scene_data(tiny_scene)
    assert data.has_alpha and background.kind == "white"
    assert load_scene_data(tiny_scene, alpha_background="random")[1].kind == "random"
    assert load_scene_data(tiny_scene, background="black", alpha_background="random")[1].kind == "black"  # named wins
