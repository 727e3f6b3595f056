"""What every parser returns: cameras plus the image files they belong to.

A :class:`ParsedScene` keeps frames whose image file is missing (``image_paths[i] is None``) so
the poses of a partially downloaded dataset stay usable; :meth:`ParsedScene.available` gives
the sub-scene of frames that have an image.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.data.parsers.errors import DatasetError

__all__ = ["ParsedScene", "read_image", "read_image_size", "IMAGE_EXTENSIONS"]

#: Extensions the parsers treat as images (lower case).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def read_image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file from its header (no full decode).

    Raises:
        DatasetError: naming the file when it is absent or not a readable image.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "image file does not exist")
    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as exc:  # PIL's guard against absurd sizes: a named refusal
        raise DatasetError(path, f"image too large to decode ({exc})") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise DatasetError(path, f"not a readable image ({type(exc).__name__}: {exc})") from exc


def _refuse_bomb(path: Path) -> None:
    """Raise a named error for an image whose header declares more pixels than PIL's decompression-bomb
    limit (``Image.MAX_IMAGE_PIXELS``, twice over), before anything decodes it; other problems are left
    to the decoder."""
    from PIL import Image

    try:
        with Image.open(path):
            pass
    except Image.DecompressionBombError as exc:
        raise DatasetError(path, f"image too large to decode ({exc})") from None
    except Exception:  # noqa: BLE001 -- not PIL's format, or broken: the decoder names it
        pass


def read_image(path: str | Path, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Decode an image file to a ``(H, W, C)`` float tensor in ``[0, 1]`` (C = 1, 3 or 4, RGB(A) order).

    8- and 16-bit integer images are divided by their maximum code value (16-bit PNGs keep
    their precision); float images are returned as stored.

    Raises:
        DatasetError: naming the file when it is absent, not an image, or has an odd layout.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "image file does not exist")
    _refuse_bomb(path)
    # OpenCV keeps 16-bit depth and alpha (IMREAD_UNCHANGED) and fails cleanly (None) on corrupt
    # data; imdecode of the raw bytes also copes with non-ASCII paths.
    try:
        arr = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except (OSError, cv2.error) as exc:
        raise DatasetError(path, f"not a readable image ({type(exc).__name__}: {exc})") from exc
    if arr is None:
        raise DatasetError(path, "not a readable image (unknown format or corrupt data)")
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[-1] not in (1, 3, 4):
        raise DatasetError(path, f"expected an (H, W, C) image with 1, 3 or 4 channels, got array shape {arr.shape}")
    if arr.shape[-1] == 3:
        arr = arr[..., ::-1]  # BGR -> RGB
    elif arr.shape[-1] == 4:
        arr = arr[..., [2, 1, 0, 3]]  # BGRA -> RGBA
    if np.issubdtype(arr.dtype, np.integer):
        arr = arr.astype(np.float32) / float(np.iinfo(arr.dtype).max)
    return torch.from_numpy(np.ascontiguousarray(arr)).to(dtype)


def _resize_image(img: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Resize ``(H, W, C)`` to ``(height, width, C)``: box filter for integer factors, else antialiased bilinear."""
    h, w = img.shape[:2]
    x = img.permute(2, 0, 1)[None]
    if h % height == 0 and w % width == 0:
        out = F.interpolate(x, size=(height, width), mode="area")
    else:
        out = F.interpolate(x, size=(height, width), mode="bilinear", antialias=True, align_corners=False)
    return out[0].permute(1, 2, 0)


