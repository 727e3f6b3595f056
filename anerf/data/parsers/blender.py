"""Blender / NeRF-Synthetic ``transforms_*.json`` and nerfstudio ``transforms.json``.

Both formats store one ``transform_matrix`` per frame: a camera-to-world pose with OpenGL
camera axes (x right, y up, z back); we convert it to OpenCV axes (x right, y down, z forward)
with :func:`~anerf.geometry.conventions.opengl_to_opencv`, leaving the world frame untouched.

Intrinsics, in order of precedence (a frame's own key overrides the file-level key):

* ``fl_x``, ``fl_y`` (pixels) -- nerfstudio; else
* ``camera_angle_x`` (and optionally ``camera_angle_y``), full field of view in radians across
  the image edges: ``fx = (W / 2) / tan(angle / 2)``; ``fy = fx`` unless given.
* ``cx``, ``cy`` -- nerfstudio puts pixel centres at ``+0.5``, so ``cx_ours = cx - 0.5``;
  absent, the principal point is centred: ``cx = (W - 1) / 2``.
* ``w``, ``h`` -- absent (NeRF-Synthetic), the size is read from the first image on disk.

``file_path`` may carry the image's extension (nerfstudio) or not (Blender / NeRF-Synthetic:
``./train/r_0`` means ``./train/r_0.png``). A nerfstudio ``transforms.json`` with
``train_filenames`` / ``val_filenames`` / ``test_filenames`` gives the frames of each split, as
nerfstudio reads them (see ``split_lists`` of :func:`parse_blender`).

Distortion coefficients (``k1, k2, k3, k4, p1, p2``) are recorded in ``metadata`` and ignored
(with a warning when non-zero): :class:`~anerf.geometry.cameras.Cameras` are pinhole.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from anerf.data.parsers.errors import DatasetError, DatasetWarning
from anerf.data.parsers.scene import IMAGE_EXTENSIONS, ParsedScene, make_intrinsics, read_image_size
from anerf.geometry.cameras import Cameras, focal_from_fov
from anerf.geometry.conventions import check_poses, opengl_to_opencv

__all__ = ["parse_blender", "find_transforms_file"]

_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y")
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def find_transforms_file(path: str | Path, split: str = "train") -> Path:
    """The transforms file of ``path``: the file itself, or in a scene folder
    ``transforms_{split}.json`` (Blender) falling back to ``transforms.json`` (nerfstudio).

    Raises:
        DatasetError: when nothing suitable exists.
    """
    path = Path(path)
    if path.is_file():
        return path
    if path.is_dir():
        for name in (f"transforms_{split}.json", "transforms.json"):
            if (path / name).is_file():
                return path / name
        raise DatasetError(path, f"no transforms_{split}.json or transforms.json in this folder")
    raise DatasetError(path, "no such file or folder")


def _resolve_image(base: Path, file_path: str) -> tuple[Path, bool]:
    """``(path, exists)`` for a frame's ``file_path``; Blender often omits the extension ('./train/r_0')."""
    p = base / file_path
    if p.suffix.lower() in IMAGE_EXTENSIONS:
        return p, p.is_file()
    for ext in IMAGE_EXTENSIONS:
        cand = p.with_name(p.name + ext)
        if cand.is_file():
            return cand, True
    if p.is_file():  # an image without an extension
        return p, True
    return p.with_name(p.name + ".png"), False


