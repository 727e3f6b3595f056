"""A dataset from ``anerf prepare`` loads in nerfstudio and nerf-pytorch as they read files.

Neither tool is installed here (nerfstudio pulls a CUDA stack, nerf-pytorch is a script), so
each reader's path, split and unit rules are written down below, from their loaders'
documented behaviour, and applied to prepared datasets:

nerfstudio ``nerfstudio-data`` (``NerfstudioDataParser``):
  N1. given a folder it opens ``DIR/transforms.json`` (a ``.json`` path: that file, its folder
      is the data dir); nothing else is looked at.
  N2. ``file_path`` (and ``depth_file_path``, ``mask_path``) is a path relative to the data dir,
      opened as written: no extension is appended.
  N3. intrinsics ``fl_x fl_y cx cy w h`` at file level or in every frame; pixel centres at
      +0.5 (a centred principal point is ``cx = w / 2``).
  N4. when any of ``train_filenames`` / ``val_filenames`` / ``test_filenames`` exists, the split
      asked for must have its list, every listed name must be some frame's file (``./`` is
      ignored, as pathlib does), and those frames form the split (no re-splitting).
  N5. ``mask_path`` present in some frames must be present in all; a mask is read as a bool
      image and pixels that are 0 are *ignored* in training.
  N6. ``depth_file_path`` (in all frames or none): ``.npy`` is loaded and multiplied by the
      parser's ``depth_unit_scale_factor`` (default 1e-3, a command-line option; the key in the
      json is not read); other files are read as 16-bit images times the same factor.
nerfstudio ``blender-data`` (``BlenderDataParser``):
  B1. opens ``DIR/transforms_{split}.json`` for train and the eval split (val; test in test mode).
  B2. image = ``DIR / (file_path with every "./" removed + ".png")``.
  B3. the first frame's image gives H, W (a split without frames fails here);
      ``focal = 0.5 W / tan(0.5 camera_angle_x)``, ``cx = W / 2``.
nerf-pytorch ``load_blender_data(basedir, testskip)``:
  P1. reads ``transforms_train.json``, ``transforms_val.json`` and ``transforms_test.json``
      (all three must exist).
  P2. image = ``os.path.join(basedir, file_path + ".png")``; frames ``[::testskip]`` for val /
      test; the splits' images are concatenated, so none may be empty and all share one shape.
  P3. ``focal = 0.5 W / tan(0.5 camera_angle_x)`` with ``camera_angle_x`` of the last file read
      (test); ``--white_bkgd`` needs RGBA images (alpha is the last channel).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from anerf.data.parsers import parse_blender
from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object

SPLITS = ("train", "val", "test")


def _prepare(folder: Path, views: int, **kw) -> Path:
    options = PrepareOptions(views=views, resolution=32, sampler="hemisphere", sampler_options={"radius": 2.5},
                             seed=5, **kw)
    assert prepare_object(MeshSource("chair_00003", chair_seed=3), folder, options)["status"] == "ok"
    return folder


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("readers")
    out = {f"views{n}": _prepare(root / f"views{n}", n) for n in (1, 2, 4, 10)}
    out["png16"] = _prepare(root / "png16", 10, depth_format="png16")
    out["png16_cm"] = _prepare(root / "png16_cm", 4, depth_format="png16", depth_png_scale=100.0)
    return out


# ---------------------------------------------------------------- the readers' rules, as code

def nerfstudio_read(data: Path, split: str, depth_unit_scale_factor: float = 1e-3) -> dict:
    """Rules N1-N6: image / depth / mask files and intrinsics of one split."""
    if data.suffix == ".json":
        meta, data_dir = json.loads(data.read_text()), data.parent
    else:
        meta, data_dir = json.loads((data / "transforms.json").read_text()), data  # N1
    frames = meta["frames"]
    images = [data_dir / Path(f["file_path"]) for f in frames]  # N2: as written
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):  # N3
        assert key in meta or all(key in f for f in frames), key
    masks = [data_dir / Path(f["mask_path"]) for f in frames if "mask_path" in f]
    depths = [data_dir / Path(f["depth_file_path"]) for f in frames if "depth_file_path" in f]
    assert len(masks) in (0, len(frames)) and len(depths) in (0, len(frames))  # N5, N6
    has_lists = any(f"{s}_filenames" in meta for s in SPLITS)
    if has_lists:  # N4
        assert f"{split}_filenames" in meta, f"the dataset's list of filenames for split {split} is missing"
        listed = {data_dir / Path(x) for x in meta[f"{split}_filenames"]}
        assert not listed - set(images), f"some filenames for split {split} were not found"
        idx = [i for i, p in enumerate(images) if p in listed]
    else:
        idx = list(range(len(frames)))  # (re-split by fraction: what the issue complained about)
    out = {"images": [images[i] for i in idx], "masks": [masks[i] for i in idx] if masks else None,
           "depth": None, "meta": meta, "frames": [frames[i] for i in idx]}
    if depths:  # N6
        arrays = []
        for i in idx:
            p = depths[i]
            if p.suffix == ".npy":
                arrays.append(np.load(p).astype(np.float32) * depth_unit_scale_factor)
            else:
                raw = iio.imread(p)
                assert raw.dtype == np.uint16
                arrays.append(raw.astype(np.float32) * depth_unit_scale_factor)
        out["depth"] = arrays
    return out


def nerfstudio_blender_read(data: Path, split: str) -> dict:
    """Rules B1-B3."""
    meta = json.loads((data / f"transforms_{split}.json").read_text())  # B1
    images = [data / Path(f["file_path"].replace("./", "") + ".png") for f in meta["frames"]]  # B2
    h, w = iio.imread(images[0]).shape[:2]  # B3 (IndexError on an empty split)
    focal = 0.5 * w / np.tan(0.5 * float(meta["camera_angle_x"]))
    return {"images": images, "focal": focal, "cx": w / 2.0, "hw": (h, w)}


def nerf_pytorch_load_blender(basedir: Path, testskip: int = 8) -> dict:
    """Rules P1-P3 (``load_blender_data``), returning what its caller uses."""
    metas = {s: json.loads((basedir / f"transforms_{s}.json").read_text()) for s in SPLITS}  # P1
    all_imgs, counts = [], [0]
    for s in SPLITS:
        skip = 1 if s == "train" or testskip == 0 else testskip
        imgs = [iio.imread(os.path.join(basedir, f["file_path"] + ".png")) for f in metas[s]["frames"][::skip]]  # P2
        imgs = (np.array(imgs) / 255.0).astype(np.float32)
        counts.append(counts[-1] + imgs.shape[0])
        all_imgs.append(imgs)
    imgs = np.concatenate(all_imgs, 0)  # P2: fails on an empty split (shape (0,))
    h, w = imgs[0].shape[:2]
    focal = 0.5 * w / np.tan(0.5 * float(metas["test"]["camera_angle_x"]))  # P3
    i_split = [np.arange(counts[i], counts[i + 1]) for i in range(3)]
    return {"imgs": imgs, "hw": (h, w), "focal": focal, "i_split": i_split}


# ---------------------------------------------------------------- tests

@pytest.mark.parametrize("name", ["views1", "views2", "views4", "views10", "png16"])
def test_nerfstudio_reads_every_split_without_resplitting(datasets, name):
    data = datasets[name]
    manifest = json.loads((data / "manifest.json").read_text())
    seen = {}
    for split in SPLITS:
        r = nerfstudio_read(data, split)
        assert r["images"], split  # never an empty split
        assert all(p.is_file() for p in r["images"])
        assert len(r["images"]) == manifest["views"][split]
        seen[split] = set(r["images"])
        assert r["masks"] is None  # N5: our foreground masks are not offered as "ignore" masks
        assert all((data / f["foreground_mask_path"]).is_file() for f in r["frames"])
        m = r["meta"]
        assert m["cx"] == pytest.approx(m["w"] / 2) and m["cy"] == pytest.approx(m["h"] / 2)  # N3: centred
    assert len(json.loads((data / "transforms.json").read_text())["frames"]) == manifest["options"]["views"]
    if manifest["options"]["views"] >= 3:  # held-out views really are held out
        assert not seen["train"] & seen["val"] and not seen["train"] & seen["test"] and not seen["val"] & seen["test"]


@pytest.mark.parametrize("name", ["views10", "png16"])
def test_nerfstudio_depth_is_world_units_with_its_default_factor(datasets, name):
    """N6 with the default 1e-3: depth equals our own reader's metric depth and lies where the
    object can be (cameras at radius 2.5, object inside the unit sphere)."""
    from anerf.data.depth_views import load_depth_views

    data = datasets[name]
    r = nerfstudio_read(data, "train")
    ours = load_depth_views(data, "train", load_rgb=False)
    assert len(r["depth"]) == len(ours.depth)
    for d_ns, d_ours, f in zip(r["depth"], ours.depth.numpy(), r["frames"]):
        fg = iio.imread(data / f["foreground_mask_path"]) > 127
        assert fg.any()
        assert d_ns[fg].min() > 2.5 - 1.0 - 1e-3 and d_ns[fg].max() < 2.5 + 1.0
        assert (d_ns[~fg] == 0).all()
        tol = 1e-6 if name == "views10" else 0.5e-3 + 1e-6  # png: millimetre steps
        np.testing.assert_allclose(d_ns, d_ours, atol=tol, rtol=1e-6)


def test_png_depth_in_other_units_writes_the_flag(datasets):
    """A --depth-png-scale other than 1000 cannot meet nerfstudio's default: the file says which flag to pass."""
    data = datasets["png16_cm"]
    meta = json.loads((data / "transforms.json").read_text())
    assert meta["depth_unit_scale_factor"] == pytest.approx(0.01)
    assert meta["nerfstudio_depth_flag"] == "nerfstudio-data --depth-unit-scale-factor 0.01"
    r = nerfstudio_read(data, "train", depth_unit_scale_factor=0.01)
    d = r["depth"][0]
    assert d[d > 0].min() > 1.5 - 0.01 and d.max() < 3.5
    assert "nerfstudio_depth_flag" not in json.loads((datasets["views10"] / "transforms.json").read_text())


