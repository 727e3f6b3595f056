"""Differentiable augmentation of the discriminator's inputs (DiffAugment, Zhao et al. 2020).

D sees real and generated images through the same random transformations, each drawn per sample, and
G's gradient flows back through them; D then cannot memorise the few real images of a small collection
(1,280 views of 128 chairs), while what it asks of G stays the data's distribution: a transformation
applied to both sides does not shift the target. Only transformations that keep a 3D-aware generator's
geometry meaningful are offered -- integer translations (the object moves in the frame, as a slightly
different principal point would move it) and cutout (a square of the image hidden) -- not colour jitter
of an RGB + silhouette input.
"""

from __future__ import annotations

import torch
from torch import Tensor

from anerf.config.checks import DISC_AUGMENTATIONS as AUGMENTATIONS
from anerf.config.checks import parse_augment_policy

__all__ = ["AUGMENTATIONS", "parse_augment_policy", "translate_images", "cutout_images", "augment_images"]

def translate_images(images: Tensor, shifts: Tensor) -> Tensor:
    """Each image moved by whole pixels, the edge pixels repeated into the uncovered border (the background
    of an object render), differentiable in ``images``.

    Args:
        images: ``(B, C, H, W)``.
        shifts: ``(B, 2)`` integer ``(dx, dy)`` in pixels (+x right, +y down).

    Returns:
        ``(B, C, H, W)``: ``out[b, :, y, x] = images[b, :, clamp(y - dy), clamp(x - dx)]``.
    """
    b, _, h, w = images.shape
    ys = torch.arange(h, device=images.device)[None, :] - shifts[:, 1:2].to(images.device)  # (B, H)
    xs = torch.arange(w, device=images.device)[None, :] - shifts[:, 0:1].to(images.device)  # (B, W)
    ys, xs = ys.clamp(0, h - 1), xs.clamp(0, w - 1)
    rows = torch.gather(images, 2, ys[:, None, :, None].expand(b, images.shape[1], h, w))
    return torch.gather(rows, 3, xs[:, None, None, :].expand(b, images.shape[1], h, w))


def cutout_images(images: Tensor, centres: Tensor, size: int) -> Tensor:
    """Each image with a ``size x size`` square around ``centres`` set to 0 (D's neutral value: grey colour,
    half opacity in [-1, 1]); the square is clipped at the borders.

    Args:
        images: ``(B, C, H, W)``.
        centres: ``(B, 2)`` integer ``(x, y)`` pixel centres.
        size: side of the square in pixels.
    """
    _, _, h, w = images.shape
    ys = torch.arange(h, device=images.device)[None, :]
    xs = torch.arange(w, device=images.device)[None, :]
    cx, cy = centres[:, 0:1].to(images.device), centres[:, 1:2].to(images.device)
    lo = size // 2
    inside_y = (ys >= cy - lo) & (ys < cy - lo + size)  # (B, H)
    inside_x = (xs >= cx - lo) & (xs < cx - lo + size)  # (B, W)
    hidden = inside_y[:, None, :, None] & inside_x[:, None, None, :]
    return images * (~hidden).to(images.dtype)


def augment_images(images: Tensor, policy: tuple[str, ...], generator: torch.Generator | None = None,
                   translation: float = 0.125, cutout: float = 0.5) -> Tensor:
    """DiffAugment's translation (shifts up to ``translation`` of the side) and cutout (a square of
    ``cutout`` of the side), in ``policy`` order, drawn per image from ``generator`` (CPU).

    Args:
        images: ``(B, C, H, W)`` D inputs (real or generated, any channels).
        policy: names from :data:`AUGMENTATIONS` (:func:`parse_augment_policy`).

    Returns:
        ``(B, C, H, W)``, differentiable in ``images``.
    """
    b, _, h, w = images.shape
    for name in policy:
        if name == "translation":
            mx, my = int(round(w * translation)), int(round(h * translation))
            shifts = torch.stack([torch.randint(-mx, mx + 1, (b,), generator=generator),
                                  torch.randint(-my, my + 1, (b,), generator=generator)], 1)
            images = translate_images(images, shifts)
        elif name == "cutout":
            size = max(1, int(round(min(h, w) * cutout)))
            centres = torch.stack([torch.randint(0, w, (b,), generator=generator),
                                   torch.randint(0, h, (b,), generator=generator)], 1)
            images = cutout_images(images, centres, size)
        else:
            raise ValueError(f"unknown augmentation {name!r} (choose from {', '.join(AUGMENTATIONS)})")
    return images