def _number(value: Any, path: Path, field: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DatasetError(path, f"expected a finite number, got {value!r}", field=field)
    if positive and value <= 0:
        raise DatasetError(path, f"expected a positive number, got {value!r}", field=field)
    return float(value)


def _size(value: Any, path: Path, field: str) -> int:
    v = _number(value, path, field, positive=True)
    if v != int(v):
        raise DatasetError(path, f"expected a whole number of pixels, got {value!r}", field=field)
    return int(v)


def _matrix(value: Any, path: Path, field: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise DatasetError(path, f"expected a 4x4 matrix of numbers ({exc})", field=field) from exc
    if m.shape != (4, 4):
        raise DatasetError(path, f"expected a 4x4 matrix, got shape {m.shape}", field=field)
    if not np.isfinite(m).all():
        raise DatasetError(path, "matrix contains NaN or inf", field=field)
    return m


def _focal(get, i: int, file: Path, focal_key: str, angle_key: str, size: int) -> float | None:
    """Frame ``i``'s focal length in pixels from ``focal_key`` or the field of view ``angle_key``; None if neither."""
    if (fl := get(i, focal_key)) is not None:
        return _number(fl[0], file, fl[1], positive=True)
    if (ang := get(i, angle_key)) is not None:
        a = _number(ang[0], file, ang[1], positive=True)
        if a >= math.pi:
            raise DatasetError(file, f"field of view {a} rad is not below pi", field=ang[1])
        return focal_from_fov(a, size)
    return None


def parse_blender(
    path: str | Path,
    split: str = "train",
    *,
    skip_missing_images: bool = False,
    require_images: bool = False,
    downscale: float = 1.0,
    width: int | None = None,
    height: int | None = None,
    dtype: torch.dtype = torch.float32,
    rotation_atol: float = 1e-3,
    split_lists: bool | None = None,
) -> ParsedScene:
    """Parse a Blender / NeRF-Synthetic or nerfstudio transforms file.

    Args:
        path: a ``transforms_*.json`` / ``transforms.json`` file, or the scene folder holding it.
        split: with a folder, which ``transforms_{split}.json`` to read.
        skip_missing_images: drop frames whose image file is absent (they stay listed in
            ``missing_images``); by default they are kept with ``image_paths[i] = None``.
        require_images: raise when any image is absent.
        downscale: divide the image size by this factor (``2`` -> 400 x 400 for NeRF-Synthetic);
            intrinsics follow (``f -> f / s``, ``c -> (c + 0.5) / s - 0.5``); images are resized on load.
        width, height: target size instead of ``downscale`` (one given: the other keeps the aspect).
        dtype: floating dtype of the cameras (poses are parsed in float64 first).
        rotation_atol: tolerance of the rotation check (orthonormality, ``det = +1``).
        split_lists: keep only the frames the file's ``{split}_filenames`` lists (nerfstudio's split
            lists; a file without that key keeps every frame). Default: when ``path`` is a folder
            read through its ``transforms.json`` (no ``transforms_{split}.json``); a file path keeps
            all its frames.

    Returns:
        A :class:`ParsedScene` of ``B`` cameras (OpenCV axes); ``near``/``far`` are ``None``
        (the formats do not store them). ``view_data["frame_index"]`` is each camera's index in
        the file's ``frames`` list.

    Raises:
        DatasetError: naming the file and the field for missing keys, malformed or non-rigid
            matrices, NaN values, frames of different image sizes, or missing images with
            ``require_images=True``.
    """
    if not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating dtype, got {dtype}")
    if downscale <= 0:
        raise ValueError(f"downscale must be positive, got {downscale}")
    file = find_transforms_file(path, split)
    try:
        meta = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(file, f"not a readable JSON file ({exc})") from exc
    if not isinstance(meta, dict):
        raise DatasetError(file, f"expected a JSON object at the top level, got {type(meta).__name__}")
    if "frames" not in meta:
        raise DatasetError(file, "missing required key (the list of frames)", field="frames")
    frames = meta["frames"]
    if not isinstance(frames, list) or not frames:
        raise DatasetError(file, "expected a non-empty list of frames", field="frames")

    base = file.parent
    names: list[str] = []
    paths: list[Path] = []
    exists: list[bool] = []
    mats: list[np.ndarray] = []
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise DatasetError(file, f"expected an object, got {type(frame).__name__}", field=f"frames[{i}]")
        for key in ("file_path", "transform_matrix"):
            if key not in frame:
                raise DatasetError(file, "missing required key", field=f"frames[{i}].{key}")
        if not isinstance(frame["file_path"], str):
            raise DatasetError(file, f"expected a string, got {frame['file_path']!r}", field=f"frames[{i}].file_path")
        mats.append(_matrix(frame["transform_matrix"], file, f"frames[{i}].transform_matrix"))
        names.append(frame["file_path"])
        p, ok = _resolve_image(base, frame["file_path"])
        paths.append(p)
        exists.append(ok)

    c2w_gl = torch.from_numpy(np.stack(mats))
    problems = check_poses(c2w_gl, atol=rotation_atol)
    if problems:
        i, reason = problems[0]
        more = f" ({len(problems) - 1} more invalid poses)" if len(problems) > 1 else ""
        raise DatasetError(file, f"not a rigid camera-to-world pose: {reason}{more}",
                           field=f"frames[{i}].transform_matrix")

    # ---- image size: the file's w/h (per frame may override) or the first image on disk
    first_image = next((p for p, ok in zip(paths, exists) if ok), None)
    needs_disk_size = any("w" not in f or "h" not in f for f in frames) and ("w" not in meta or "h" not in meta)
    disk_size: tuple[int, int] | None = None
    if first_image is not None:
        try:
            disk_size = read_image_size(first_image)
        except DatasetError:
            if needs_disk_size:  # only fatal when the size must come from this image
                raise

    def get(i: int, key: str) -> tuple[Any, str] | None:
        """A frame's own value of ``key`` or the file-level one, with the field name to blame."""
        if key in frames[i]:
            return frames[i][key], f"frames[{i}].{key}"
        if key in meta:
            return meta[key], key
        return None

    sizes: list[tuple[int, int]] = []
    fx, fy, cx, cy = [], [], [], []
    for i in range(len(frames)):
        w_val, h_val = get(i, "w"), get(i, "h")
        if w_val is not None and h_val is not None:
            W, H = _size(w_val[0], file, w_val[1]), _size(h_val[0], file, h_val[1])
        elif disk_size is not None:
            W, H = disk_size
        else:
            raise DatasetError(file, "no 'w'/'h' given and no image on disk to read the size from",
                               field=f"frames[{i}]")
        sizes.append((W, H))
        fx_i = _focal(get, i, file, "fl_x", "camera_angle_x", W)
        if fx_i is None:
            raise DatasetError(file, "no focal length: expected 'camera_angle_x' or 'fl_x' (file-level or per frame)",
                               field=f"frames[{i}]")
        fy_i = _focal(get, i, file, "fl_y", "camera_angle_y", H)
        if fy_i is None:
            fy_i = fx_i
        c = get(i, "cx")
        cx_i = _number(c[0], file, c[1]) - 0.5 if c is not None else (W - 1) / 2.0  # nerfstudio: centres at +0.5
        c = get(i, "cy")
        cy_i = _number(c[0], file, c[1]) - 0.5 if c is not None else (H - 1) / 2.0
        fx.append(fx_i)
        fy.append(fy_i)
        cx.append(cx_i)
        cy.append(cy_i)

    distinct = sorted(set(sizes))
    if len(distinct) > 1:
        k = next(i for i, s in enumerate(sizes) if s != sizes[0])
        raise DatasetError(
            file, f"frames have different image sizes {['%dx%d' % s for s in distinct]} (frames[0] is "
                  f"{sizes[0][0]}x{sizes[0][1]}, frames[{k}] is {sizes[k][0]}x{sizes[k][1]}); a Cameras batch "
                  "shares one image size -- split the file by size or resize the images", field=f"frames[{k}].w")
    W, H = sizes[0]
    if disk_size is not None and disk_size != (W, H):
        dw, dh = disk_size
        if abs(dh * W / dw - H) > 1.0:
            raise DatasetError(first_image, f"image is {dw}x{dh} but the transforms file says {W}x{H} "
                                            "(different aspect ratio)")

    # ---- target size
    if width is not None or height is not None:
        new_w = width if width is not None else max(1, round(W * height / H))
        new_h = height if height is not None else max(1, round(H * width / W))
    else:
        new_w, new_h = max(1, round(W / downscale)), max(1, round(H / downscale))
    intr = make_intrinsics(fx, fy, cx, cy, W, H, torch.float64)
    if (new_w, new_h) != (W, H):
        intr = intr.resize(new_w, new_h)
    cameras = Cameras(intr.to(dtype), opengl_to_opencv(c2w_gl).to(dtype))

    # ---- missing images
    missing = [p for p, ok in zip(paths, exists) if not ok]
    if missing:
        if require_images:
            k = exists.index(False)
            raise DatasetError(file, f"{len(missing)} of {len(frames)} frames have no image file "
                                     f"(first: {missing[0]})", field=f"frames[{k}].file_path")
        action = "dropped" if skip_missing_images else "kept with image_paths None (use .available())"
        warnings.warn(f"{file}: {len(missing)} of {len(frames)} frames have no image file "
                      f"(first: {missing[0]}); {action}", DatasetWarning, stacklevel=2)

    distortion = {k: meta[k] for k in _DISTORTION_KEYS if k in meta}
    if any(isinstance(v, (int, float)) and v != 0 for v in distortion.values()):
        warnings.warn(f"{file}: lens distortion {distortion} is ignored (pinhole cameras)", DatasetWarning,
                      stacklevel=2)
    is_nerfstudio = any(k in meta or k in frames[0] for k in ("fl_x", "cx", "w"))
    metadata: dict[str, Any] = {
        "format": "nerfstudio" if is_nerfstudio else "blender",
        "split": file.stem[len("transforms_"):] if file.stem.startswith("transforms_") else None,
        "original_size": (W, H),
        "size": (new_w, new_h),
        "distortion": distortion,
        "extra": {k: v for k, v in meta.items()
                  if k != "frames" and k not in _INTRINSIC_KEYS and k not in _DISTORTION_KEYS},
    }
    if "camera_angle_x" in meta:
        metadata["camera_angle_x"] = meta["camera_angle_x"]

    scene = ParsedScene(
        cameras=cameras,
        image_paths=[p if ok else None for p, ok in zip(paths, exists)],
        names=names, source=file, missing_images=missing, metadata=metadata,
        view_data={"frame_index": list(range(len(frames)))},
    )
    if split_lists is None:
        split_lists = Path(path).is_dir() and file.name == "transforms.json"
    key = f"{split}_filenames"
    if split_lists and key in meta:
        scene = scene.subset(_split_indices(meta[key], names, file, key))
        scene.metadata["split"] = split
    return scene.available() if skip_missing_images else scene


def _split_indices(listed: Any, names: list[str], file: Path, key: str) -> list[int]:
    """Frame indices whose ``file_path`` is in nerfstudio's split list ``listed`` (``./`` ignored, as pathlib does)."""
    if not isinstance(listed, list) or not all(isinstance(x, str) for x in listed):
        raise DatasetError(file, "expected a list of file paths", field=key)
    wanted = {Path(x).as_posix() for x in listed}
    have = [Path(n).as_posix() for n in names]
    unmatched = sorted(wanted - set(have))
    if unmatched:
        raise DatasetError(file, f"{len(unmatched)} listed files are no frame's file_path (first: {unmatched[0]})",
                           field=key)
    keep = [i for i, n in enumerate(have) if n in wanted]
    if not keep:
        raise DatasetError(file, "the split lists no frames", field=key)
    return keep
