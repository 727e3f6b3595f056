"""Dataset parsers: files on disk -> :class:`ParsedScene` (OpenCV cameras + image paths).

* :func:`parse_blender` -- Blender / NeRF-Synthetic ``transforms_*.json`` and nerfstudio ``transforms.json``.
* :func:`parse_llff` -- LLFF ``poses_bounds.npy`` + ``images_N/`` (bd_factor rescale, recentring, spherify).
* :func:`parse_chairs3d` -- the 3D Chairs renders, poses from file names (their camera prior and
  pose sampler: :mod:`anerf.geometry.chairs3d_poses`).
* :func:`load_image_folder` -- an unposed folder of same-size RGB photos (CelebA style), cropped and resized.

Every parser converts to anerf's conventions at this edge: OpenCV camera axes, camera-to-world
``(B, 4, 4)`` poses, pixel centres at integer coordinates. Bad input raises :class:`DatasetError`
naming the file and the field; recoverable problems warn with :class:`DatasetWarning`.
"""

from anerf.data.parsers.blender import find_transforms_file, parse_blender
from anerf.data.parsers.chairs3d import (
    CHAIRS3D_DISTANCE,
    CHAIRS3D_FOV_DEG,
    CHAIRS3D_IMAGE_SIZE,
    parse_chairs3d,
    parse_chairs3d_filename,
)
from anerf.data.parsers.errors import DatasetError, DatasetWarning
from anerf.data.parsers.image_folder import ImageFolder, list_image_files, load_image_folder
from anerf.data.parsers.llff import llff_average_pose, llff_to_opencv_rotation, parse_llff
from anerf.data.parsers.scene import IMAGE_EXTENSIONS, ParsedScene, read_image, read_image_size

__all__ = [
    "DatasetError", "DatasetWarning",
    "ParsedScene", "read_image", "read_image_size", "IMAGE_EXTENSIONS",
    "parse_blender", "find_transforms_file",
    "parse_llff", "llff_average_pose", "llff_to_opencv_rotation",
    "parse_chairs3d", "parse_chairs3d_filename",
    "CHAIRS3D_IMAGE_SIZE", "CHAIRS3D_FOV_DEG", "CHAIRS3D_DISTANCE",
    "load_image_folder", "list_image_files", "ImageFolder",
]
