"""One scene for supervised fitting: train / test views, targets and per-ray bounds.

:func:`load_scene_data` reads a Blender / nerfstudio (``transforms_*.json``) or LLFF
(``poses_bounds.npy``) dataset into a :class:`SceneData`; :meth:`SceneData.rays` gives the rays
of every pixel of some cameras with their ``near`` / ``far`` (the scene box, or NDC for LLFF),
and the dataset's resolved :class:`~anerf.data.background.Background`.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from anerf.data.background import Background
from anerf.geometry import Cameras, RayBundle, intersect_aabb, ndc_rays, rays_from_cameras

__all__ = ["SceneData", "load_scene_data", "spread_subset", "scene_box", "check_view_memory"]


@dataclass
class SceneData:
    """Training and test views with everything the data decided."""

    kind: str  # "blender" or "llff"
    train: Cameras
    test: Cameras
    train_rgb: torch.Tensor  # (N, H, W, 3) targets (composited over the background when images have alpha)
    test_rgb: torch.Tensor
    aabb: torch.Tensor | None  # (2, 3) scene box, None for NDC
    has_alpha: bool
    depth_dir: Path | None  # dataset folder holding depth maps (ours), for the view-dependence test
    scene_center: torch.Tensor
    scene_radius: float
    source: Path
    ndc_intrinsics: Any = None

    @property
    def train_masks(self) -> torch.Tensor | None:
        """``(N, H, W)`` bool silhouettes of the training views (alpha > 0), or ``None`` without alpha."""
        if not self.has_alpha or self.train_rgb.shape[-1] != 4:
            return None
        return self.train_rgb[..., 3] > 0

    def with_box(self, aabb: torch.Tensor) -> "SceneData":
        """The same views in another scene box ``(2, 3)``: per-ray bounds, centre and radius follow it."""
        box = torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3)
        return replace(self, aabb=box, scene_center=box.mean(0), scene_radius=float((box[1] - box[0]).norm() / 2))

    @property
    def unbounded(self) -> bool:
        """Forward-facing NDC data (LLFF): no scene box, rays span ``[0, 1]``."""
        return self.kind == "llff"

    def rays(self, cams: Cameras, pixels: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """``origins, directions, near, far``, flattened: ``(N * H * W, ...)`` for every pixel of
        ``cams``, or ``(B * P, ...)`` through ``pixels (B, P, 2)``. Blender data: bounds from the
        scene box (``near >= 0.05``); LLFF: NDC rays with the reference camera."""
        rays = rays_from_cameras(cams, pixels).flatten()
        if self.kind == "llff":
            nd = ndc_rays(RayBundle(rays.origins, rays.directions, rays.z_scale), self.ndc_intrinsics, near=1.0)
            return nd.origins, nd.directions, nd.near, nd.far
        near, far, _ = intersect_aabb(rays.origins, rays.directions, self.aabb[0], self.aabb[1], min_near=0.05)
        return rays.origins, rays.directions, near, far

    def train_rays_at(self, index: torch.Tensor, offset: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The training rays of the flat pixel indices ``index (R,)`` (the order of ``rays(self.train)``:
        view-major, rows of pixels) through the pixel centres moved by ``offset (R, 2)`` pixels ``(du, dv)``."""
        h, w = self.train.height, self.train.width
        view, pixel = index // (h * w), index % (h * w)
        dtype = self.train.c2w.dtype
        uv = torch.stack([pixel % w, pixel // w], -1).to(dtype) + offset.to(dtype)
        return self.rays(self.train[view], uv[:, None])  # one camera per ray, one pixel each

    def fingerprint(self) -> dict[str, Any]:
        """What a resumed fit checks its data against: the kind, the view counts and the image size."""
        return {"kind": self.kind, "train_views": len(self.train), "test_views": len(self.test),
                "height": int(self.train.height), "width": int(self.train.width), "alpha": bool(self.has_alpha)}


def _first_existing(path: Path, names) -> Path | None:
    for n in names:
        if (path / n).is_file():
            return path / n
    return None


def spread_subset(count: int, keep: int | None) -> list[int]:
    """``keep`` indices of ``count`` views spread evenly over the list (first and last included), for
    sparse-view fits; all of them when ``keep`` is None or not smaller than ``count``.

    Blender's and LLFF's frame lists are ordered along the capture path, so even spacing in the list
    spreads the kept cameras over the views (the subset does not depend on a seed)."""
    if keep is None or keep >= count:
        return list(range(count))
    if keep < 1:
        raise ValueError(f"train_views must be >= 1, got {keep}")
    if keep == 1:
        return [0]
    return sorted({round(i * (count - 1) / (keep - 1)) for i in range(keep)})


def load_scene_data(path: str | Path, downscale: float = 1.0, background: str = "auto",
                    max_test_views: int | None = None,
                    train_views: int | None = None, alpha_background: str = "white") -> tuple[SceneData, Background]:
    """Load a Blender / nerfstudio or LLFF dataset; returns the data and the resolved background
    (:meth:`Background.resolve`: for ``"auto"``, ``alpha_background`` for images with alpha, else ``"none"``).
    ``train_views``: fit on that many of the training views, spread evenly (:func:`spread_subset`);
    the test views do not change.

    A folder's ``transforms_train.json`` (Blender) is read before its ``transforms.json``
    (nerfstudio). A nerfstudio ``transforms.json`` with ``train_filenames`` / ``val_filenames`` /
    ``test_filenames`` trains on the frames its ``train_filenames`` lists and tests on
    ``test_filenames`` (else ``val_filenames``), as nerfstudio splits it; without the lists every
    frame is both."""
    from anerf.data.parsers import parse_blender, parse_llff

    path = Path(path)
    if path.is_dir() and (path / "poses_bounds.npy").is_file():
        scene = parse_llff(path)
        if downscale != 1.0:
            warnings.warn("downscale is ignored for LLFF data; pick the images_N folder instead", stacklevel=2)
        train_idx, test_idx = scene.metadata["i_train"], scene.metadata["i_test"]  # every 8th held out (NeRF)
        if not train_idx:  # one view: the hold-out took it; fit on it and test on it too
            warnings.warn(f"{path}: {len(scene)} view(s) only; training and testing on the same view", stacklevel=2)
            train_idx = list(range(len(scene)))
        if max_test_views is not None:
            test_idx = test_idx[:max_test_views]
        train_idx = [train_idx[i] for i in spread_subset(len(train_idx), train_views)]
        train, test = scene.subset(train_idx), scene.subset(test_idx)
        check_view_memory(train, test, path / "poses_bounds.npy")
        rgb_tr = train.load_images()[..., :3]
        rgb_te = test.load_images()[..., :3]
        centers = scene.cameras.centers
        data = SceneData("llff", train.cameras, test.cameras, rgb_tr, rgb_te, None, False, None,
                         centers.mean(0), float(scene.near.min()) if scene.near is not None else 1.0, path,
                         ndc_intrinsics=scene.cameras.intrinsics[0])
        return data, Background.resolve(background, has_alpha=False)

    train_file = path if path.is_file() else _first_existing(path, ["transforms_train.json", "transforms.json"])
    if train_file is None:
        raise FileNotFoundError(f"{path}: no transforms_train.json / transforms.json / poses_bounds.npy")
    folder = train_file.parent
    kw = {"skip_missing_images": True, "downscale": downscale}
    lists = _nerfstudio_split_lists(train_file)
    if lists:  # nerfstudio's transforms.json with train / val / test_filenames: the splits it lists
        train = parse_blender(train_file, "train", split_lists=True, **kw)
        test_split = next((s for s in ("test", "val") if s in lists), None)
        test = parse_blender(train_file, test_split, split_lists=True, **kw) if test_split else train
    else:
        test_file = _first_existing(folder, ["transforms_test.json", "transforms_val.json"])
        train = parse_blender(train_file, **kw)
        test = parse_blender(test_file, **kw) if test_file is not None and test_file != train_file else train
    if len(train) == 0:
        _no_images(train_file)
    if len(test) == 0:
        test = train
    if train_views is not None and train_views < len(train):
        train = train.subset(spread_subset(len(train), train_views))
    if max_test_views is not None and len(test) > max_test_views:
        test = test.subset(list(range(max_test_views)))
    meta = json.loads(train_file.read_text())
    box = scene_box(meta, train_file)
    check_view_memory(train, test, train_file)
    img_tr = train.load_images()
    img_te = test.load_images()
    has_alpha = img_tr.shape[-1] == 4
    center = box.mean(0)
    radius = float((box[1] - box[0]).norm() / 2)
    depth_dir = folder if train.metadata.get("has_depth") or any("depth_file_path" in f for f in meta.get("frames", [])) \
        else None
    data = SceneData("blender", train.cameras, test.cameras, img_tr, img_te, box, has_alpha, depth_dir, center,
                     radius, path)
    return data, Background.resolve(background, has_alpha, alpha_background)


#: bytes a fit holds per pixel, at least: a training pixel's float RGB target and its ray (origin,
#: direction, near, far), a test pixel's float RGB
BYTES_PER_TRAIN_PIXEL = 4 * (3 + 8)
BYTES_PER_TEST_PIXEL = 4 * 3


def check_view_memory(train, test, file: Path) -> None:
    """Refuse views whose pixels cannot fit in memory (:func:`anerf.limits.check_memory`) before
    decoding them: an image size of 100000 px in the file, or a downscale of 0.001, would otherwise
    fail inside an allocation. ``train``, ``test``: the :class:`ParsedScene` s of the fit."""
    from anerf.limits import check_memory

    need = (len(train) * train.width * train.height * BYTES_PER_TRAIN_PIXEL
            + len(test) * test.width * test.height * BYTES_PER_TEST_PIXEL)
    check_memory(f"{file}: {len(train)} training and {len(test)} test views at {train.width}x{train.height} px",
                 float(need), "the downscale (anerf fit --downscale, FitConfig.downscale) or the image size "
                              "the file declares ('w' / 'h')")


def scene_box(meta: dict[str, Any], file: Path) -> torch.Tensor:
    """The ``(2, 3)`` scene box of a transforms file: its ``aabb`` (``[[xmin, ymin, zmin], [xmax, ymax,
    zmax]]``, finite, min below max), or +-1.5 (NeRF-Synthetic's) when it has none.

    Raises:
        DatasetError: naming the file and ``aabb``.
    """
    from anerf.data.parsers import DatasetError

    if "aabb" not in meta:
        return torch.tensor([[-1.5] * 3, [1.5] * 3])
    value = meta["aabb"]
    shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:80] + "..."
    try:
        box = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise DatasetError(file, f"expected [[xmin, ymin, zmin], [xmax, ymax, zmax]] (numbers), got {shown}",
                           field="aabb") from None
    if box.shape != (2, 3):
        raise DatasetError(file, f"expected [[xmin, ymin, zmin], [xmax, ymax, zmax]] (shape (2, 3)), got shape "
                                 f"{tuple(box.shape)}: {shown}", field="aabb")
    if not torch.isfinite(box).all() or not (box[0] < box[1]).all():
        raise DatasetError(file, f"expected finite corners with min < max on every axis, got {shown}", field="aabb")
    return box.float()


def _nerfstudio_split_lists(file: Path) -> set[str]:
    """The splits a nerfstudio ``transforms.json`` lists (``{split}_filenames``); empty for other files.
    As nerfstudio, a file that lists some splits must list the training split."""
    from anerf.data.parsers import DatasetError

    if file.name != "transforms.json":
        return set()
    try:
        meta = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return set()  # parse_blender names the problem
    lists = {s for s in ("train", "val", "test") if isinstance(meta, dict) and f"{s}_filenames" in meta}
    if lists and "train" not in lists:
        raise DatasetError(file, f"lists {', '.join(sorted(f'{s}_filenames' for s in lists))} but not the "
                                 "training split's files", field="train_filenames")
    return lists


def _no_images(train_file: Path) -> None:
    """Raise the error of a transforms file none of whose frames has its image on disk."""
    from anerf.data.parsers import DatasetError

    frames = json.loads(train_file.read_text()).get("frames") or []
    if not frames:
        raise DatasetError(train_file, "lists no frames")
    first = (train_file.parent / str(frames[0].get("file_path", "?"))).as_posix()
    raise DatasetError(train_file, f"none of its {len(frames)} frames has its image file (the first: {first}); "
                                   "nothing to fit")
