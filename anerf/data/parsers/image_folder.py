"""A folder of same-size RGB photos (CelebA style) -> one ``(N, R, R, 3)`` float tensor.

Unposed image collections (CelebA, CelebA-HQ, Cats, ...) train the adversarial models, which
only need images: no cameras. Pipeline per image, in sorted path order:

1. header pass over every file (PIL, no decoding): all images must share one size and be
   colour; a mixed-size or grayscale folder is rejected before anything is decoded;
2. decode (:func:`~anerf.data.parsers.scene.read_image`: 8- and 16-bit, ``[0, 1]``);
3. alpha: RGBA is composited over white, ``rgb * a + 1 * (1 - a)`` (straight, not
   premultiplied, alpha as PNG stores it);
4. centred square crop (``center_crop``): ``"square"`` the largest centred square, an int
   ``c`` a centred ``c x c`` square (GRAF crops CelebA's 178 x 218 to 108), ``None`` no crop
   (the images must then be square). The crop starts at ``floor((W - c) / 2)``,
   ``floor((H - c) / 2)``;
5. resize to ``resolution x resolution``: a box filter (``F.interpolate(mode="area")``, the
   exact mean of each ``f x f`` block) when the crop is an integer multiple ``f`` of the
   resolution, otherwise antialiased bilinear (``F.interpolate(mode="bilinear",
   antialias=True)``, the same triangle filter widened by the scale factor as PIL's
   ``Image.BILINEAR`` resize; plain bilinear when upsampling).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from anerf.progress import progress_bar

from anerf.data.parsers.errors import DatasetError
from anerf.data.parsers.scene import IMAGE_EXTENSIONS, read_image

__all__ = ["ImageFolder", "load_image_folder", "list_image_files"]

# PIL modes without colour: 1-bit, 8/16/32-bit gray, float gray, gray + alpha.
_GRAYSCALE_MODES = {"1", "L", "LA", "La", "I", "I;16", "I;16B", "I;16L", "I;16N", "F"}


@dataclass
class ImageFolder:
    """Images of a folder, cropped and resized.

    Attributes:
        images: ``(N, R, R, 3)`` float32 in ``[0, 1]``, RGB.
        paths: the ``N`` source files, in the order of ``images`` (sorted by relative path).
        source_size: ``(width, height)`` of the source images (all equal).
        crop_box: ``(left, top, side)`` of the square cut from every source image.
        root: the folder read.
    """

    images: torch.Tensor
    paths: list[Path]
    source_size: tuple[int, int]
    crop_box: tuple[int, int, int]
    root: Path

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def resolution(self) -> int:
        return int(self.images.shape[1])


def list_image_files(path: str | Path, recursive: bool = True) -> list[Path]:
    """Image files under ``path`` (extensions :data:`IMAGE_EXTENSIONS`, any case), sorted by relative path.

    Hidden files and folders (names starting with ``.``) are skipped.

    Raises:
        DatasetError: when ``path`` does not exist or is not a folder.
    """
    root = Path(path)
    if not root.exists():
        raise DatasetError(root, "image folder does not exist")
    if not root.is_dir():
        raise DatasetError(root, "expected a folder of images, got a file")
    candidates = root.rglob("*") if recursive else root.iterdir()
    files = []
    for p in candidates:
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file():
            files.append(p)
    return sorted(files, key=lambda p: p.relative_to(root).as_posix())


def _header(path: Path) -> tuple[tuple[int, int], str]:
    """``((width, height), PIL mode)`` of an image file, from its header."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return (int(im.size[0]), int(im.size[1])), str(im.mode)
    except Image.DecompressionBombError as exc:
        raise DatasetError(path, f"image too large to decode ({exc})") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise DatasetError(path, f"not a readable image ({type(exc).__name__}: {exc})") from exc


def _crop_box(center_crop: int | str | None, width: int, height: int, root: Path) -> tuple[int, int, int]:
    """``(left, top, side)`` of the centred square for ``center_crop``."""
    if center_crop == "square":
        side = min(width, height)
    elif center_crop is None:
        if width != height:
            raise DatasetError(root, f"images are {width}x{height}, not square; pass center_crop='square' "
                                     "or an int crop size")
        side = width
    elif isinstance(center_crop, int) and not isinstance(center_crop, bool):
        if not 1 <= center_crop <= min(width, height):
            raise ValueError(f"center_crop={center_crop} does not fit the {width}x{height} images of {root}")
        side = center_crop
    else:
        raise ValueError(f"center_crop must be 'square', None or a positive int, got {center_crop!r}")
    return (width - side) // 2, (height - side) // 2, side


