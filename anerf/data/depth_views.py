"""Depth maps and masks of Blender / nerfstudio-format datasets, with their cameras.

:func:`load_depth_views` reads one split's cameras (:func:`~anerf.data.parsers.parse_blender`),
per-frame ``depth_file_path`` (float ``.npy`` or 16-bit PNG, times ``depth_unit_scale_factor``)
and ``mask_path`` / ``foreground_mask_path``; :func:`collection_objects` lists the objects of a
prepared collection (``index.json``). The multiview check (:mod:`anerf.eval.dataset_check`) and
the demo read datasets through these.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from anerf.data.parsers.errors import DatasetError
from anerf.geometry.cameras import Cameras
from anerf.io import UnreadableArray, read_npy

__all__ = ["DepthViews", "load_depth_views", "collection_objects"]


@dataclass
class DepthViews:
    """Views of one dataset split with their depth.

    Attributes:
        cameras: ``V`` cameras (OpenCV axes, our pixel convention).
        depth: ``(V, H, W)`` float32 metric z-depth, 0 = background.
        mask: ``(V, H, W)`` bool, ``depth > 0`` and the mask file (>= 128) where given.
        rgb: ``(V, H, W, 3)`` float32 colour, or ``None`` when images were not loaded.
        scene_scale: the dataset's own scale (``scene_scale`` or ``aabb`` in the json), or ``None``.
        names: ``V`` frame names.
    """

    cameras: Cameras
    depth: torch.Tensor
    mask: torch.Tensor
    rgb: torch.Tensor | None
    scene_scale: float | None
    names: list[str] = field(default_factory=list)


def _dataset_error(path: Path, reason: str, field_name: str | None = None) -> Exception:
    return DatasetError(path, reason, field=field_name)


def _resolve(base: Path, rel: str, exts: Sequence[str]) -> Path | None:
    p = base / rel
    if p.is_file():
        return p
    for ext in exts:
        cand = p.with_name(p.name + ext)
        if cand.is_file():
            return cand
    return None


def _read_depth(path: Path, unit_scale: float | None, file: Path, field_name: str) -> np.ndarray:
    """``(H, W)`` float32 metric depth from a float ``.npy`` or a 16-bit PNG of ``unit_scale`` metres per unit
    (absent: 1 for ``.npy``, nerfstudio's 1e-3 for PNG)."""
    if path.suffix.lower() == ".npy":
        try:
            arr = read_npy(path)
        except UnreadableArray as exc:
            raise _dataset_error(path, exc.reason) from exc
        if not np.issubdtype(arr.dtype, np.floating):
            raise _dataset_error(path, f"expected a float depth array, got dtype {arr.dtype}")
        # a float .npy is in world units unless the file says otherwise (ours: millimetres, factor 1e-3)
        arr = arr.astype(np.float32) * np.float32(1.0 if unit_scale is None else unit_scale)
    else:
        import imageio.v3 as iio

        arr = np.asarray(iio.imread(path))
        if arr.dtype != np.uint16:
            raise _dataset_error(path, f"expected a 16-bit depth PNG, got dtype {arr.dtype}")
        # nerfstudio's default for integer depth images is millimetres
        arr = arr.astype(np.float32) * np.float32(1e-3 if unit_scale is None else unit_scale)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise _dataset_error(file, f"depth map {path.name} has shape {arr.shape}, expected (H, W)", field_name)
    return np.where(np.isfinite(arr), arr, 0.0).astype(np.float32)


def _read_mask(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    arr = np.asarray(iio.imread(path))
    if arr.ndim == 3:
        arr = arr[..., 0]
    if arr.dtype == np.bool_:
        return arr
    return arr >= (128 if arr.dtype == np.uint8 else np.iinfo(arr.dtype).max // 2 + 1)


def _scene_scale_of(meta: Mapping[str, Any]) -> float | None:
    """``scene_scale``, or the bounding radius (half diagonal) of ``aabb`` ``[[min], [max]]``."""
    value = meta.get("scene_scale")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
        return float(value)
    aabb = meta.get("aabb")
    if aabb is not None:
        try:
            box = np.asarray(aabb, dtype=np.float64).reshape(2, 3)
        except (TypeError, ValueError):
            return None
        r = float(np.linalg.norm(box[1] - box[0]) / 2.0)
        if math.isfinite(r) and r > 0:
            return r
    return None


def load_depth_views(dataset_dir: str | Path, split: str = "train", indices: Sequence[int] | None = None,
                     load_rgb: bool = True) -> DepthViews:
    """Read cameras, depth, masks (and images) of one Blender / nerfstudio-format dataset.

    Cameras come from :func:`~anerf.data.parsers.parse_blender` (OpenGL ``transform_matrix``
    converted to OpenCV axes, nerfstudio ``cx - 0.5``); per frame ``depth_file_path`` (float
    ``.npy`` or 16-bit PNG z-depth times ``depth_unit_scale_factor``; absent, 1 for ``.npy`` and 1e-3 for
    PNG) and optional ``mask_path`` / ``foreground_mask_path`` (8-bit PNG, 255 = object) are read from the
    same json.

    Args:
        dataset_dir: the dataset folder (or its transforms file).
        split: which ``transforms_{split}.json``.
        indices: load only these frames (camera order); all by default.
        load_rgb: also read the images (only when every selected frame has one).

    Raises:
        DatasetError: for a missing depth file or malformed maps.
    """
    from anerf.data.parsers import find_transforms_file, parse_blender

    file = find_transforms_file(dataset_dir, split)
    scene = parse_blender(file)  # first: it reports unreadable or malformed files as DatasetError
    meta = json.loads(file.read_text())
    if indices is not None:
        scene = scene.subset(list(indices))
    frames = meta["frames"]
    base = file.parent
    depths, masks, rgbs = [], [], []
    for k, fi in enumerate(scene.view_data["frame_index"]):
        frame = frames[fi]
        where = f"frames[{fi}]"
        rel = frame.get("depth_file_path")
        if not isinstance(rel, str):
            raise _dataset_error(file, "missing depth map (required for the multiview check)", f"{where}.depth_file_path")
        path = _resolve(base, rel, (".npy", ".png"))
        if path is None:
            raise _dataset_error(file, f"depth file {base / rel} does not exist", f"{where}.depth_file_path")
        unit = frame.get("depth_unit_scale_factor", meta.get("depth_unit_scale_factor"))
        d = _read_depth(path, unit, file, f"{where}.depth_file_path")
        if d.shape != (scene.height, scene.width):
            raise _dataset_error(path, f"depth is {d.shape[1]}x{d.shape[0]}, cameras are {scene.width}x{scene.height}")
        m = d > 0
        mrel = frame.get("mask_path", frame.get("foreground_mask_path"))  # ours: 255 = object
        if isinstance(mrel, str):
            mpath = _resolve(base, mrel, (".png",))
            if mpath is None:
                raise _dataset_error(file, f"mask file {base / mrel} does not exist", f"{where}.mask_path")
            mk = _read_mask(mpath)
            if mk.shape != d.shape:
                raise _dataset_error(mpath, f"mask is {mk.shape[1]}x{mk.shape[0]}, depth is {d.shape[1]}x{d.shape[0]}")
            m &= mk
        depths.append(torch.from_numpy(d))
        masks.append(torch.from_numpy(np.ascontiguousarray(m)))
        if load_rgb and scene.image_paths[k] is not None:
            img = scene.load_image(k)
            rgbs.append(img[..., :3] if img.shape[-1] >= 3 else img[..., :1].expand(*img.shape[:2], 3))
    rgb = torch.stack(rgbs) if load_rgb and rgbs and len(rgbs) == len(depths) else None
    return DepthViews(cameras=scene.cameras, depth=torch.stack(depths), mask=torch.stack(masks), rgb=rgb,
                      scene_scale=_scene_scale_of(meta), names=list(scene.names))


def collection_objects(dataset_dir: Path) -> tuple[list[tuple[str, Path]], int]:
    """``([(id, folder)], skipped)``: the collection's ``ok`` objects, or the folder itself."""
    index = dataset_dir / "index.json"
    if not index.is_file():
        return [(dataset_dir.name, dataset_dir)], 0
    try:
        meta = json.loads(index.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _dataset_error(index, f"not a readable JSON file ({exc})") from exc
    entries = meta.get("objects") if isinstance(meta, dict) else None
    if not isinstance(entries, list):
        raise _dataset_error(index, "expected a list of objects", "objects")
    out, skipped = [], 0
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("path"), str):
            raise _dataset_error(index, "expected an object with a 'path'", f"objects[{k}]")
        if entry.get("status", "ok") != "ok":
            skipped += 1
            continue
        out.append((str(entry.get("id", entry["path"])), dataset_dir / entry["path"]))
    return out, skipped
