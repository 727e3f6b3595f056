"""Image collections for adversarial training: real images plus what the data says about them.

:func:`load_collection` reads one of three layouts and returns an :class:`ImageCollection`:

* a **prepared dataset** (``anerf prepare``: ``index.json`` + one Blender-format folder per
  object, or a single object folder): every train view, the pose prior recorded in the
  manifests (the sampler that drew the cameras), the field of view of the cameras and the
  real poses (for renders at the data's poses);
* a **3D Chairs** ``rendered_chairs`` tree: the continuous 3D Chairs prior (azimuth uniform,
  elevation between 20 and 30 degrees), distances rescaled so that the image half-width at the
  object centre is 1 (objects fill the ``[-1, 1]^3`` box the way the renders fill the frame);
* an **image folder** (CelebA style, centre-cropped and resized): pi-GAN's Gaussian face prior
  about a frontal view, a narrow 12 degree field of view at distance 9.5 (the box ``[-1, 1]^3``
  just fills the frame).

The background is derived from the data: RGBA images are composited over white (and white is
the background); otherwise, when the image borders are one colour across the collection
(standard deviation below 0.03, e.g. 3D Chairs' white), that colour; else none (the field has
to model what is behind the object).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from anerf.data.parsers.errors import DatasetError
from anerf.geometry import PoseSampler, make_pose_sampler

__all__ = ["ImageCollection", "load_collection", "detect_layout", "FACE_PRIOR", "CHAIRS3D_VIEW_HALF_WIDTH",
           "UpsampledImages"]

#: Pose prior of image folders (pi-GAN's face prior; radians), camera on +x looking at the origin.
FACE_PRIOR = {"name": "gaussian", "options": {"radius": 9.5, "mean_azimuth": 0.0, "mean_elevation": 0.0,
                                             "std_azimuth": 0.3, "std_elevation": 0.155}}
FACE_FOV_DEG = 12.0
#: 3D Chairs renders: object box half-width seen at the image edge, at the object centre.
CHAIRS3D_VIEW_HALF_WIDTH = 1.0
_BORDER_STD_MAX = 0.03


@dataclass
class ImageCollection:
    """Real images of a collection with the camera model the generator should use.

    Attributes:
        images: ``(N, H, W, 3)`` uint8 (kept compact; :meth:`batch` converts).
        kind: ``"prepared"``, ``"chairs3d"`` or ``"image_folder"``.
        source: the folder read.
        pose_prior: ``{"name", "options"}`` for :func:`anerf.geometry.make_pose_sampler`.
        fov_x: horizontal field of view of the cameras (radians).
        aabb: ``(2, 3)`` box holding the objects.
        background: ``[r, g, b]`` in ``[0, 1]`` or ``None``.
        poses: ``(N, 4, 4)`` real camera-to-world poses (prepared data), or ``None``.
        info: counts and provenance for ``config.json``.
        alphas: ``(N, H, W)`` uint8 object coverage of each image (prepared data: the renders'
            alpha, area-resized like the colour; 3D Chairs: pixels off the white background), or
            ``None`` (image folders). A discriminator that judges silhouettes reads it.
    """

    images: torch.Tensor
    kind: str
    source: Path
    pose_prior: dict[str, Any]
    fov_x: float
    aabb: torch.Tensor
    background: list[float] | None
    poses: torch.Tensor | None = None
    info: dict[str, Any] | None = None
    alphas: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.images.shape[0]

    @property
    def resolution(self) -> int:
        return int(self.images.shape[1])

    def pose_sampler(self) -> PoseSampler:
        return make_pose_sampler(self.pose_prior["name"], **self.pose_prior["options"])

    def batch(self, index: torch.Tensor, alpha: bool = False) -> torch.Tensor:
        """Images ``index`` as ``(B, 3, H, W)`` float in ``[-1, 1]`` (the discriminator's range);
        with ``alpha``, ``(B, 4, H, W)``: the object coverage as a fourth channel, in ``[-1, 1]`` too."""
        x = self.images[index].permute(0, 3, 1, 2).float()
        if alpha:
            if self.alphas is None:
                raise DatasetError(self.source, f"a {self.kind} collection has no object masks (alpha)")
            x = torch.cat([x, self.alphas[index][:, None].float()], 1)
        return x / 127.5 - 1.0

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "source": str(self.source), "images": len(self), "resolution": self.resolution,
                "pose_prior": self.pose_prior, "fov_x_deg": math.degrees(self.fov_x),
                "aabb": self.aabb.tolist(), "background": self.background, **(self.info or {})}


def detect_layout(path: str | Path) -> str:
    """``"prepared"``, ``"chairs3d"`` or ``"image_folder"`` for a folder (DatasetError otherwise)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(path, "does not exist")
    if not path.is_dir():
        raise DatasetError(path, "expected a folder (a prepared dataset, rendered_chairs, or an image folder)")
    if (path / "index.json").is_file() or (path / "manifest.json").is_file():
        return "prepared"
    if (path / "rendered_chairs").is_dir() or any(p.is_dir() and (p / "renders").is_dir()
                                                  for p in list(path.iterdir())[:50]):
        return "chairs3d"
    return "image_folder"


class UpsampledImages(UserWarning):
    """A collection's images are smaller than the training resolution: they are upsampled (no detail added)."""


def _warn_if_upsampled(path: Path, width: int, height: int, resolution: int, side: int | None = None) -> None:
    """Warn, naming the sizes, when ``width x height`` source images (their square crops of ``side`` pixels,
    when cut) are blown up to ``resolution``."""
    side = min(width, height) if side is None else side
    if side < resolution:
        crop = f" (square crops of {side})" if side < min(width, height) else ""
        warnings.warn(f"{path}: the images are {width} x {height} pixels{crop}, upsampled to {resolution} x "
                      f"{resolution} for training (blurred, no detail added); use images of at least {resolution} "
                      "pixels, or a lower --resolution", UpsampledImages, stacklevel=4)


def _to_uint8(images: torch.Tensor) -> torch.Tensor:
    return (images.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8)


def _resize(images: torch.Tensor, resolution: int) -> torch.Tensor:
    """``(N, H, W, 3)`` float -> ``(N, r, r, 3)``: area filter for integer factors, else antialiased bilinear."""
    n, h, w, _ = images.shape
    if (h, w) == (resolution, resolution):
        return images
    x = images.permute(0, 3, 1, 2)
    if h % resolution == 0 and w % resolution == 0:
        x = F.interpolate(x, size=(resolution, resolution), mode="area")
    else:
        x = F.interpolate(x, size=(resolution, resolution), mode="bilinear", antialias=True, align_corners=False)
    return x.permute(0, 2, 3, 1)


def _off_white(images: torch.Tensor) -> torch.Tensor:
    """``(N, H, W, 3)`` float over white -> ``(N, H, W, 1)``: 1 where some channel is below ``1 - 10/255``
    (the silhouette rule of :mod:`anerf.eval.silhouette` for white-background renders)."""
    return (images.min(-1, keepdim=True).values < 1.0 - 10.0 / 255.0).to(images.dtype)


def _border_background(images: torch.Tensor) -> list[float] | None:
    """The images' border colour when it is one colour across the collection, else None."""
    x = images.float() / 255.0 if images.dtype == torch.uint8 else images
    border = torch.cat([x[:, 0], x[:, -1], x[:, :, 0], x[:, :, -1]], 1).reshape(-1, 3)
    if border.std(0).max() < _BORDER_STD_MAX:
        return [round(float(v), 4) for v in border.mean(0)]
    return None


def _object_folders(path: Path) -> list[Path]:
    if (path / "index.json").is_file():
        index = json.loads((path / "index.json").read_text())
        folders = [path / o["path"] for o in index.get("objects", [])]
        if not folders:
            raise DatasetError(path / "index.json", "lists no prepared objects", field="objects")
        return folders
    return [path]


def _load_prepared(path: Path, resolution: int, max_images: int | None) -> ImageCollection:
    from anerf.data.parsers import parse_blender

    images, alphas, poses, priors, fovs = [], [], [], [], []
    count = 0
    for folder in _object_folders(path):
        manifest_path = folder / "manifest.json"
        if not manifest_path.is_file():
            raise DatasetError(folder, "no manifest.json (object not prepared completely; rerun anerf prepare)")
        manifest = json.loads(manifest_path.read_text())
        if "sampler" not in manifest:
            raise DatasetError(manifest_path, "missing the pose sampler description", field="sampler")
        scene = parse_blender(folder / "transforms_train.json").available()
        if len(scene) == 0:
            continue
        _warn_if_upsampled(folder, scene.width, scene.height, resolution)
        downscale = scene.width / resolution
        if downscale != 1.0:
            scene = parse_blender(folder / "transforms_train.json", downscale=downscale).available()
        img = scene.load_images()
        if img.shape[-1] == 4:
            alpha = img[..., 3:]
            img = img[..., :3] * alpha + (1.0 - alpha)  # over white
        else:  # RGB renders over white: the object is what is not background
            alpha = _off_white(img)
        alphas.append(_to_uint8(_resize(alpha.expand(*alpha.shape[:-1], 3), resolution))[..., 0])
        images.append(_to_uint8(_resize(img, resolution)))
        poses.append(scene.cameras.c2w.float())
        priors.append(manifest["sampler"])
        fovs.append(float(scene.cameras.intrinsics.fov_x[0]))
        count += len(scene)
        if max_images is not None and count >= max_images:
            break
    if not images:
        raise DatasetError(path, "no train views with images found")
    first = json.dumps(priors[0], sort_keys=True)
    if any(json.dumps(p, sort_keys=True) != first for p in priors):
        raise DatasetError(path, "objects were prepared with different pose samplers; prepare them with one")
    if max(fovs) - min(fovs) > 1e-4:
        raise DatasetError(path, f"objects have different fields of view ({min(fovs):.4f}..{max(fovs):.4f} rad)")
    imgs, masks = torch.cat(images), torch.cat(alphas)
    c2w = torch.cat(poses)
    if max_images is not None:
        imgs, masks, c2w = imgs[:max_images], masks[:max_images], c2w[:max_images]
    return ImageCollection(imgs, "prepared", path, priors[0], fovs[0], torch.tensor([[-1.0] * 3, [1.0] * 3]),
                           [1.0, 1.0, 1.0], c2w, {"objects": len(images)}, masks)


def _load_chairs3d(path: Path, resolution: int, max_images: int | None) -> ImageCollection:
    from anerf.data.parsers import CHAIRS3D_DISTANCE, CHAIRS3D_FOV_DEG, parse_chairs3d

    root = path / "rendered_chairs" if (path / "rendered_chairs").is_dir() else path
    half = math.radians(CHAIRS3D_FOV_DEG) / 2
    radius = CHAIRS3D_VIEW_HALF_WIDTH / math.tan(half)
    scene = parse_chairs3d(root, image_size=resolution, distance_scale=radius / CHAIRS3D_DISTANCE)
    n = len(scene) if max_images is None else min(len(scene), max_images)
    imgs = scene.load_images(list(range(n)), background=1.0)[..., :3]
    masks = _to_uint8(_off_white(imgs))[..., 0]
    imgs = _to_uint8(imgs)
    prior = {"name": "chairs3d", "options": {"mode": "continuous", "radius": radius}}
    return ImageCollection(imgs, "chairs3d", path, prior, math.radians(CHAIRS3D_FOV_DEG),
                           torch.tensor([[-1.0] * 3, [1.0] * 3]), _border_background(imgs),
                           scene.cameras.c2w[:n].float(), {"models": len(scene.metadata.get("models", []))}, masks)


def _load_image_folder(path: Path, resolution: int, max_images: int | None, center_crop) -> ImageCollection:
    from anerf.data.parsers.image_folder import load_image_folder

    folder = load_image_folder(path, resolution, center_crop=center_crop, max_images=max_images)
    _warn_if_upsampled(path, *folder.source_size, resolution, folder.crop_box[2])
    imgs = _to_uint8(folder.images)
    return ImageCollection(imgs, "image_folder", path, FACE_PRIOR, math.radians(FACE_FOV_DEG),
                           torch.tensor([[-1.0] * 3, [1.0] * 3]), _border_background(imgs), None,
                           {"source_size": list(folder.source_size)})


def load_collection(path: str | Path, resolution: int, *, max_images: int | None = None,
                    center_crop: int | str | None = "square") -> ImageCollection:
    """Read a collection for adversarial training (module docstring: layouts and derived values).

    Args:
        path: a prepared dataset, a 3D Chairs tree, or an image folder.
        resolution: square training resolution (images are resized with an area / antialiased filter).
        max_images: keep at most this many images (the first ones, in a deterministic order).
        center_crop: image folders only (see :func:`anerf.data.parsers.image_folder.load_image_folder`).

    Raises:
        DatasetError: naming the folder or file at fault.
    """
    path = Path(path)
    if resolution < 4:
        raise ValueError(f"resolution must be >= 4, got {resolution}")
    from anerf.limits import check_memory

    # each image is resized in float RGBA before it is kept as bytes: one of them at least must fit
    check_memory(f"{path}: an image resized to {resolution}x{resolution} px", float(resolution) ** 2 * 4 * 4,
                 "the training resolution (anerf train --resolution, GanConfig.resolution)")
    layout = detect_layout(path)
    if layout == "prepared":
        return _load_prepared(path, resolution, max_images)
    if layout == "chairs3d":
        return _load_chairs3d(path, resolution, max_images)
    return _load_image_folder(path, resolution, max_images, center_crop)