def _resize_square(img: torch.Tensor, resolution: int) -> torch.Tensor:
    """``(S, S, 3) -> (R, R, 3)``: box filter for integer factors, else antialiased bilinear."""
    side = img.shape[0]
    if side == resolution:
        return img
    x = img.permute(2, 0, 1)[None]
    if side % resolution == 0:
        out = F.interpolate(x, size=(resolution, resolution), mode="area")
    else:
        out = F.interpolate(x, size=(resolution, resolution), mode="bilinear", antialias=True, align_corners=False)
    return out[0].permute(1, 2, 0)


def load_image_folder(
    path: str | Path,
    resolution: int,
    *,
    center_crop: int | str | None = "square",
    max_images: int | None = None,
    recursive: bool = True,
    progress: bool = False,
) -> ImageFolder:
    """Load every image of a folder as ``(N, resolution, resolution, 3)`` float32 in ``[0, 1]``.

    Steps and filters: module docstring (header check, white compositing, centred crop, resize).

    Args:
        path: the folder.
        resolution: output side in pixels.
        center_crop: ``"square"`` (largest centred square), an int (centred square of that side,
            e.g. ``108`` for GRAF's CelebA), or ``None`` (no crop; images must be square).
        max_images: keep only the first ``max_images`` files of the sorted list.
        recursive: also look into sub-folders.
        progress: show a progress bar while decoding.

    Returns:
        :class:`ImageFolder` with the images, their files, the source size and the crop box.

    Raises:
        DatasetError: the folder does not exist or holds no images (message names the folder and
            the extensions looked for); a file is unreadable or corrupt, or grayscale (names the
            file); the images differ in size (names two files and their sizes); ``center_crop=None``
            with non-square images.
        ValueError: a bad ``resolution``, ``max_images`` or ``center_crop`` argument.
    """
    if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution < 1:
        raise ValueError(f"resolution must be a positive int, got {resolution!r}")
    if max_images is not None and (isinstance(max_images, bool) or not isinstance(max_images, int)
                                   or max_images < 1):
        raise ValueError(f"max_images must be a positive int or None, got {max_images!r}")
    root = Path(path)
    files = list_image_files(root, recursive=recursive)
    if not files:
        where = "in it or its sub-folders" if recursive else "directly in it (recursive=False)"
        raise DatasetError(root, f"no image files {where}; looked for extensions {', '.join(IMAGE_EXTENSIONS)}")
    if max_images is not None:
        files = files[:max_images]

    # Header pass: reject mixed sizes and grayscale before decoding anything.
    first_size: tuple[int, int] | None = None
    for f in files:
        size, mode = _header(f)
        if mode in _GRAYSCALE_MODES:
            raise DatasetError(f, f"image is grayscale (PIL mode {mode!r}); the folder must hold RGB images")
        if first_size is None:
            first_size = size
        elif size != first_size:
            first = files[0].relative_to(root).as_posix()
            raise DatasetError(root, f"images differ in size: {first} is {first_size[0]}x{first_size[1]} "
                                     f"but {f.relative_to(root).as_posix()} is {size[0]}x{size[1]}; "
                                     "all images must share one size")
    assert first_size is not None
    width, height = first_size
    left, top, side = _crop_box(center_crop, width, height, root)

    images = torch.empty(len(files), resolution, resolution, 3, dtype=torch.float32)
    for i, f in enumerate(progress_bar(files, desc=f"images {root.name}", unit="img", disable=not progress)):
        img = read_image(f)
        if img.shape[:2] != (height, width):  # header and decoder disagree (EXIF-less oddities)
            raise DatasetError(f, f"decoded to {img.shape[1]}x{img.shape[0]}, header says {width}x{height}")
        channels = img.shape[-1]
        if channels == 1:
            raise DatasetError(f, "image is grayscale; the folder must hold RGB images")
        if channels == 4:
            alpha = img[..., 3:]
            img = img[..., :3] * alpha + (1.0 - alpha)
        img = img[top:top + side, left:left + side]
        images[i] = _resize_square(img, resolution).clamp_(0.0, 1.0)
    return ImageFolder(images=images, paths=files, source_size=(width, height),
                       crop_box=(left, top, side), root=root)
