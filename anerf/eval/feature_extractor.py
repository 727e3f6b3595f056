"""The common base of the feature spaces of :mod:`anerf.eval.features` and :mod:`anerf.eval.chair_features`.

Every extractor is an ``nn.Module`` with a ``name``, a feature dimension ``dim`` and
``extractor(images, batch_size=None) -> (B, dim)`` float32, where ``images`` are
``(B, 3, H, W)`` in ``[0, 1]`` of any size (``uint8`` is divided by 255). Images are moved to the
module's device in batches of ``batch_size`` and run without gradients; the features come
back on the module's device.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["FeatureExtractor"]


class FeatureExtractor(nn.Module):
    """Base class: input checks, batching, device handling, ``no_grad``.

    Subclasses set ``name`` and ``dim`` and implement :meth:`features` on a ``(b, 3, H, W)``
    float32 batch in ``[0, 1]`` already on the module's device.
    """

    name: str = ""
    dim: int = 0
    default_batch_size: int = 64

    def __init__(self) -> None:
        super().__init__()
        # an empty non-persistent buffer follows .to(device) even for parameter-free extractors
        self.register_buffer("_anchor", torch.empty(0), persistent=False)

    @property
    def device(self) -> torch.device:
        return self._anchor.device

    def features(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, images: torch.Tensor, batch_size: int | None = None) -> torch.Tensor:
        """``(B, 3, H, W)`` images in ``[0, 1]`` -> ``(B, dim)`` float32 features on the module's device."""
        if not isinstance(images, torch.Tensor):
            raise ValueError(f"images must be a tensor (B, 3, H, W), got {type(images).__name__}")
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W) RGB, got shape {tuple(images.shape)}")
        if images.shape[-1] < 1 or images.shape[-2] < 1:
            raise ValueError(f"images must be at least 1 x 1 pixels, got {tuple(images.shape)}")
        bs = int(batch_size or self.default_batch_size)
        if bs < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        device = self.device
        out = []
        with torch.no_grad():
            for start in range(0, images.shape[0], bs):
                x = images[start:start + bs].to(device)
                x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
                out.append(self.features(x).float())
        if not out:
            return torch.empty(0, self.dim, device=device)
        return torch.cat(out)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, dim={self.dim}"
