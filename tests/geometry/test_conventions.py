"""OpenCV <-> OpenGL, camera-to-world <-> world-to-camera, kornia Se3 round trips; look_at."""

from __future__ import annotations

import math

import pytest
import torch
from kornia.geometry.liegroup import Se3, So3

from anerf.geometry import (
    camera_to_world, check_poses, invert_pose, look_at, opencv_to_opengl, opengl_to_opencv, pose_error,
    pose_to_se3, se3_to_pose, world_to_camera,
)

DT = torch.float64


def _random_poses(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return look_at(torch.randn(n, 3, generator=g, dtype=DT) * 4, torch.randn(n, 3, generator=g, dtype=DT) * 0.5)


def test_opencv_opengl_round_trip_and_axes():
    c2w = _random_poses(16)
    gl = opencv_to_opengl(c2w)
    torch.testing.assert_close(opengl_to_opencv(gl), c2w)
    torch.testing.assert_close(gl[:, :3, 3], c2w[:, :3, 3])  # centre unchanged
    torch.testing.assert_close(gl[:, :3, 2], -c2w[:, :3, 2])  # OpenGL looks along -z
    torch.testing.assert_close(gl[:, :3, 1], -c2w[:, :3, 1])  # OpenGL y is up
    assert torch.allclose(torch.linalg.det(gl[:, :3, :3]), torch.ones(16, dtype=DT))


def test_world_to_camera_round_trip():
    c2w = _random_poses(16, seed=1)
    w2c = world_to_camera(c2w)
    torch.testing.assert_close(w2c, torch.linalg.inv(c2w), atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(camera_to_world(w2c), c2w, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(invert_pose(c2w) @ c2w, torch.eye(4, dtype=DT).expand(16, 4, 4), atol=1e-12,
                               rtol=0)


def test_se3_log_exp_round_trip():
    c2w = _random_poses(8, seed=2)
    se3 = pose_to_se3(c2w)
    twist = se3.log()
    back = se3_to_pose(Se3.exp(twist))
    torch.testing.assert_close(back, c2w, atol=1e-10, rtol=1e-10)
    # and the other way: exp then log of small random twists
    g = torch.Generator().manual_seed(3)
    xi = torch.randn(8, 6, generator=g, dtype=DT) * 0.5
    torch.testing.assert_close(Se3.exp(xi).log(), xi, atol=1e-10, rtol=1e-10)


def test_pose_error_small_and_large_angles():
    c2w = _random_poses(1, seed=4)
    for angle in (1e-7, 0.3, math.pi - 1e-4):
        rot = So3.exp(torch.tensor([[0.0, 0.0, angle]], dtype=DT)).matrix()
        other = c2w.clone()
        other[:, :3, :3] = c2w[:, :3, :3] @ rot
        err, dist = pose_error(c2w, other)
        assert err.item() == pytest.approx(angle, rel=1e-6, abs=1e-12)
        assert dist.item() == 0.0


def test_check_poses_reports_problems():
    poses = _random_poses(4, seed=5)
    poses[1, 0, 0] = float("nan")
    poses[2, :3, :3] *= 2.0
    poses[3, :3, 0] *= -1.0  # reflection
    problems = dict(check_poses(poses))
    assert set(problems) == {1, 2, 3}
    assert "NaN" in problems[1] and "orthonormal" in problems[2] and "determinant" in problems[3]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_look_at_is_orthonormal_and_looks_at_target(dtype):
    g = torch.Generator().manual_seed(6)
    eye = torch.randn(500, 3, generator=g, dtype=dtype) * 3
    target = torch.randn(500, 3, generator=g, dtype=dtype) * 0.2
    c2w = look_at(eye, target)
    rot = c2w[:, :3, :3]
    eye3 = torch.eye(3, dtype=dtype).expand(500, 3, 3)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(rot.transpose(1, 2) @ rot, eye3, atol=tol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(500, dtype=dtype), atol=tol, rtol=0)
    dirs = (target - eye) / (target - eye).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(c2w[:, :3, 2], dirs, atol=tol * 10, rtol=0)
    # image "up" (-y) points to the world's upper half: a camera never rolls upside down
    assert (-c2w[:, 2, 1] >= -tol).all()
    # the x axis is horizontal (no roll)
    assert c2w[:, 2, 0].abs().max() < tol * 10


@pytest.mark.parametrize("z", [5.0, -5.0, 1e-30 + 5.0])
def test_look_at_at_the_poles_is_finite_and_orthonormal(z):
    eyes = torch.tensor([[0.0, 0.0, z], [1e-9, 0.0, z], [0.0, 1e-12, z]], dtype=DT)
    c2w = look_at(eyes)
    assert torch.isfinite(c2w).all()
    rot = c2w[:, :3, :3]
    torch.testing.assert_close(rot.transpose(1, 2) @ rot, torch.eye(3, dtype=DT).expand(3, 3, 3), atol=1e-12,
                               rtol=0)
    torch.testing.assert_close(c2w[:, :3, 2], torch.tensor([0.0, 0.0, -math.copysign(1, z)], dtype=DT).expand(3, 3),
                               atol=1e-9, rtol=0)
    # also when the up vector is given parallel to the view direction explicitly
    c2w_up = look_at(torch.tensor([[1.0, 2.0, 3.0]]), torch.zeros(3), up=torch.tensor([1.0, 2.0, 3.0]))
    assert torch.isfinite(c2w_up).all()


def test_look_at_opengl_convention():
    eye = torch.tensor([[3.0, -2.0, 1.0]])
    gl = look_at(eye, convention="opengl")
    torch.testing.assert_close(gl, opencv_to_opengl(look_at(eye)))
    torch.testing.assert_close(-gl[0, :3, 2], -eye[0] / eye.norm())


def test_look_at_degenerate_inputs_raise():
    with pytest.raises(ValueError, match="coincide"):
        look_at(torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="up vector is zero"):
        look_at(torch.tensor([[1.0, 2.0, 3.0]]), up=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="convention"):
        look_at(torch.tensor([[1.0, 2.0, 3.0]]), convention="blender")