@dataclass
class ParsedScene:
    """Cameras of a dataset split, aligned with their image files.

    Attributes:
        cameras: ``B`` cameras, OpenCV axes, camera-to-world ``(B, 4, 4)``, one image size.
        image_paths: ``B`` image files; ``None`` where the frame's image is missing on disk.
        names: ``B`` frame names (the dataset's own file ids, e.g. ``"./train/r_0"``).
        source: the file (or folder) parsed.
        missing_images: expected paths of images that were not found (also of dropped frames).
        near, far: ``(B,)`` per-camera depth bounds (in scene units after ``scene_scale``), or ``None``.
        scene_scale: factor applied to the dataset's world units (e.g. LLFF's ``bd_factor`` rescale);
            ``1.0`` when untouched.
        metadata: scene-level facts (format, original image size, split indices, ...). Entries whose key
            starts with ``"i_"`` are index lists into the frames and are remapped by :meth:`subset`.
        view_data: per-frame values (lists or tensors of length ``B``), sliced by :meth:`subset`.
    """

    cameras: Cameras
    image_paths: list[Path | None]
    names: list[str]
    source: Path
    missing_images: list[Path] = field(default_factory=list)
    near: torch.Tensor | None = None
    far: torch.Tensor | None = None
    scene_scale: float = 1.0
    metadata: dict[str, Any] = field(default_factory=dict)
    view_data: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.cameras)
        self.source = Path(self.source)
        for name, value in (("image_paths", self.image_paths), ("names", self.names),
                            ("near", self.near), ("far", self.far), *self.view_data.items()):
            if value is not None and len(value) != n:
                raise ValueError(f"ParsedScene.{name} has {len(value)} entries for {n} cameras")

    # ---------------------------------------------------------------- size and selection
    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def width(self) -> int:
        return self.cameras.width

    @property
    def height(self) -> int:
        return self.cameras.height

    def has_image(self, index: int) -> bool:
        return self.image_paths[index] is not None

    def subset(self, indices: Sequence[int] | torch.Tensor) -> "ParsedScene":
        """The scene restricted to the frames ``indices`` (in that order).

        ``metadata["i_*"]`` index lists are renumbered; indices of dropped frames disappear.
        """
        idx = torch.as_tensor(indices).reshape(-1)
        idx = idx.nonzero().flatten() if idx.dtype == torch.bool else idx.to(torch.long)
        idx = torch.where(idx < 0, idx + len(self), idx)  # so that i_* remapping sees positive indices
        order = idx.tolist()
        new_pos = {old: new for new, old in enumerate(order)}

        def take(value):
            if value is None:
                return None
            if isinstance(value, torch.Tensor):
                return value[idx]
            if isinstance(value, np.ndarray):
                return value[np.asarray(order, dtype=np.int64)]
            return [value[i] for i in order]

        metadata = dict(self.metadata)
        for key, value in self.metadata.items():
            if key.startswith("i_") and isinstance(value, (list, tuple, np.ndarray, torch.Tensor)):
                metadata[key] = [new_pos[int(j)] for j in value if int(j) in new_pos]
        return replace(
            self,
            cameras=Cameras(self.cameras.intrinsics[idx], self.cameras.c2w[idx]),
            image_paths=take(self.image_paths), names=take(self.names),
            near=take(self.near), far=take(self.far), metadata=metadata,
            view_data={k: take(v) for k, v in self.view_data.items()},
            missing_images=list(self.missing_images),
        )

    def available(self) -> "ParsedScene":
        """The sub-scene of frames whose image file exists (``missing_images`` is kept as a report)."""
        return self.subset([i for i, p in enumerate(self.image_paths) if p is not None])

    def split(self, name: str) -> "ParsedScene":
        """The sub-scene ``metadata["i_" + name]`` (e.g. LLFF's ``"train"`` / ``"test"`` hold-out)."""
        key = f"i_{name}"
        if key not in self.metadata:
            raise KeyError(f"scene has no split {name!r} (metadata keys: {sorted(self.metadata)})")
        return self.subset(self.metadata[key])

    # ---------------------------------------------------------------- images
    def load_image(
        self,
        index: int,
        background: float | Sequence[float] | torch.Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Image ``index`` as a ``(H, W, C)`` float tensor in ``[0, 1]`` at the camera's size (C = 3 or 4:
        greyscale files come back as RGB).

        Files stored at another resolution with the same aspect ratio (a ``downscale`` request)
        are resized: box filter for integer factors, antialiased bilinear otherwise.

        Args:
            index: frame index.
            background: when given and the image has alpha, composite ``rgb * a + bg * (1 - a)``
                and return 3 channels (NeRF-Synthetic is trained on a white background, ``1.0``).
            dtype: floating dtype of the result.

        Raises:
            DatasetError: naming the file when it is missing, unreadable or of an incompatible size.
        """
        path = self.image_paths[index]
        if path is None:
            raise DatasetError(self.source, f"frame {index} ({self.names[index]!r}) has no image file on disk",
                               field=f"frames[{index}]")
        img = read_image(path, dtype=dtype)
        h, w = img.shape[:2]
        if (w, h) != (self.width, self.height):
            # Same aspect ratio up to rounding of the smaller side -> a plain resize.
            if abs(h * self.width / w - self.height) > 1.0 and abs(w * self.height / h - self.width) > 1.0:
                raise DatasetError(path, f"image is {w}x{h} but its camera is {self.width}x{self.height} "
                                         "(different aspect ratio)")
            img = _resize_image(img, self.width, self.height)
        if img.shape[-1] == 1:  # greyscale: the same value in R, G and B
            img = img.expand(-1, -1, 3).contiguous()
        if background is not None and img.shape[-1] == 4:
            bg = torch.as_tensor(background, dtype=img.dtype).reshape(-1)
            alpha = img[..., 3:]
            img = img[..., :3] * alpha + bg * (1.0 - alpha)
        return img

    def load_images(
        self,
        indices: Sequence[int] | None = None,
        background: float | Sequence[float] | torch.Tensor | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Images ``indices`` (all by default) stacked as ``(B, H, W, C)``.

        Raises:
            DatasetError: when any requested frame has no image (call :meth:`available` first),
                or the images have different channel counts.
        """
        indices = list(range(len(self))) if indices is None else list(indices)
        absent = [i for i in indices if self.image_paths[i] is None]
        if absent:
            raise DatasetError(self.source, f"{len(absent)} of the requested frames have no image file "
                                            f"(first: {self.names[absent[0]]!r}); use .available()")
        images = [self.load_image(i, background=background, dtype=dtype) for i in indices]
        channels = {im.shape[-1] for im in images}
        if len(channels) > 1:
            raise DatasetError(self.source, f"images have different channel counts {sorted(channels)}; "
                                            "pass background= to drop alpha")
        if not images:
            return torch.empty(0, self.height, self.width, 3, dtype=dtype)
        return torch.stack(images)

    def __repr__(self) -> str:
        n_img = sum(p is not None for p in self.image_paths)
        return (f"ParsedScene({self.metadata.get('format', '?')} {str(self.source)!r}: {len(self)} cameras "
                f"{self.width}x{self.height}, {n_img} with images, {len(self.missing_images)} missing)")


def make_intrinsics(fx, fy, cx, cy, width: int, height: int, dtype: torch.dtype) -> Intrinsics:
    """Intrinsics from per-frame float64 lists/arrays, cast to ``dtype``."""
    as_t = lambda v: torch.as_tensor(np.asarray(v, dtype=np.float64)).reshape(-1).to(dtype)  # noqa: E731
    return Intrinsics(as_t(fx), as_t(fy), as_t(cx), as_t(cy), width, height)