@pytest.mark.parametrize("name", ["views1", "views2", "views4", "views10"])
def test_nerfstudio_blender_parser_finds_every_image(datasets, name):
    data = datasets[name]
    for split in ("train", "val", "test"):
        r = nerfstudio_blender_read(data, split)
        assert r["images"] and all(p.is_file() for p in r["images"]), split
        scene = parse_blender(data, split, require_images=True)  # our parser: the same frames and focal
        assert [p.resolve() for p in scene.image_paths] == [p.resolve() for p in r["images"]]
        assert scene.cameras.intrinsics.fx[0].item() == pytest.approx(r["focal"], rel=1e-6)
        # their cx = W / 2 with pixel centres at +0.5 is our (W - 1) / 2
        assert scene.cameras.intrinsics.cx[0].item() == pytest.approx(r["cx"] - 0.5)


@pytest.mark.parametrize("name", ["views1", "views2", "views4", "views10"])
def test_nerf_pytorch_load_blender(datasets, name):
    data = datasets[name]
    out = nerf_pytorch_load_blender(data, testskip=8)
    manifest = json.loads((data / "manifest.json").read_text())
    assert out["hw"] == (32, 32) and out["imgs"].shape[-1] == 4  # RGBA for --white_bkgd
    assert all(len(i) >= 1 for i in out["i_split"])
    assert len(out["i_split"][0]) == manifest["views"]["train"]
    fov = manifest["fov_deg"]
    assert out["focal"] == pytest.approx(16 / math.tan(math.radians(fov) / 2), rel=1e-6)


