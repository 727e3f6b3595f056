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
