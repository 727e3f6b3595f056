"""What the feature encodings over a box share: the box, coordinates in it, coarse-to-fine progress over levels.

:class:`~anerf.models.fields.grid_field.GridEncoding` (hash grids) and :class:`~anerf.models.fields.encodings.vector_matrix.VMEncoding`
(vector-matrix factors) both map a world point to box coordinates ``u = (x - aabb_min) / (aabb_max - aabb_min)``
clamped to ``[0, 1]^3``, and switch their levels (scales) on coarse to fine: at progress ``p`` the first
``start + p (L - start)`` levels are on, the next one ramping in linearly. ``p`` is a buffer, so a checkpoint keeps
it and a restored field renders as it was trained. Both look up on the CPU with numba kernels where those apply
(``backend = "auto"``; ``"torch"``: the PyTorch path everywhere), and give a lookup without gradients back with them
(:meth:`BoxEncoding.lookup_detached`, then the subclass's ``attach``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor, nn

__all__ = ["BoxEncoding"]


class BoxEncoding(nn.Module):
    """Base of an encoding over a box of ``num_levels`` levels.

    Args:
        aabb_min, aabb_max: ``(3,)`` box corners (world units); buffers ``aabb_min``, ``aabb_max``.
        num_levels: ``L``.
        start_levels: levels on at progress 0 (default: all, i.e. no annealing).
    """

    def __init__(self, aabb_min: Sequence[float] | Tensor, aabb_max: Sequence[float] | Tensor, num_levels: int,
                 start_levels: int | None = None) -> None:
        super().__init__()
        lo = torch.as_tensor(aabb_min, dtype=torch.float32).reshape(3).clone()
        hi = torch.as_tensor(aabb_max, dtype=torch.float32).reshape(3).clone()
        if not bool((hi > lo).all()):
            raise ValueError(f"aabb_max {hi.tolist()} must exceed aabb_min {lo.tolist()} on every axis")
        self.num_levels = int(num_levels)
        start = self.num_levels if start_levels is None else int(start_levels)
        if not 1 <= start <= self.num_levels:
            raise ValueError(f"start_levels must be in [1, {self.num_levels}], got {start_levels}")
        self.start_levels = start
        self.register_buffer("aabb_min", lo)
        self.register_buffer("aabb_max", hi)
        self.register_buffer("progress", torch.ones((), dtype=torch.float32))
        self._progress = 1.0  # python copy of the buffer (no device sync per forward)
        self.register_load_state_dict_post_hook(lambda module, _keys: module._sync_progress())
        self.backend: Literal["auto", "torch"] = "auto"  # auto: the numba kernels where they apply

    def _sync_progress(self) -> None:
        self._progress = float(self.progress)

    def set_progress(self, progress: float) -> None:
        """Coarse-to-fine progress in ``[0, 1]`` (clamped); 1.0: every level on."""
        progress = float(progress)
        if math.isnan(progress):
            raise ValueError("progress is NaN")
        self._progress = min(max(progress, 0.0), 1.0)
        self.progress.fill_(self._progress)

    def level_weights(self) -> list[float]:
        """Weight of each level at the current progress: 1 for the first ``start_levels``, then a
        linear ramp, ``clamp(start + p (L - start) - l, 0, 1)`` for level ``l >= start``."""
        active = self.start_levels + self._progress * (self.num_levels - self.start_levels)
        return [1.0 if lvl < self.start_levels else min(max(active - lvl, 0.0), 1.0)
                for lvl in range(self.num_levels)]

    def normalize(self, x: Tensor) -> Tensor:
        """World points ``(N, 3)`` -> box coordinates ``u (N, 3)`` in ``[0, 1]`` (clamped)."""
        lo = self.aabb_min.to(x.dtype)
        hi = self.aabb_max.to(x.dtype)
        return ((x - lo) / (hi - lo)).clamp(0.0, 1.0)

    # ------------------------------------------------------------------ kernels
    def _kernels_apply(self) -> bool:
        """Whether this encoding's numba kernels can run on its tables (subclasses: the module loads, layouts)."""
        return False

    def _use_kernels(self, x: Tensor) -> bool:
        # the numba kernels give gradients to the tables only, on float32 CPU tensors
        return (self.backend == "auto" and x.device.type == "cpu" and x.shape[:-1].numel() > 0
                and not (x.requires_grad and torch.is_grad_enabled())
                and all(t.dtype == torch.float32 and t.device.type == "cpu" for t in self.tables)
                and self._kernels_apply())

    def lookup_detached(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The encoding of world points ``x (N, 3)`` without gradients and their box coordinates ``u (N, 3)``:
        ``(u, features (N, out_dim))``, for ``attach`` to give (a subset of) back with gradients."""
        with torch.no_grad():
            return self.normalize(x.reshape(-1, 3).float()), self.forward(x.reshape(-1, 3))
