"""Camera geometry: pinhole cameras, conventions, look-at, pose samplers, rays, bounds.

Depends on torch and kornia only; never imports :mod:`anerf.data` or :mod:`anerf.models`.
Conventions (tested in tests/geometry): OpenCV camera axes (x right, y down, z forward),
camera-to-world poses ``(B, 4, 4)``, pixel centres at integer coordinates.
"""

from anerf.geometry.cameras import Cameras, Intrinsics, focal_from_fov, fov_from_focal
from anerf.geometry.conventions import (
    camera_to_world,
    check_poses,
    invert_pose,
    opencv_to_opengl,
    opengl_to_opencv,
    pose_error,
    pose_from_rotation_translation,
    pose_to_se3,
    se3_to_pose,
    world_to_camera,
)
from anerf.geometry.look_at import look_at

__all__ = [
    "Cameras", "Intrinsics", "focal_from_fov", "fov_from_focal",
    "camera_to_world", "check_poses", "invert_pose", "opencv_to_opengl", "opengl_to_opencv", "pose_error",
    "pose_from_rotation_translation", "pose_to_se3", "se3_to_pose", "world_to_camera",
    "look_at",
]
