"""LLFF forward-facing scenes: ``poses_bounds.npy`` plus ``images[_N]/`` folders.

``poses_bounds.npy`` is an ``(N, 17)`` array, one row per image in sorted file-name order:
``row[:15].reshape(3, 5)`` is ``[R | t | hwf]`` -- a camera-to-world rotation whose columns are
the camera's **[down, right, back]** axes in world coordinates, the camera centre ``t``, and
``(height, width, focal)`` at the *full* capture resolution -- and ``row[15:17]`` the scene's
near / far depth bounds for that view.

Axis mapping to our OpenCV camera axes (x right, y down, z forward)::

    x_cv = right = col 1,   y_cv = down = col 0,   z_cv = forward = -back = -col 2

(NeRF first builds OpenGL axes ``[right, up, back] = [col1, -col0, col2]``; flipping y and z
for OpenCV gives the same ``[col1, col0, -col2]``.) Both swaps keep ``det R = +1``.

Processing, as in the NeRF release but written in OpenCV axes:

1. ``bd_factor`` rescale: ``s = 1 / (min(bounds) * bd_factor)`` on translations and bounds, so
   the nearest scene point is a little beyond depth 1 (NeRF's NDC assumes ``near >= 1``).
2. ``recenter``: re-express the world in the *average camera* (mean centre, mean viewing axis,
   mean down axis, orthonormalised) so that the average pose becomes the identity:
   ``c2w <- inv(avg) @ c2w``. With ``recenter_frame="opencv"`` (default) the new world axes are
   the average camera's OpenCV axes (world +z = mean viewing direction, +y = mean image down);
   with ``"nerf"`` they are its OpenGL axes, exactly NeRF's recentred world (cameras look
   along world -z, as NeRF's NDC rays expect). The two differ by ``diag(1, -1, -1)`` on the world.
3. ``spherify`` (360-degree captures): world origin at the point closest to all optical axes
   (least squares), world +z towards the mean camera position, units such that the RMS camera
   distance is 1.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from anerf.data.parsers.errors import DatasetError
from anerf.data.parsers.scene import IMAGE_EXTENSIONS, ParsedScene, make_intrinsics, read_image_size
from anerf.geometry.cameras import Cameras
from anerf.geometry.conventions import check_poses, invert_pose
from anerf.geometry.camera_paths import average_pose, optical_axes_focus
from anerf.io import UnreadableArray, read_npy

__all__ = ["parse_llff", "llff_average_pose", "llff_to_opencv_rotation"]

_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    return invert_pose(torch.from_numpy(np.asarray(m, dtype=np.float64))).numpy()


def llff_to_opencv_rotation(rot_drb: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` LLFF rotation with columns [down, right, back] -> OpenCV [right, down, forward]."""
    return np.stack([rot_drb[..., 1], rot_drb[..., 0], -rot_drb[..., 2]], axis=-1)


def llff_average_pose(c2w: np.ndarray | torch.Tensor) -> np.ndarray:
    """The "average camera" of ``(N, 4, 4)`` OpenCV poses as ``(4, 4)`` float64 numpy
    (:func:`anerf.geometry.average_pose`; for OpenGL poses it is NeRF's ``poses_avg`` with y, z negated)."""
    return average_pose(torch.as_tensor(np.asarray(c2w.detach().cpu() if isinstance(c2w, torch.Tensor) else c2w),
                                        dtype=torch.float64)).numpy()


def _spherify_frame(c2w: np.ndarray) -> tuple[np.ndarray, float]:
    """World frame ``(4, 4)`` and scale of NeRF-style spherification of OpenCV poses ``(N, 4, 4)``."""
    centres = c2w[:, :3, 3]
    origin = optical_axes_focus(torch.from_numpy(c2w)).numpy()
    z = _normalize((centres - origin).mean(0))
    # World x: the mean camera "right" with its z component removed (keeps images roughly upright).
    helper = c2w[:, :3, 0].mean(0)
    helper = helper - helper.dot(z) * z
    if np.linalg.norm(helper) < 1e-6:
        helper = np.eye(3)[np.argmin(np.abs(z))]
        helper = helper - helper.dot(z) * z
    x = _normalize(helper)
    y = np.cross(z, x)
    frame = np.eye(4)
    frame[:3, 0], frame[:3, 1], frame[:3, 2], frame[:3, 3] = x, y, z, origin
    local = (_rigid_inverse(frame) @ c2w)[:, :3, 3]
    rms = float(np.sqrt((local ** 2).sum(-1).mean()))
    return frame, 1.0 / rms


def _image_dirs(scene_dir: Path) -> dict[int, Path]:
    """Existing image folders by downsampling factor: ``images`` -> 1, ``images_N`` -> N."""
    found: dict[int, Path] = {}
    for d in scene_dir.iterdir() if scene_dir.is_dir() else ():
        if not d.is_dir():
            continue
        if d.name == "images":
            found[1] = d
        elif (m := re.fullmatch(r"images_(\d+)", d.name)) and int(m.group(1)) > 0:
            found[int(m.group(1))] = d
    return found


