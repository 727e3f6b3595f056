"""Image grids: many small images tiled into one picture."""

from __future__ import annotations

import numpy as np

__all__ = ["image_grid", "depth_to_gray"]


def image_grid(images: np.ndarray, cols: int, pad: int = 2, pad_value: float = 1.0) -> np.ndarray:
    """Tile ``(N, H, W, C)`` images in ``[0, 1]`` row-major into ``(rows * (H + pad) - pad, ...)``."""
    images = np.asarray(images, dtype=np.float32)
    n, h, w, c = images.shape
    cols = max(1, min(cols, n))
    rows = -(-n // cols)
    grid = np.full((rows * (h + pad) - pad, cols * (w + pad) - pad, c), pad_value, dtype=np.float32)
    for k in range(n):
        r, q = divmod(k, cols)
        grid[r * (h + pad):r * (h + pad) + h, q * (w + pad):q * (w + pad) + w] = images[k]
    return grid


def depth_to_gray(depth: np.ndarray, background: float = 1.0) -> np.ndarray:
    """``(H, W)`` z-depth (0 = background) -> ``(H, W, 3)`` gray, near dark, far light."""
    depth = np.asarray(depth, dtype=np.float64)
    hit = depth > 0
    out = np.full(depth.shape, background)
    if hit.any():
        d = depth[hit]
        out[hit] = 0.15 + 0.7 * (d - d.min()) / max(d.max() - d.min(), 1e-12)
    return np.repeat(out[..., None], 3, -1).astype(np.float32)