def test_our_parser_reads_nerfstudio_split_lists(datasets):
    data = datasets["views10"]
    meta = json.loads((data / "transforms.json").read_text())
    everything = parse_blender(data / "transforms.json")  # a file: all of its frames
    assert len(everything) == 10
    ns_only = data.parent / "ns_only"
    ns_only.mkdir()
    for p in data.rglob("*"):  # a copy with the nerfstudio file only: the folder reads its split lists
        if p.is_file() and not p.name.startswith("transforms_"):
            (ns_only / p.relative_to(data)).parent.mkdir(parents=True, exist_ok=True)
            (ns_only / p.relative_to(data)).write_bytes(p.read_bytes())
    for split in SPLITS:
        scene = parse_blender(ns_only, split, require_images=True)
        assert [Path(n).as_posix() for n in scene.names] == meta[f"{split}_filenames"]
        blender = parse_blender(data, split)
        np.testing.assert_allclose(scene.cameras.c2w.numpy(), blender.cameras.c2w.numpy(), atol=1e-6)
        np.testing.assert_allclose(scene.cameras.intrinsics.K.numpy(), blender.cameras.intrinsics.K.numpy(),
                                   atol=1e-5)


def test_our_parser_accepts_file_path_with_and_without_extension(datasets, tmp_path):
    data = datasets["views4"]
    meta = json.loads((data / "transforms_train.json").read_text())
    assert not meta["frames"][0]["file_path"].endswith(".png")
    with_ext = dict(meta, frames=[dict(f, file_path=f["file_path"] + ".png") for f in meta["frames"]])
    (data / "with_ext.json").write_text(json.dumps(with_ext))
    a = parse_blender(data / "transforms_train.json", require_images=True)
    b = parse_blender(data / "with_ext.json", require_images=True)
    assert a.image_paths == b.image_paths
    (data / "with_ext.json").unlink()


