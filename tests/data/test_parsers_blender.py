"""Blender / NeRF-Synthetic and nerfstudio transforms parsing (anerf.data.parsers.blender)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from anerf.data.parsers import DatasetError, DatasetWarning, ParsedScene, parse_blender
from anerf.geometry import check_poses

LEGO_ANGLE = 0.6911112070083618


# ---------------------------------------------------------------- helpers
def _ray_origin_distance(scene: ParsedScene, u: float, v: float) -> torch.Tensor:
    """``(B,)`` distance from the world origin to the ray through pixel ``(u, v)`` of every camera."""
    c = scene.cameras
    k = c.intrinsics
    d_cam = torch.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, torch.ones_like(k.fx)], -1).double()
    d = (c.c2w[:, :3, :3].double() @ d_cam[..., None])[..., 0]
    d = d / d.norm(dim=-1, keepdim=True)
    o = c.centers.double()
    t = -(o * d).sum(-1, keepdim=True)
    assert (t > 0).all(), "the origin must be in front of the camera"
    return (o + t * d).norm(dim=-1)


def _pose_gl(eye: tuple[float, float, float]) -> list[list[float]]:
    """An OpenGL camera-to-world (x right, y up, z back) at ``eye`` looking at the origin, z up."""
    eye_v = np.asarray(eye, dtype=np.float64)
    back = eye_v / np.linalg.norm(eye_v)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye_v
    return m.tolist()


def _write_png(path: Path, width: int, height: int, channels: int = 4) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    iio.imwrite(path, rng.integers(0, 256, (height, width, channels), dtype=np.uint8))


def _write_json(folder: Path, meta: dict, name: str = "transforms_train.json") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(json.dumps(meta))
    return path


def _frames(n: int, prefix: str = "./train/r_") -> list[dict]:
    eyes = [(4.0 * math.cos(a), 4.0 * math.sin(a), 1.5) for a in np.linspace(0, 2 * math.pi, n, endpoint=False)]
    return [{"file_path": f"{prefix}{i}", "transform_matrix": _pose_gl(e)} for i, e in enumerate(eyes)]


# ---------------------------------------------------------------- real data: NeRF-Synthetic lego
@pytest.fixture(scope="module")
def lego_train(shared_data: Path) -> ParsedScene:
    with pytest.warns(DatasetWarning, match="95 of 100 frames have no image file"):
        return parse_blender(shared_data / "nerf_synthetic_lego" / "transforms_train.json")


def test_lego_frames_and_missing_images(lego_train: ParsedScene) -> None:
    assert len(lego_train) == 100
    assert len(lego_train.missing_images) == 95
    present = [p for p in lego_train.image_paths if p is not None]
    assert [p.name for p in present] == [f"r_{i}.png" for i in range(5)]
    assert all(not p.exists() for p in lego_train.missing_images)
    assert lego_train.missing_images[0].name == "r_5.png"
    assert lego_train.names[0] == "./train/r_0"
    assert len(lego_train.available()) == 5


def test_lego_cameras_on_sphere_looking_at_origin(lego_train: ParsedScene) -> None:
    c = lego_train.cameras
    assert c.c2w.dtype == torch.float32
    dist = c.centers.norm(dim=-1)
    assert torch.allclose(dist, torch.full_like(dist, 4.03), atol=0.01)
    centre = (lego_train.width - 1) / 2.0
    assert _ray_origin_distance(lego_train, centre, centre).max() < 0.1
    assert check_poses(c.c2w) == []


def test_lego_intrinsics(lego_train: ParsedScene) -> None:
    k = lego_train.cameras.intrinsics
    assert (k.width, k.height) == (800, 800)
    fx = 400.0 / math.tan(LEGO_ANGLE / 2.0)
    assert fx == pytest.approx(1111.11, abs=0.01)
    assert torch.allclose(k.fx, torch.tensor(fx), rtol=1e-6)
    assert torch.allclose(k.fy, torch.tensor(fx), rtol=1e-6)
    assert torch.all(k.cx == 399.5) and torch.all(k.cy == 399.5)


def test_lego_opengl_to_opencv_axes(shared_data: Path, lego_train: ParsedScene) -> None:
    raw = json.loads((shared_data / "nerf_synthetic_lego" / "transforms_train.json").read_text())
    gl = torch.tensor([f["transform_matrix"] for f in raw["frames"]], dtype=torch.float64)
    cv = lego_train.cameras.c2w.double()
    assert torch.allclose(cv[:, :3, 0], gl[:, :3, 0], atol=1e-6)  # right stays right
    assert torch.allclose(cv[:, :3, 1], -gl[:, :3, 1], atol=1e-6)  # down = -up
    assert torch.allclose(cv[:, :3, 2], -gl[:, :3, 2], atol=1e-6)  # forward = -back
    assert torch.allclose(cv[:, :3, 3], gl[:, :3, 3], atol=1e-6)  # centre unchanged


def test_lego_load_image(lego_train: ParsedScene) -> None:
    img = lego_train.load_image(0)
    assert img.shape == (800, 800, 4) and img.dtype == torch.float32
    assert 0.0 <= img.min() and img.max() <= 1.0
    assert img[..., 3].min() == 0.0 and img[..., 3].max() == 1.0  # transparent background, opaque object
    white = lego_train.load_image(0, background=1.0)
    assert white.shape == (800, 800, 3)
    assert torch.allclose(white[0, 0], torch.ones(3))  # the corner is background
    with pytest.raises(DatasetError, match="no image file"):
        lego_train.load_image(10)


def test_lego_skip_missing_images(shared_data: Path) -> None:
    with pytest.warns(DatasetWarning, match="dropped"):
        scene = parse_blender(shared_data / "nerf_synthetic_lego" / "transforms_train.json", skip_missing_images=True)
    assert len(scene) == 5
    assert all(p is not None for p in scene.image_paths)
    assert len(scene.missing_images) == 95
    assert scene.view_data["frame_index"] == [0, 1, 2, 3, 4]
    assert scene.load_images().shape == (5, 800, 800, 4)


def test_lego_require_images_raises(shared_data: Path) -> None:
    with pytest.raises(DatasetError, match=r"transforms_train\.json.*frames\[5\]\.file_path.*95 of 100"):
        parse_blender(shared_data / "nerf_synthetic_lego" / "transforms_train.json", require_images=True)


def test_lego_val_split_from_folder_downscaled(shared_data: Path) -> None:
    with pytest.warns(DatasetWarning):
        scene = parse_blender(shared_data / "nerf_synthetic_lego", split="val", downscale=2, skip_missing_images=True)
    assert scene.source.name == "transforms_val.json" and scene.metadata["split"] == "val"
    assert len(scene) == 2 and (scene.width, scene.height) == (400, 400)
    k = scene.cameras.intrinsics
    assert k.fx[0].item() == pytest.approx(200.0 / math.tan(LEGO_ANGLE / 2.0), rel=1e-6)
    assert k.cx[0].item() == pytest.approx(199.5)  # s (c + 0.5) - 0.5
    assert scene.load_image(1).shape == (400, 400, 4)


def test_float64(shared_data: Path) -> None:
    with pytest.warns(DatasetWarning):
        scene = parse_blender(shared_data / "nerf_synthetic_lego" / "transforms_train.json", dtype=torch.float64)
    assert scene.cameras.c2w.dtype == torch.float64 and scene.cameras.intrinsics.fx.dtype == torch.float64


# ---------------------------------------------------------------- synthetic files
def test_size_from_first_image_and_extensionless_paths(tmp_path: Path) -> None:
    frames = _frames(3)
    for i in range(3):
        _write_png(tmp_path / "train" / f"r_{i}.png", 10, 6)
    scene = parse_blender(_write_json(tmp_path, {"camera_angle_x": 1.0, "frames": frames}))
    assert (scene.width, scene.height) == (10, 6)
    assert scene.cameras.intrinsics.cy[0].item() == pytest.approx(2.5)
    assert scene.missing_images == [] and scene.load_image(2).shape == (6, 10, 4)
    assert scene.metadata["format"] == "blender"


def test_camera_angle_y(tmp_path: Path) -> None:
    _write_png(tmp_path / "train" / "r_0.png", 10, 6)
    scene = parse_blender(_write_json(tmp_path, {"camera_angle_x": 1.0, "camera_angle_y": 0.5, "frames": _frames(1)}))
    assert scene.cameras.intrinsics.fy[0].item() == pytest.approx(3.0 / math.tan(0.25), rel=1e-6)


def test_nerfstudio_intrinsics_and_per_frame_override(tmp_path: Path) -> None:
    frames = _frames(3, prefix="images/frame_")
    for f in frames:
        f["file_path"] += ".png"
    frames[1].update(fl_x=60.0, cx=7.0)  # only intrinsics differ per frame: allowed
    for i in range(3):
        _write_png(tmp_path / "images" / f"frame_{i}.png", 16, 12, channels=3)
    meta = {"fl_x": 50.0, "fl_y": 52.0, "cx": 8.0, "cy": 6.0, "w": 16, "h": 12, "k1": 0.0, "frames": frames,
            "aabb_scale": 16}
    scene = parse_blender(_write_json(tmp_path, meta, name="transforms.json"))
    k = scene.cameras.intrinsics
    assert k.fx.tolist() == [50.0, 60.0, 50.0] and k.fy.tolist() == [52.0] * 3
    assert k.cx.tolist() == [7.5, 6.5, 7.5]  # nerfstudio pixel centres at +0.5
    assert k.cy.tolist() == [5.5] * 3
    assert scene.metadata["format"] == "nerfstudio" and scene.metadata["extra"] == {"aabb_scale": 16}
    assert scene.load_images().shape == (3, 12, 16, 3)
    # A folder without transforms_train.json falls back to transforms.json.
    assert parse_blender(tmp_path).source.name == "transforms.json"


def test_target_width_keeps_aspect(tmp_path: Path) -> None:
    _write_png(tmp_path / "train" / "r_0.png", 16, 8)
    scene = parse_blender(_write_json(tmp_path, {"camera_angle_x": 1.0, "frames": _frames(1)}), width=8)
    assert (scene.width, scene.height) == (8, 4)
    assert scene.cameras.intrinsics.cx[0].item() == pytest.approx(3.5)
    img = scene.load_image(0)
    assert img.shape == (4, 8, 4)


def test_different_image_sizes_raise(tmp_path: Path) -> None:
    frames = _frames(3)
    frames[2].update(w=20, h=10)
    meta = {"camera_angle_x": 1.0, "w": 16, "h": 12, "frames": frames}
    with pytest.raises(DatasetError, match=r"transforms_train\.json: field 'frames\[2\]\.w': .*different image sizes"):
        parse_blender(_write_json(tmp_path, meta))


def test_no_images_and_no_size_raises(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no 'w'/'h'"):
        parse_blender(_write_json(tmp_path, {"camera_angle_x": 1.0, "frames": _frames(2)}))


# ---------------------------------------------------------------- bad input
def _expect(tmp_path: Path, meta: dict, field: str, message: str) -> DatasetError:
    path = _write_json(tmp_path, {"w": 8, "h": 8, **meta})
    with pytest.raises(DatasetError) as info:
        parse_blender(path)
    err = info.value
    assert err.path == path and err.field == field
    assert str(err).startswith(f"{path}: field '{field}': ")
    assert message in str(err)
    return err


def test_missing_frames_key(tmp_path: Path) -> None:
    _expect(tmp_path, {"camera_angle_x": 1.0}, "frames", "missing required key")


def test_missing_file_path_key(tmp_path: Path) -> None:
    frames = _frames(3)
    del frames[1]["file_path"]
    _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[1].file_path", "missing required key")


def test_3x4_matrix(tmp_path: Path) -> None:
    frames = _frames(5)
    frames[3]["transform_matrix"] = frames[3]["transform_matrix"][:3]
    err = _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[3].transform_matrix",
                  "expected a 4x4 matrix, got shape (3, 4)")
    assert str(err).endswith("field 'frames[3].transform_matrix': expected a 4x4 matrix, got shape (3, 4)")


def test_ragged_matrix(tmp_path: Path) -> None:
    frames = _frames(2)
    frames[1]["transform_matrix"][2] = [0.0, 1.0]
    _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[1].transform_matrix", "4x4 matrix")


def test_nan_pose(tmp_path: Path) -> None:
    frames = _frames(8)
    frames[7]["transform_matrix"][0][3] = float("nan")  # json writes NaN, Python's json reads it back
    _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[7].transform_matrix", "NaN")


def test_scaled_matrix_is_not_a_rotation(tmp_path: Path) -> None:
    frames = _frames(4)
    m = np.asarray(frames[2]["transform_matrix"])
    m[:3, :3] *= 1.5
    frames[2]["transform_matrix"] = m.tolist()
    _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[2].transform_matrix", "not orthonormal")


def test_reflection_is_not_a_rotation(tmp_path: Path) -> None:
    frames = _frames(2)
    m = np.asarray(frames[0]["transform_matrix"])
    m[:3, 0] *= -1
    frames[0]["transform_matrix"] = m.tolist()
    _expect(tmp_path, {"camera_angle_x": 1.0, "frames": frames}, "frames[0].transform_matrix", "determinant")


def test_missing_focal(tmp_path: Path) -> None:
    _expect(tmp_path, {"frames": _frames(2)}, "frames[0]", "no focal length")


def test_bad_camera_angle(tmp_path: Path) -> None:
    _expect(tmp_path, {"camera_angle_x": "wide", "frames": _frames(2)}, "camera_angle_x", "expected a finite number")


def test_invalid_json(tmp_path: Path) -> None:
    path = tmp_path / "transforms_train.json"
    path.write_text("{ not json")
    with pytest.raises(DatasetError, match=r"transforms_train\.json: not a readable JSON file"):
        parse_blender(path)


def test_garbage_image(tmp_path: Path) -> None:
    (tmp_path / "train").mkdir()
    garbage = tmp_path / "train" / "r_0.png"
    garbage.write_bytes(b"this is not a PNG file at all" * 10)
    path = _write_json(tmp_path, {"camera_angle_x": 1.0, "w": 8, "h": 8, "frames": _frames(1)})
    scene = parse_blender(path)  # w/h given: the image is only opened on load
    with pytest.raises(DatasetError) as info:
        scene.load_image(0)
    assert info.value.path == garbage and str(info.value).startswith(f"{garbage}: not a readable image")
    # Without w/h the size comes from the first image, so parsing itself fails on it.
    path = _write_json(tmp_path, {"camera_angle_x": 1.0, "frames": _frames(1)})
    with pytest.raises(DatasetError, match=r"r_0\.png: not a readable image"):
        parse_blender(path)


def test_wrong_aspect_image(tmp_path: Path) -> None:
    _write_png(tmp_path / "train" / "r_0.png", 16, 4)
    path = _write_json(tmp_path, {"camera_angle_x": 1.0, "w": 8, "h": 8, "frames": _frames(1)})
    with pytest.raises(DatasetError, match=r"r_0\.png: image is 16x4 .* 8x8"):
        parse_blender(path)
