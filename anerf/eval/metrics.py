"""Image metrics: PSNR and SSIM (Gaussian window, as in Wang et al. 2004 and scikit-image).

Images are ``(B, C, H, W)`` or ``(B, H, W, C)``-agnostic through the ``channels_last`` flag,
values in ``[0, data_range]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["mse", "psnr", "psnr_from_mse", "ssim"]


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error per image: ``(B, ...)`` -> ``(B,)``."""
    return ((pred.float() - target.float()) ** 2).flatten(1).mean(1)


def psnr_from_mse(value: torch.Tensor | float, data_range: float = 1.0) -> torch.Tensor:
    """``10 log10(range^2 / mse)``; ``inf`` for a perfect match."""
    value = torch.as_tensor(value, dtype=torch.float64)
    return 10.0 * torch.log10(data_range**2 / value)


def psnr(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Peak signal-to-noise ratio per image, ``(B,)`` float64 (dB)."""
    return psnr_from_mse(mse(pred, target).double(), data_range)


def _gaussian_window(size: int, sigma: float, dtype, device) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2.0
    g = torch.exp(-(x**2) / (2.0 * sigma**2))
    return g / g.sum()


def ssim(
    pred: torch.Tensor,
    target: torch.Tensor,
    data_range: float = 1.0,
    channels_last: bool = True,
    window: int = 11,
    sigma: float = 1.5,
) -> torch.Tensor:
    """Structural similarity per image, ``(B,)``.

    Gaussian-weighted local statistics (window 11, sigma 1.5, population covariance),
    ``K1 = 0.01``, ``K2 = 0.03``, averaged over the valid (unpadded) region and channels --
    the same definition as ``skimage.metrics.structural_similarity(..., gaussian_weights=True,
    sigma=1.5, use_sample_covariance=False)``, against which it is tested.

    Args:
        pred, target: ``(B, H, W, C)`` (``channels_last``) or ``(B, C, H, W)``.
    """
    if channels_last:
        pred, target = pred.permute(0, 3, 1, 2), target.permute(0, 3, 1, 2)
    x, y = pred.double(), target.double()
    c = x.shape[1]
    if min(x.shape[-2:]) < window:
        raise ValueError(f"images of {tuple(x.shape[-2:])} px are smaller than the SSIM window {window}")
    g = _gaussian_window(window, sigma, x.dtype, x.device)
    kx = g.view(1, 1, 1, -1).expand(c, 1, 1, window)
    ky = g.view(1, 1, -1, 1).expand(c, 1, window, 1)

    def blur(t: torch.Tensor) -> torch.Tensor:  # separable, 'valid' region only
        return F.conv2d(F.conv2d(t, kx, groups=c), ky, groups=c)

    mu_x, mu_y = blur(x), blur(y)
    sxx = blur(x * x) - mu_x**2
    syy = blur(y * y) - mu_y**2
    sxy = blur(x * y) - mu_x * mu_y
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    return s.flatten(1).mean(1)
