"""Adversarial regularisation of supervised NeRF fitting (``anerf fit --adversarial-weight W``).

The source paper's Figure 6 setting: next to the photometric MSE on random rays, each step
renders ``B`` GRAF patches (``K x K`` rays over a random fraction of a random training view)
and a patch discriminator compares them with the real patches at exactly those rays; the
field gets ``W * softplus(-D(fake))`` added to its loss, the discriminator is trained with the
non-saturating loss and R1 on real patches. The discriminator, its optimiser and the patch
randomness are part of the fit's checkpoint, so a resumed fit continues exactly.
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor

from anerf.geometry import Cameras, patch_grid_to_pixels, sample_image_patches, sample_patch_grid

__all__ = ["PatchAdversary"]

RaysFn = Callable[[Cameras, Tensor], tuple[Tensor, Tensor, Tensor, Tensor]]


class PatchAdversary:
    """Patch discriminator + its optimiser for adversarially regularised fitting.

    Args:
        weight: weight ``W`` of the generator (field) loss.
        images: ``(N, H, W, 3)`` training targets in ``[0, 1]`` (already composited over the background).
        cameras: the ``N`` training cameras.
        rays_fn: ``(cameras (B), pixels (B, P, 2)) -> origins, directions, near, far`` flattened
            ``(B * P, ...)`` (the fit's own ray construction: box bounds or NDC).
        patch_size: ``K``.
        batch: patches per step.
        min_scale, max_scale: patch scale range (:func:`anerf.geometry.sample_patch_grid`).
        lr: discriminator learning rate (Adam, betas 0 / 0.99).
        r1_weight: ``loss_D += r1_weight * E ||grad D(real)||^2``.
    """

    def __init__(self, weight: float, images: Tensor, cameras: Cameras, rays_fn: RaysFn, *, patch_size: int = 16,
                 batch: int = 2, min_scale: float = 0.25, max_scale: float = 1.0, lr: float = 1e-4,
                 r1_weight: float = 1.0, device: torch.device | str = "cpu") -> None:
        from anerf.models.gan.discriminator import PatchDiscriminator

        if weight <= 0:
            raise ValueError(f"adversarial weight must be > 0, got {weight}")
        self.weight, self.k, self.batch = float(weight), int(patch_size), int(batch)
        self.min_scale, self.max_scale, self.r1_weight = min_scale, max_scale, r1_weight
        self.images = images.permute(0, 3, 1, 2)[:, :3].contiguous()  # (N, 3, H, W)
        self.cameras, self.rays_fn = cameras, rays_fn
        self.device = torch.device(device)
        self.D = PatchDiscriminator(self.k, base_channels=32, max_channels=256, norm="spectral").to(self.device)
        self.opt = torch.optim.Adam(self.D.parameters(), lr=lr, betas=(0.0, 0.99))

    def sample(self, generator: torch.Generator) -> dict[str, Tensor]:
        """Rays of ``batch`` random patches and the real patches ``(B, 3, K, K)`` in ``[-1, 1]`` at those rays."""
        n = len(self.cameras)
        idx = torch.randint(0, n, (self.batch,), generator=generator)
        grid = sample_patch_grid(self.batch, self.k, self.min_scale, self.max_scale, generator=generator)
        cams = self.cameras[idx]
        pixels = patch_grid_to_pixels(grid, cams.width, cams.height).reshape(self.batch, -1, 2)
        o, d, near, far = self.rays_fn(cams, pixels)
        real = (sample_image_patches(self.images[idx], grid) * 2.0 - 1.0).to(self.device)
        return {"origins": o, "directions": d, "near": near, "far": far, "real": real}

    def _fake(self, rgb: Tensor) -> Tensor:
        """``(B * K * K, 3)`` rendered colours -> ``(B, 3, K, K)`` in ``[-1, 1]``."""
        return rgb.reshape(self.batch, self.k, self.k, 3).permute(0, 3, 1, 2) * 2.0 - 1.0

    def generator_loss(self, rgb: Tensor) -> Tensor:
        """``W * softplus(-D(fake))`` for the rendered patch colours (gradients reach the field only)."""
        from anerf.models.gan.losses import g_loss_nonsaturating

        self.D.requires_grad_(False)
        loss = self.weight * g_loss_nonsaturating(self.D(self._fake(rgb)))
        self.D.requires_grad_(True)
        return loss

    def discriminator_step(self, real: Tensor, rgb: Tensor) -> dict[str, float]:
        """One D update on real patches vs the (detached) rendered ones."""
        from anerf.models.gan.losses import d_loss_nonsaturating, r1_penalty

        real = real.detach().requires_grad_(self.r1_weight > 0)
        d_real = self.D(real)
        d_fake = self.D(self._fake(rgb.detach()))
        loss = d_loss_nonsaturating(d_real, d_fake)
        r1 = r1_penalty(d_real, real) if self.r1_weight > 0 else torch.zeros((), device=real.device)
        self.opt.zero_grad(set_to_none=True)
        (loss + self.r1_weight * r1).backward()
        self.opt.step()
        return {"adv_d_loss": float(loss.detach()), "adv_r1": float(r1.detach())}

    def state_dict(self) -> dict[str, Any]:
        return {"D": self.D.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.D.load_state_dict(state["D"])
        self.opt.load_state_dict(state["opt"])