@pytest.mark.parametrize("views", [1, 2])
def test_tiny_datasets_fit_and_view(datasets, views, tmp_path, capsys):
    """--views 1 / 2: anerf view-poses (all splits) and anerf fit accept the dataset."""
    from anerf.cli import main

    data = datasets[f"views{views}"]
    assert main(["view-poses", str(data), "--out", str(tmp_path / "poses.png")]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["cameras"] == views
    assert main(["fit", str(data), "--out", str(tmp_path / "run"), "--preset", "fast", "--iters", "2",
                 "--rays", "64", "--eval-views", "1", "--quiet"]) == 0
    assert (tmp_path / "run" / "checkpoints" / "latest.pt").is_file()


def test_older_format_folder_resumes_only_when_no_object_is_half_written(tmp_path):
    from anerf.data.prepare import procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    opts = PrepareOptions(views=3, resolution=16, sampler="hemisphere", sampler_options={"radius": 2.5})
    sources = procedural_sources(2)
    prepare_collection(sources, tmp_path, opts, show_progress=False)
    record = json.loads((tmp_path / "prepare.json").read_text())
    record["tool_version"] = "anerf-prepare 0.1.0 (format 1)"
    (tmp_path / "prepare.json").write_text(json.dumps(record))
    # finished objects: skipped, the rerun goes through
    index = prepare_collection(sources, tmp_path, opts, show_progress=False)
    assert index["views_rendered"] == 0 and len(index["objects"]) == 2
    (tmp_path / "prepare.json").write_text(json.dumps(record))
    (tmp_path / "chair_00001" / "manifest.json").unlink()  # half-written by the old version
    with pytest.raises(ValueError, match="unfinished objects of dataset format 1"):
        prepare_collection(sources, tmp_path, opts, show_progress=False)