def _list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS)


def parse_llff(
    scene_dir: str | Path,
    factor: int | None = None,
    *,
    bd_factor: float | None = 0.75,
    recenter: bool = True,
    spherify: bool = False,
    holdout_every: int | None = 8,
    recenter_frame: Literal["opencv", "nerf"] = "opencv",
    dtype: torch.dtype = torch.float32,
    rotation_atol: float = 1e-3,
) -> ParsedScene:
    """Parse an LLFF scene folder (``poses_bounds.npy`` + ``images[_N]/``).

    Args:
        scene_dir: the scene folder (or its ``poses_bounds.npy``).
        factor: image downsampling factor, i.e. the ``images_{factor}`` folder (1: ``images``).
            ``None``: ``images_8`` when present (NeRF's default for LLFF), else the most
            downsampled folder there is, else ``images``. A factor whose folder is absent uses
            ``images`` at full size, resized on load.
        bd_factor: rescale so that ``min(bounds) = 1 / bd_factor``; ``None`` keeps the units.
        recenter: make the average camera the identity (see the module docstring).
        spherify: re-centre and rescale for 360-degree captures (after recentring).
        holdout_every: every ``k``-th view is held out (``metadata["i_test"] = arange(N)[::k]``,
            the usual LLFF protocol with ``k = 8``); ``None`` or ``0``: no hold-out.
        recenter_frame: world axes after recentring: ``"opencv"`` (average camera = identity in our
            axes) or ``"nerf"`` (NeRF's world: average camera = identity in OpenGL axes).
        dtype: floating dtype of cameras and bounds (all maths in float64).
        rotation_atol: tolerance of the rotation check.

    Returns:
        A :class:`ParsedScene`: cameras at the actual image size with ``f`` scaled by the image
        width ratio (``3260.5 / 8`` for fern's ``images_8``) and a centred principal point;
        ``near``/``far`` the rescaled per-view bounds ``(B,)``; ``scene_scale`` the total world
        scale; ``metadata`` holds ``i_train``, ``i_test``, ``hwf_full`` (per view, ``(N, 3)``),
        ``factor``, ``image_dir`` and ``world_from_original``, the ``(4, 4)`` similarity taking the
        file's world coordinates to ours.

    Raises:
        DatasetError: naming the file for a wrong array shape, NaN values, non-positive bounds or
            hwf, non-rotation matrices, a missing image folder, or an image count mismatch.
    """
    if not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating dtype, got {dtype}")
    if recenter_frame not in ("opencv", "nerf"):
        raise ValueError(f"recenter_frame must be 'opencv' or 'nerf', got {recenter_frame!r}")
    scene_dir = Path(scene_dir)
    if scene_dir.is_file():
        scene_dir = scene_dir.parent
    file = scene_dir / "poses_bounds.npy"
    if not file.is_file():
        raise DatasetError(file, "file does not exist")
    try:
        arr = read_npy(file)
    except UnreadableArray as exc:
        raise DatasetError(file, exc.reason) from exc
    if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
        raise DatasetError(file, f"expected an (N, 17) array (3x5 pose|hwf + near, far per image), "
                                 f"got shape {arr.shape}", field="poses_bounds")
    if not np.issubdtype(arr.dtype, np.number):
        raise DatasetError(file, f"expected a numeric array, got dtype {arr.dtype}", field="poses_bounds")
    arr = arr.astype(np.float64)
    n = arr.shape[0]
    bad = np.flatnonzero(~np.isfinite(arr).all(1))
    if bad.size:
        raise DatasetError(file, f"row contains NaN or inf ({bad.size} bad rows)", field=f"poses_bounds[{bad[0]}]")
    mats = arr[:, :15].reshape(n, 3, 5)
    hwf = mats[:, :, 4].copy()  # (N, 3): height, width, focal at full resolution
    bounds = arr[:, 15:17].copy()  # (N, 2): near, far
    bad = np.flatnonzero((hwf <= 0).any(1))
    if bad.size:
        raise DatasetError(file, f"height, width, focal must be positive, got {hwf[bad[0]].tolist()}",
                           field=f"poses_bounds[{bad[0]}].hwf")
    bad = np.flatnonzero((bounds[:, 0] <= 0) | (bounds[:, 1] < bounds[:, 0]))
    if bad.size:
        raise DatasetError(file, f"bounds must satisfy 0 < near <= far, got {bounds[bad[0]].tolist()}",
                           field=f"poses_bounds[{bad[0]}].bounds")
    full_sizes = np.unique(hwf[:, :2], axis=0)
    if full_sizes.shape[0] != 1:
        raise DatasetError(file, f"views have different full-resolution sizes {full_sizes.tolist()}; "
                                 "a Cameras batch shares one image size", field="poses_bounds[:].hwf")

    c2w = np.tile(np.eye(4), (n, 1, 1))
    c2w[:, :3, :3] = llff_to_opencv_rotation(mats[:, :, :3])
    c2w[:, :3, 3] = mats[:, :, 3]
    problems = check_poses(torch.from_numpy(c2w), atol=rotation_atol)
    if problems:
        i, reason = problems[0]
        raise DatasetError(file, f"not a rigid camera-to-world pose: {reason}", field=f"poses_bounds[{i}]")

    # ---- images: pick the folder, check count and size, derive the real downsampling
    dirs = _image_dirs(scene_dir)
    resize_to_factor: int | None = None
    if factor is None:
        if not dirs:
            raise DatasetError(scene_dir, "no images/ or images_N/ folder")
        factor = 8 if 8 in dirs else max(dirs)
        image_dir = dirs[factor]
    elif factor in dirs:
        image_dir = dirs[factor]
    elif 1 in dirs:
        image_dir, resize_to_factor = dirs[1], factor
    else:
        raise DatasetError(scene_dir / f"images_{factor}", "image folder does not exist "
                                                           f"(found: {sorted(p.name for p in dirs.values())})")
    images = _list_images(image_dir)
    if len(images) != n:
        raise DatasetError(image_dir, f"{len(images)} images for {n} poses in {file.name}")
    sizes = {p: read_image_size(p) for p in images}
    (w_img, h_img) = sizes[images[0]]
    odd = [p for p, s in sizes.items() if s != (w_img, h_img)]
    if odd:
        raise DatasetError(odd[0], f"image is {sizes[odd[0]][0]}x{sizes[odd[0]][1]}, the others "
                                   f"{w_img}x{h_img}; a Cameras batch shares one image size")
    h_full, w_full = hwf[0, 0], hwf[0, 1]
    sx, sy = w_img / w_full, h_img / h_full
    if abs(h_full * sx - h_img) > 1.0:
        raise DatasetError(images[0], f"image is {w_img}x{h_img} but {file.name} stores {w_full:g}x{h_full:g} "
                                      "(width x height; different aspect ratio)")
    # NeRF divides the focal by the factor; scaling by the measured ratio is the same for exact
    # factors and stays right when the stored size is not an exact multiple.
    intr = make_intrinsics(hwf[:, 2] * sx, hwf[:, 2] * sy, [(w_img - 1) / 2.0] * n, [(h_img - 1) / 2.0] * n,
                            w_img, h_img, torch.float64)
    if resize_to_factor is not None:
        intr = intr.resize(max(1, round(w_img / resize_to_factor)), max(1, round(h_img / resize_to_factor)))

    # ---- world: bounds rescale, recentre, spherify
    world_from_original = np.eye(4)
    scale = 1.0
    if bd_factor is not None:
        scale = 1.0 / (bounds.min() * bd_factor)
        c2w[:, :3, 3] *= scale
        bounds = bounds * scale
        world_from_original = np.diag([scale, scale, scale, 1.0])
    if recenter:
        to_avg = _rigid_inverse(llff_average_pose(c2w))
        if recenter_frame == "nerf":
            to_avg = _FLIP_YZ @ to_avg  # world axes = the average camera's OpenGL axes
        c2w = to_avg @ c2w
        world_from_original = to_avg @ world_from_original
    if spherify:
        frame, sph_scale = _spherify_frame(c2w)
        to_frame = _rigid_inverse(frame)
        c2w = to_frame @ c2w
        c2w[:, :3, 3] *= sph_scale
        bounds = bounds * sph_scale
        scale *= sph_scale
        world_from_original = np.diag([sph_scale, sph_scale, sph_scale, 1.0]) @ to_frame @ world_from_original

    if holdout_every:
        i_test = list(range(0, n, holdout_every))
    else:
        i_test = []
    held_out = set(i_test)
    i_train = [i for i in range(n) if i not in held_out]
    metadata: dict[str, Any] = {
        "format": "llff",
        "i_train": i_train,
        "i_test": i_test,
        "factor": resize_to_factor or factor,
        "image_dir": image_dir,
        "hwf_full": torch.from_numpy(hwf),
        "bd_factor": bd_factor,
        "recenter": recenter,
        "recenter_frame": recenter_frame if recenter else None,
        "spherify": spherify,
        "bounds_range": (float(bounds.min()), float(bounds.max())),
        "world_from_original": torch.from_numpy(world_from_original),
    }
    bounds_t = torch.from_numpy(bounds).to(dtype)
    return ParsedScene(
        cameras=Cameras(intr.to(dtype), torch.from_numpy(c2w).to(dtype)),
        image_paths=list(images), names=[p.stem for p in images], source=file,
        near=bounds_t[:, 0].clone(), far=bounds_t[:, 1].clone(), scene_scale=scale, metadata=metadata,
    )
