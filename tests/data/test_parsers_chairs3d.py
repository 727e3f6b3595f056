"""3D Chairs file-name poses and camera prior (anerf.data.parsers.chairs3d), on a fake tree in tmp_path."""

from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from anerf.data.parsers import (
    CHAIRS3D_FOV_DEG,
    DatasetError,
    DatasetWarning,
    parse_chairs3d,
    parse_chairs3d_filename,
)
from anerf.geometry import Chairs3DPriorSampler, chairs3d_camera_prior, check_poses

VIEWS = {  # model -> file names
    "1a2b": ["image_000_p020_t000_r096.png", "image_001_p020_t011_r096.png", "image_040_p030_t135_r096.png"],
    "9f8e": ["image_020_p020_t232_r096.png", "image_052_p030_t232_r096.png"],
}


def _make_tree(root: Path, views: dict[str, list[str]] = VIEWS, size: int = 6, extra: tuple[str, ...] = ()) -> Path:
    rng = np.random.default_rng(0)
    for model, names in views.items():
        renders = root / "rendered_chairs" / model / "renders"
        renders.mkdir(parents=True)
        for name in (*names, *extra):
            iio.imwrite(renders / name, rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    return root / "rendered_chairs"


def _angles(c2w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    c = c2w[:, :3, 3].double()
    d = c.norm(dim=-1)
    return d, torch.rad2deg(torch.asin(c[:, 2] / d)), torch.rad2deg(torch.atan2(c[:, 1], c[:, 0])) % 360


def _assert_looks_at_origin(c2w: torch.Tensor) -> None:
    c = c2w[:, :3, 3].double()
    assert torch.allclose(c2w[:, :3, 2].double(), -c / c.norm(dim=-1, keepdim=True), atol=1e-6)
    assert (c2w[:, 2, 1] < 0).all()  # camera y (image down) points down in the world: upright images
    assert check_poses(c2w, atol=1e-5) == []


def test_filename_pattern() -> None:
    assert parse_chairs3d_filename("image_001_p020_t011_r096.png") == (1, 20.0, 11.0, 96.0)
    assert parse_chairs3d_filename("image_001_p020_t011.png") is None
    assert parse_chairs3d_filename("image_001_p020_t011_r096.png.bak") is None


def test_parse_poses_from_names(tmp_path: Path) -> None:
    root = _make_tree(tmp_path)
    scene = parse_chairs3d(root)
    assert len(scene) == 5
    assert scene.view_data["model"] == ["1a2b"] * 3 + ["9f8e"] * 2
    assert scene.view_data["view_index"] == [0, 1, 40, 20, 52]
    assert scene.names[2] == "1a2b/image_040_p030_t135_r096"
    assert scene.metadata["models"] == ["1a2b", "9f8e"]
    dist, el, az = _angles(scene.cameras.c2w)
    assert torch.allclose(dist, torch.full((5,), 96.0, dtype=torch.float64), rtol=1e-5)
    assert torch.allclose(el, torch.tensor([20.0, 20.0, 30.0, 20.0, 30.0], dtype=torch.float64), atol=1e-3)
    assert torch.allclose(az, torch.tensor([0.0, 11.0, 135.0, 232.0, 232.0], dtype=torch.float64), atol=1e-3)
    assert torch.equal(scene.view_data["azimuth_deg"], torch.tensor([0.0, 11.0, 135.0, 232.0, 232.0],
                                                                     dtype=torch.float64))
    _assert_looks_at_origin(scene.cameras.c2w)
    # Azimuth 0 sits on +x, azimuth 90 would be +y: view 2 (135 deg) has x < 0 < y.
    c = scene.cameras.centers
    assert c[0, 0] > 0 and abs(c[0, 1]) < 1e-4 and c[2, 0] < 0 < c[2, 1]


def test_intrinsics_and_image_size(tmp_path: Path) -> None:
    root = _make_tree(tmp_path)
    scene = parse_chairs3d(root)
    k = scene.cameras.intrinsics
    assert (k.width, k.height) == (6, 6)  # from the first render
    assert k.fx[0].item() == pytest.approx(3.0 / math.tan(math.radians(CHAIRS3D_FOV_DEG) / 2), rel=1e-6)
    assert k.cx[0].item() == 2.5
    small = parse_chairs3d(root, image_size=3, fov_deg=60.0)
    assert (small.width, small.height) == (3, 3)
    assert small.cameras.intrinsics.fx[0].item() == pytest.approx(1.5 / math.tan(math.radians(30.0)), rel=1e-6)
    assert small.load_image(0).shape == (3, 3, 3)  # 6x6 render box-filtered to 3x3
    assert scene.load_images().shape == (5, 6, 6, 3)


def test_options(tmp_path: Path) -> None:
    root = _make_tree(tmp_path)
    scene = parse_chairs3d(tmp_path, models=["9f8e"], distance_scale=2.0 / 96.0, snap_to_prior=True,
                           azimuth_offset_deg=90.0, dtype=torch.float64)  # the parent of rendered_chairs
    assert len(scene) == 2 and scene.cameras.c2w.dtype == torch.float64
    dist, _, az = _angles(scene.cameras.c2w)
    assert torch.allclose(dist, torch.full((2,), 2.0, dtype=torch.float64))
    grid = 20 * 360.0 / 31  # t232 is the truncated k = 20 grid azimuth
    assert torch.allclose(az, torch.full((2,), (grid + 90.0) % 360, dtype=torch.float64), atol=1e-9)
    assert len(parse_chairs3d(root / "1a2b")) == 3  # a single model folder
    with pytest.raises(DatasetError, match=r"nope/renders: model render folder does not exist"):
        parse_chairs3d(root, models=["nope"])


def test_snap_restores_grid(tmp_path: Path) -> None:
    scene = parse_chairs3d(_make_tree(tmp_path), snap_to_prior=True)
    assert scene.view_data["azimuth_deg"][1].item() == pytest.approx(360.0 / 31)


def test_bad_names_skipped_with_warning_or_strict(tmp_path: Path) -> None:
    root = _make_tree(tmp_path, extra=("thumb.png", "image_003_p020_t034.png"))
    with pytest.warns(DatasetWarning, match=r"skipped 4 files .*thumb\.png.*image_003_p020_t034\.png"):
        scene = parse_chairs3d(root)
    assert len(scene) == 5 and len(scene.metadata["skipped_files"]) == 4
    with pytest.raises(DatasetError) as info:
        parse_chairs3d(root, strict=True)
    assert info.value.path.name in ("thumb.png", "image_003_p020_t034.png")
    assert str(info.value).startswith(str(info.value.path))


def test_no_renders(tmp_path: Path) -> None:
    (tmp_path / "rendered_chairs" / "m" / "renders").mkdir(parents=True)
    with pytest.raises(DatasetError, match="no renders"):
        parse_chairs3d(tmp_path)
    with pytest.raises(DatasetError, match="folder does not exist"):
        parse_chairs3d(tmp_path / "missing")


def test_garbage_render(tmp_path: Path) -> None:
    root = _make_tree(tmp_path)
    bad = root / "1a2b" / "renders" / "image_001_p020_t011_r096.png"
    bad.write_bytes(b"garbage" * 20)
    scene = parse_chairs3d(root)  # the size comes from the first render, which is intact
    with pytest.raises(DatasetError, match=rf"^{bad}: not a readable image"):
        scene.load_image(1)


# ---------------------------------------------------------------- prior and sampler
def test_camera_prior() -> None:
    prior = chairs3d_camera_prior(distance=2.0)
    assert len(prior) == 62
    el, az = prior.angles()
    assert sorted(set(el.tolist())) == [20.0, 30.0]
    assert torch.allclose(az[:31], torch.arange(31, dtype=torch.float64) * 360.0 / 31)
    assert az.max() < 360.0  # 360 excluded (it is azimuth 0)
    poses = prior.poses(dtype=torch.float64)
    dist, pel, paz = _angles(poses)
    assert torch.allclose(dist, torch.full_like(dist, 2.0))
    assert torch.allclose(pel, el, atol=1e-9) and torch.allclose(paz, az, atol=1e-9)
    _assert_looks_at_origin(poses)


def test_sampler_discrete() -> None:
    sampler = Chairs3DPriorSampler(prior=chairs3d_camera_prior(distance=2.0))
    a = sampler.sample(2000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    b = sampler.sample(2000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert a.shape == (2000, 4, 4) and torch.equal(a, b)
    grid = sampler.prior.poses(dtype=torch.float64)
    nearest = torch.cdist(a[:, :3, 3], grid[:, :3, 3]).min(-1)
    assert nearest.values.max() < 1e-6  # every sample is one of the 62 views
    counts = torch.bincount(nearest.indices, minlength=62)
    assert (counts > 0).all() and counts.max() < 3 * counts.float().mean()
    assert torch.allclose(a, grid[nearest.indices], atol=1e-9)  # same orientation as the prior's views
    assert sampler.sample(3).dtype == torch.get_default_dtype()


def test_sampler_without_replacement() -> None:
    sampler = Chairs3DPriorSampler(replace=False, radius=2.0)
    pos = sampler.sample_positions(62, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    assert torch.unique(pos.round(decimals=6), dim=0).shape[0] == 62  # all views, none twice
    assert sampler.sample(70).shape == (70, 4, 4) and sampler.sample(0).shape == (0, 4, 4)


def test_sampler_continuous() -> None:
    sampler = Chairs3DPriorSampler(mode="continuous", radius=2.0)
    poses = sampler.sample(4000, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    dist, el, az = _angles(poses)
    assert torch.allclose(dist, torch.full_like(dist, 2.0))
    assert el.min() >= 20.0 - 1e-9 and el.max() <= 30.0 + 1e-9
    assert np.histogram(az.numpy(), bins=8, range=(0, 360))[0].min() > 350  # ~500 per bin
    _assert_looks_at_origin(poses)
    with pytest.raises(ValueError, match="mode"):
        Chairs3DPriorSampler(mode="gaussian")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="elevations"):
        Chairs3DPriorSampler(elevations=[2.0])


def test_sampler_registered() -> None:
    from anerf.geometry import make_pose_sampler

    sampler = make_pose_sampler("chairs3d", radius=2.5, mode="continuous")
    assert isinstance(sampler, Chairs3DPriorSampler) and sampler.radius == 2.5
    desc = json.loads(json.dumps(sampler.describe()))
    assert desc["name"] == "chairs3d" and desc["options"]["mode"] == "continuous"
    again = make_pose_sampler(desc["name"], **desc["options"])
    gen = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    assert torch.equal(again.sample(16, gen()), sampler.sample(16, gen()))
    assert make_pose_sampler("chairs3d").radius == 96.0  # the file names' distance by default
