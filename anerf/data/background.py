"""The colour behind a fitted scene: one type for the targets, the training rays and evaluation.

A :class:`Background` is resolved once from the config's ``background`` and the data (``"auto"``:
the config's ``alpha_background`` when the images have an alpha channel, else ``"none"``) and then
asked, never compared by name:

* ``white`` / ``black``: RGBA targets are composited over the colour; the renderer composites the
  same colour behind every ray;
* ``random``: a uniform colour per ray and step (GRAF / instant-NGP), so a field cannot pass a fixed
  background off as density; the targets keep premultiplied RGB + alpha and are composited per ray;
  evaluation uses white;
* ``none``: no compositing (RGB images, LLFF): rays that pass everything stay black.

The renderer itself takes colours (``(3,)`` or ``(R, 3)`` tensors, or ``None``), not this type.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from anerf.geometry.random import rand

__all__ = ["Background", "BACKGROUND_KINDS"]

BACKGROUND_KINDS = ("white", "black", "random", "none")

_FIXED = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}


@dataclass(frozen=True)
class Background:
    """A resolved background kind (one of :data:`BACKGROUND_KINDS`)."""

    kind: str

    def __post_init__(self) -> None:
        if self.kind not in BACKGROUND_KINDS:
            raise ValueError(f"background must be one of {', '.join(BACKGROUND_KINDS)}, got {self.kind!r}")

    @classmethod
    def resolve(cls, requested: str, has_alpha: bool, alpha_background: str = "white") -> Background:
        """The background of a dataset: ``requested``, or for ``"auto"`` ``alpha_background`` when
        the images have an alpha channel and ``"none"`` when they do not."""
        if requested == "auto":
            return cls(alpha_background if has_alpha else "none")
        return cls(requested)

    def __str__(self) -> str:  # what run folders record
        return self.kind

    @property
    def is_random(self) -> bool:
        return self.kind == "random"

    @property
    def composites(self) -> bool:
        """Whether the renderer composites anything behind the rays."""
        return self.kind != "none"

    def for_evaluation(self) -> Background:
        """Evaluation composites over a fixed colour: white for a random training background."""
        return Background("white") if self.is_random else self

    @property
    def color(self) -> torch.Tensor | None:
        """The RGB ``(3,)`` of a fixed background; ``None`` for ``none``. Random backgrounds have no
        single colour (use :meth:`ray_colors` or :meth:`for_evaluation`)."""
        if self.is_random:
            raise ValueError("a random background has no single colour; use for_evaluation().color")
        return None if self.kind == "none" else torch.tensor(_FIXED[self.kind])

    def ray_colors(self, num_rays: int, generator: torch.Generator | None = None,
                   device: torch.device | str = "cpu") -> torch.Tensor | None:
        """Colours behind ``num_rays`` rays: ``(num_rays, 3)`` uniform draws from ``generator`` for
        ``random``, the ``(3,)`` colour of a fixed kind (the renderer broadcasts it), ``None`` for ``none``."""
        if self.is_random:
            return rand((num_rays, 3), generator).to(device)
        color = self.color
        return None if color is None else color.to(device)

    def composite_targets(self, images: torch.Tensor) -> torch.Tensor:
        """Training targets from images ``(N, H, W, C)``: RGB images as they are; RGBA over a fixed
        colour ``(N, H, W, 3)``; for ``random``, premultiplied RGB + alpha ``(N, H, W, 4)`` (composited
        per ray by :meth:`composite_per_ray`); ``none`` keeps premultiplied RGB + alpha too."""
        if images.shape[-1] == 3:
            return images
        rgb, a = images[..., :3], images[..., 3:]
        if self.kind == "white":
            return rgb * a + (1 - a)
        if self.kind == "black":
            return rgb * a
        return torch.cat([rgb * a, a], -1)

    @staticmethod
    def composite_per_ray(targets: torch.Tensor, colors: torch.Tensor) -> torch.Tensor:
        """Premultiplied RGB + alpha targets ``(R, 4)`` over per-ray colours ``(R, 3)`` -> ``(R, 3)``;
        targets that are already RGB ``(R, 3)`` come back as they are."""
        if targets.shape[-1] != 4:
            return targets
        return targets[:, :3] + (1 - targets[:, 3:]) * colors
