"""Camera-axis conventions and rigid-pose algebra.

Conventions used everywhere inside anerf (see docs/architecture.md):

* **Camera axes: OpenCV** -- x right, y down, z forward (the viewing direction), as in
  OpenCV and Kornia. Blender / NeRF-Synthetic / LLFF / pyrender use **OpenGL** axes --
  x right, y up, z back (the camera looks along -z). Converting a camera-to-world pose
  between the two flips the camera's y and z axes: ``c2w_gl = c2w_cv @ diag(1, -1, -1, 1)``.
  The flip is its own inverse, and it leaves the camera centre unchanged.
* **Poses are camera-to-world** ``(..., 4, 4)`` homogeneous matrices ``[[R, t], [0, 1]]``:
  ``x_world = R @ x_cam + t``; ``t`` is the camera centre in world coordinates.

All functions are batched over leading dimensions and differentiable.
"""

from __future__ import annotations

import torch
from kornia.geometry.liegroup import Se3

__all__ = [
    "opencv_to_opengl",
    "opengl_to_opencv",
    "invert_pose",
    "world_to_camera",
    "camera_to_world",
    "pose_from_rotation_translation",
    "pose_to_se3",
    "se3_to_pose",
    "pose_error",
    "check_poses",
]


def _flip_yz(pose: torch.Tensor) -> torch.Tensor:
    if pose.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"expected poses of shape (..., 4, 4) or (..., 3, 4), got {tuple(pose.shape)}")
    flip = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=pose.dtype, device=pose.device)
    out = pose.clone()
    out[..., :3] = pose[..., :3] * flip[:3]  # scale the x, y, z camera-axis columns
    return out


def opencv_to_opengl(c2w: torch.Tensor) -> torch.Tensor:
    """Camera-to-world pose with OpenCV camera axes -> OpenGL/Blender camera axes.

    Args:
        c2w: ``(..., 4, 4)`` (or ``(..., 3, 4)``) camera-to-world, camera x right, y down, z forward.

    Returns:
        Same shape; camera x right, y up, z back. The camera centre is unchanged.
    """
    return _flip_yz(c2w)


def opengl_to_opencv(c2w: torch.Tensor) -> torch.Tensor:
    """Camera-to-world pose with OpenGL/Blender camera axes -> OpenCV camera axes.

    The inverse of :func:`opencv_to_opengl` (the axis flip is an involution).
    """
    return _flip_yz(c2w)


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform ``[[R, t], [0, 1]]`` as ``[[R^T, -R^T t], [0, 1]]``.

    Exact for rigid transforms and better conditioned than a general matrix inverse.

    Args:
        pose: ``(..., 4, 4)`` rigid transform.

    Returns:
        ``(..., 4, 4)``.
    """
    if pose.shape[-2:] != (4, 4):
        raise ValueError(f"expected (..., 4, 4) poses, got {tuple(pose.shape)}")
    rot_t = pose[..., :3, :3].transpose(-1, -2)
    trans = -(rot_t @ pose[..., :3, 3:4])
    out = torch.zeros_like(pose)
    out[..., :3, :3] = rot_t
    out[..., :3, 3:4] = trans
    out[..., 3, 3] = 1.0
    return out


def world_to_camera(c2w: torch.Tensor) -> torch.Tensor:
    """World-to-camera (extrinsics) ``(..., 4, 4)`` from camera-to-world ``(..., 4, 4)``."""
    return invert_pose(c2w)


def camera_to_world(w2c: torch.Tensor) -> torch.Tensor:
    """Camera-to-world ``(..., 4, 4)`` from world-to-camera (extrinsics) ``(..., 4, 4)``."""
    return invert_pose(w2c)


def pose_from_rotation_translation(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Assemble ``(..., 4, 4)`` from ``rotation (..., 3, 3)`` and ``translation (..., 3)``."""
    batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = torch.zeros(*batch, 4, 4, dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def pose_to_se3(pose: torch.Tensor) -> Se3:
    """Kornia :class:`~kornia.geometry.liegroup.Se3` from a ``(B, 4, 4)`` rigid transform."""
    return Se3.from_matrix(pose)


def se3_to_pose(se3: Se3) -> torch.Tensor:
    """``(B, 4, 4)`` matrix of a Kornia ``Se3``."""
    return se3.matrix()


def pose_error(pose_a: torch.Tensor, pose_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation angle (radians) and translation distance between two poses.

    Args:
        pose_a, pose_b: ``(..., 4, 4)``.

    Returns:
        ``(angle (...,), distance (...,))``.
    """
    rel = pose_a[..., :3, :3].transpose(-1, -2) @ pose_b[..., :3, :3]
    trace = rel.diagonal(dim1=-2, dim2=-1).sum(-1)
    # atan2 of (|skew part|, symmetric part) is accurate for tiny and near-pi angles, unlike acos.
    skew = torch.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1
    )
    angle = torch.atan2(skew.norm(dim=-1), trace - 1.0)
    dist = (pose_a[..., :3, 3] - pose_b[..., :3, 3]).norm(dim=-1)
    return angle, dist


def check_poses(poses: torch.Tensor, atol: float = 1e-3) -> list[tuple[int, str]]:
    """Find invalid camera poses.

    A valid pose is finite, has a last row ``[0, 0, 0, 1]`` and a proper rotation block
    (``R^T R = I`` and ``det R = +1`` to ``atol``).

    Args:
        poses: ``(N, 4, 4)``.
        atol: tolerance on orthonormality and determinant.

    Returns:
        ``[(index, reason), ...]`` for every invalid pose; empty when all are valid.
    """
    problems: list[tuple[int, str]] = []
    poses = poses.detach().to(torch.float64)
    eye = torch.eye(3, dtype=poses.dtype)
    for i, pose in enumerate(poses):
        if not torch.isfinite(pose).all():
            problems.append((i, "contains NaN or inf"))
            continue
        if not torch.allclose(pose[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=pose.dtype), atol=atol):
            problems.append((i, f"last row is {pose[3].tolist()}, expected [0, 0, 0, 1]"))
            continue
        rot = pose[:3, :3]
        ortho = (rot.T @ rot - eye).abs().max().item()
        det = torch.linalg.det(rot).item()
        if ortho > atol:
            problems.append((i, f"rotation block is not orthonormal (max |R^T R - I| = {ortho:.3g})"))
        elif abs(det - 1.0) > atol:
            problems.append((i, f"rotation block has determinant {det:.4f}, expected +1 (a reflection?)"))
    return problems
