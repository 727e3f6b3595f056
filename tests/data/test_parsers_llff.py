"""LLFF poses_bounds.npy parsing (anerf.data.parsers.llff)."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from anerf.data.parsers import DatasetError, ParsedScene, parse_llff
from anerf.geometry import check_poses

FLIP_YZ = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))


# ---------------------------------------------------------------- an independent NeRF (OpenGL) pipeline
def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _nerf_reference(poses_bounds: np.ndarray, bd_factor: float = 0.75) -> tuple[np.ndarray, np.ndarray]:
    """NeRF's load_llff_data (recenter, no spherify) re-derived in OpenGL axes.

    Returns ``(c2w (N, 4, 4) OpenGL axes, bounds (N, 2))``.
    """
    p = poses_bounds[:, :15].reshape(-1, 3, 5)
    # [down, right, back] -> [right, up, back]
    rot = np.stack([p[:, :, 1], -p[:, :, 0], p[:, :, 2]], -1)
    c2w = np.tile(np.eye(4), (len(p), 1, 1))
    c2w[:, :3, :3] = rot
    c2w[:, :3, 3] = p[:, :, 3]
    bounds = poses_bounds[:, 15:17].copy()
    sc = 1.0 / (bounds.min() * bd_factor)
    c2w[:, :3, 3] *= sc
    bounds *= sc
    # poses_avg: z = normalised sum of the back axes, up = summed up axes, x = up x z, y = z x x.
    z = _normalize(c2w[:, :3, 2].sum(0))
    x = _normalize(np.cross(c2w[:, :3, 1].sum(0), z))
    y = _normalize(np.cross(z, x))
    avg = np.eye(4)
    avg[:3, 0], avg[:3, 1], avg[:3, 2], avg[:3, 3] = x, y, z, c2w[:, :3, 3].mean(0)
    return np.linalg.inv(avg) @ c2w, bounds


def _average_pose_opencv(c2w: torch.Tensor) -> torch.Tensor:
    """The average camera of OpenCV poses, computed in the test (mean centre, mean forward, mean down)."""
    c2w = c2w.double()
    fwd = c2w[:, :3, 2].sum(0)
    fwd = fwd / fwd.norm()
    right = torch.linalg.cross(c2w[:, :3, 1].sum(0), fwd)
    right = right / right.norm()
    out = torch.eye(4, dtype=torch.float64)
    out[:3, 0], out[:3, 1], out[:3, 2] = right, torch.linalg.cross(fwd, right), fwd
    out[:3, 3] = c2w[:, :3, 3].mean(0)
    return out


# ---------------------------------------------------------------- real data: fern
@pytest.fixture(scope="module")
def fern_dir(shared_data: Path) -> Path:
    return shared_data / "llff_fern"


@pytest.fixture(scope="module")
def fern(fern_dir: Path) -> ParsedScene:
    return parse_llff(fern_dir)


def test_fern_recentred_mean_pose_is_identity(fern: ParsedScene) -> None:
    assert len(fern) == 20
    avg = _average_pose_opencv(fern.cameras.c2w)
    assert torch.allclose(avg, torch.eye(4, dtype=torch.float64), atol=1e-5)


def test_fern_poses_are_rotations_and_bounds_positive(fern: ParsedScene) -> None:
    assert check_poses(fern.cameras.c2w, atol=1e-5) == []
    assert fern.near is not None and fern.far is not None
    assert (fern.near > 0).all() and (fern.far > fern.near).all()
    assert fern.near.min().item() == pytest.approx(1.0 / 0.75, rel=1e-6)  # the bd_factor rescale
    raw = np.load(fern.source)
    assert fern.scene_scale == pytest.approx(1.0 / (raw[:, 15:].min() * 0.75))


def test_fern_intrinsics(fern: ParsedScene, fern_dir: Path) -> None:
    hwf = np.load(fern_dir / "poses_bounds.npy")[0, :15].reshape(3, 5)[:, 4]
    assert tuple(hwf[:2]) == (3024.0, 4032.0)
    k = fern.cameras.intrinsics
    assert (k.width, k.height) == (504, 378)
    # NeRF: focal * 1 / factor with factor 8 (4032 / 504).
    assert k.fx[0].item() == pytest.approx(hwf[2] / 8.0, rel=1e-6)
    assert k.fx[0].item() == pytest.approx(407.5625, abs=0.01)
    assert torch.allclose(k.fy, k.fx)
    assert k.cx[0].item() == 251.5 and k.cy[0].item() == 188.5
    assert fern.metadata["factor"] == 8 and fern.metadata["image_dir"].name == "images_8"


def test_fern_images_in_pose_order(fern: ParsedScene) -> None:
    assert [p.name for p in fern.image_paths] == [f"image{i:03d}.png" for i in range(20)]
    img = fern.load_image(0)
    assert img.shape == (378, 504, 3) and img.dtype == torch.float32
    assert 0.0 <= img.min() and img.max() <= 1.0


def test_fern_holdout_split(fern: ParsedScene) -> None:
    assert fern.metadata["i_test"] == [0, 8, 16]
    assert fern.metadata["i_train"] == [i for i in range(20) if i % 8]
    test = fern.split("test")
    assert len(test) == 3 and test.names == ["image000", "image008", "image016"]
    assert test.metadata["i_test"] == [0, 1, 2] and test.metadata["i_train"] == []
    assert torch.equal(test.near, fern.near[[0, 8, 16]])
    assert len(fern.split("train")) == 17


def test_fern_matches_nerf_opengl_pipeline(fern_dir: Path, fern: ParsedScene) -> None:
    ref_c2w, ref_bounds = _nerf_reference(np.load(fern_dir / "poses_bounds.npy"))
    ref_c2w = torch.from_numpy(ref_c2w)
    ref_centres, ref_view = ref_c2w[:, :3, 3], -ref_c2w[:, :3, 2]  # OpenGL -z = our +z
    # recenter_frame="nerf": exactly NeRF's world.
    nerf_world = parse_llff(fern_dir, recenter_frame="nerf")
    assert torch.allclose(nerf_world.cameras.centers.double(), ref_centres, atol=1e-5)
    assert torch.allclose(nerf_world.cameras.optical_axes.double(), ref_view, atol=1e-5)
    assert torch.allclose(nerf_world.cameras.c2w[:, :3, 0].double(), ref_c2w[:, :3, 0], atol=1e-5)
    assert torch.allclose(nerf_world.near.double(), torch.from_numpy(ref_bounds[:, 0]), rtol=1e-5)
    # Default "opencv" world: the same up to the world flip diag(1, -1, -1) (average camera's
    # OpenCV axes instead of its OpenGL axes).
    assert torch.allclose(fern.cameras.centers.double(), ref_centres @ FLIP_YZ, atol=1e-5)
    assert torch.allclose(fern.cameras.optical_axes.double(), ref_view @ FLIP_YZ, atol=1e-5)


def test_fern_world_from_original(fern_dir: Path, fern: ParsedScene) -> None:
    raw = torch.from_numpy(np.load(fern_dir / "poses_bounds.npy")[:, :15].reshape(-1, 3, 5))
    m = fern.metadata["world_from_original"]
    centres = raw[:, :, 3] @ m[:3, :3].T + m[:3, 3]
    assert torch.allclose(centres, fern.cameras.centers.double(), atol=1e-5)


def test_fern_no_recenter_keeps_world(fern_dir: Path) -> None:
    scene = parse_llff(fern_dir, recenter=False, bd_factor=None, dtype=torch.float64)
    raw = np.load(fern_dir / "poses_bounds.npy")[:, :15].reshape(-1, 3, 5)
    c2w = scene.cameras.c2w
    assert c2w.dtype == torch.float64 and scene.scene_scale == 1.0
    assert torch.allclose(c2w[:, :3, 3], torch.from_numpy(raw[:, :, 3]))
    assert torch.allclose(c2w[:, :3, 0], torch.from_numpy(raw[:, :, 1]))  # right = col 1
    assert torch.allclose(c2w[:, :3, 1], torch.from_numpy(raw[:, :, 0]))  # down = col 0
    assert torch.allclose(c2w[:, :3, 2], -torch.from_numpy(raw[:, :, 2]))  # forward = -back


def test_fern_spherify(fern_dir: Path) -> None:
    scene = parse_llff(fern_dir, spherify=True, dtype=torch.float64)
    c2w = scene.cameras.c2w
    assert check_poses(c2w, atol=1e-6) == []
    centres = c2w[:, :3, 3]
    assert centres.pow(2).sum(-1).mean().sqrt().item() == pytest.approx(1.0, abs=1e-9)  # RMS distance 1
    # The origin is the least-squares point closest to the optical axes.
    d = c2w[:, :3, 2]
    proj = torch.eye(3, dtype=c2w.dtype) - d[:, :, None] * d[:, None, :]
    assert torch.allclose((proj @ centres[:, :, None]).sum(0), torch.zeros(3, 1, dtype=c2w.dtype), atol=1e-8)
    assert centres.mean(0)[:2].norm() < 1e-8 and centres.mean(0)[2] > 0  # world +z towards the cameras
    assert (scene.near > 0).all()


def test_fern_explicit_factor(fern_dir: Path) -> None:
    assert parse_llff(fern_dir, factor=8).width == 504
    with pytest.raises(DatasetError, match=r"images_4: image folder does not exist"):
        parse_llff(fern_dir, factor=4)


def test_fern_holdout_disabled(fern_dir: Path) -> None:
    scene = parse_llff(fern_dir, holdout_every=None)
    assert scene.metadata["i_test"] == [] and len(scene.metadata["i_train"]) == 20


# ---------------------------------------------------------------- synthetic scenes and bad input
def _fake_scene(root: Path, n: int = 4, size: tuple[int, int] = (8, 6), folder: str = "images_8") -> Path:
    """A tiny LLFF scene: ``n`` cameras looking along world -z, hwf at 8x the image size."""
    w, h = size
    rows = []
    for i in range(n):
        down, right, back = [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
        m = np.zeros((3, 5))
        m[:, 0], m[:, 1], m[:, 2] = down, right, back
        m[:, 3] = [0.1 * i, 0.05 * i, 0.0]
        m[:, 4] = [8 * h, 8 * w, 50.0]
        rows.append(np.concatenate([m.ravel(), [2.0 + i, 10.0]]))
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "poses_bounds.npy", np.stack(rows))
    (root / folder).mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        iio.imwrite(root / folder / f"img{i:03d}.png", rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    return root


def test_fake_scene(tmp_path: Path) -> None:
    scene = parse_llff(_fake_scene(tmp_path))
    assert len(scene) == 4 and (scene.width, scene.height) == (8, 6)
    assert scene.cameras.intrinsics.fx[0].item() == pytest.approx(50.0 / 8)
    assert scene.near.min().item() == pytest.approx(1 / 0.75)
    assert scene.metadata["i_test"] == [0]


def test_full_res_folder_resized_for_factor(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path, size=(16, 12), folder="images")
    scene = parse_llff(root, factor=2)
    assert (scene.width, scene.height) == (8, 6) and scene.metadata["factor"] == 2
    assert scene.cameras.intrinsics.fx[0].item() == pytest.approx(50.0 / 8 / 2)
    assert scene.load_image(0).shape == (6, 8, 3)


def _save(root: Path, arr: np.ndarray) -> Path:
    path = root / "poses_bounds.npy"
    np.save(path, arr)
    return path


def test_wrong_array_shape(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    path = _save(root, np.zeros((20, 15)))
    with pytest.raises(DatasetError) as info:
        parse_llff(root)
    assert info.value.path == path and info.value.field == "poses_bounds"
    assert str(info.value) == (f"{path}: field 'poses_bounds': expected an (N, 17) array (3x5 pose|hwf + near, far "
                               "per image), got shape (20, 15)")


def test_nan_row(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    arr = np.load(root / "poses_bounds.npy")
    arr[2, 3] = np.nan
    path = _save(root, arr)
    with pytest.raises(DatasetError, match=rf"^{path}: field 'poses_bounds\[2\]': row contains NaN"):
        parse_llff(root)


def test_scaled_rotation(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    arr = np.load(root / "poses_bounds.npy")
    m = arr[1, :15].reshape(3, 5)
    m[:, :3] *= 2.0
    arr[1, :15] = m.ravel()
    path = _save(root, arr)
    with pytest.raises(DatasetError, match=rf"^{path}: field 'poses_bounds\[1\]': .*not orthonormal"):
        parse_llff(root)


def test_bad_bounds(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    arr = np.load(root / "poses_bounds.npy")
    arr[3, 15] = -1.0
    path = _save(root, arr)
    with pytest.raises(DatasetError, match=rf"^{path}: field 'poses_bounds\[3\]\.bounds'"):
        parse_llff(root)


def test_image_count_mismatch(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    (root / "images_8" / "img003.png").unlink()
    with pytest.raises(DatasetError, match=r"images_8: 3 images for 4 poses in poses_bounds\.npy"):
        parse_llff(root)


def test_garbage_image(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    bad = root / "images_8" / "img002.png"
    bad.write_bytes(b"\x89PNG but not really" * 5)
    with pytest.raises(DatasetError) as info:
        parse_llff(root)
    assert info.value.path == bad and "not a readable image" in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: file does not exist"):
        parse_llff(tmp_path)


def test_not_an_npy(tmp_path: Path) -> None:
    root = _fake_scene(tmp_path)
    (root / "poses_bounds.npy").write_text("garbage")
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: not a readable \.npy array"):
        parse_llff(root)
