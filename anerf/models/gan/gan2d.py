"""2D GAN baseline: the ResNet generator and discriminator of Mescheder, Geiger, Nowozin 2018.

"Which training methods for GANs do actually converge?" (ICML 2018), the GAN_stability
architecture, unconditional. Trained with the non-saturating loss and the R1 penalty
(:mod:`anerf.models.gan.losses`), it is the image-space baseline the 3D-aware generator is
compared against (GRAF's 2D GAN baseline).

Residual block ``ResBlock(c_in, c_out)``, hidden width ``min(c_in, c_out)``::

    y = shortcut(x) + 0.1 * conv3x3(lrelu(conv3x3(lrelu(x))))
    shortcut = identity when c_in == c_out, else a bias-free 1x1 conv

``lrelu`` is LeakyReLU(0.2). The ``0.1`` scaling keeps each block close to the identity at
initialisation, so deep stacks train without normalisation layers. Sizes, with ``nf =
base_channels``, ``nf_max = max_channels``, ``s0 = 4`` and ``L = log2(resolution / 4)``:

Generator ``z (B, latent_dim) -> (B, 3, R, R)`` in ``[-1, 1]``::

    Linear(latent_dim, c_0 * 4 * 4) -> (B, c_0, 4, 4),      c_i = min(nf * 2^(L - i), nf_max)
    for i in 0..L-1: ResBlock(c_i, c_(i+1)), nearest upsampling x2
    ResBlock(nf, nf) -> lrelu -> conv3x3(nf, 3) -> tanh

Discriminator ``x (B, 3, R, R) -> (B,)`` logits::

    conv3x3(3, nf) -> ResBlock(nf, nf)
    for i in 0..L-1: AvgPool2d(3, stride 2, padding 1), ResBlock(d_i, d_(i+1)),   d_i = min(nf * 2^i, nf_max)
    lrelu -> flatten (d_L * 4 * 4) -> Linear(., 1)

Channel counts with the defaults (``nf = 64``, ``nf_max = 512``)::

    64 px: G 512@4 -> 512@8 -> 256@16 -> 128@32 -> 64@64 (-> 64 -> 3);  D 64@64 -> 128@32 -> 256@16 -> 512@8 -> 512@4
    32 px: G 512@4 -> 256@8 -> 128@16 -> 64@32 (-> 64 -> 3);            D 64@32 -> 128@16 -> 256@8 -> 512@4

Parameter counts with the defaults (``latent_dim = 256``)::

    32 px: ResNetGenerator 4,676,291   ResNetDiscriminator 2,579,649
    64 px: ResNetGenerator 9,395,907   ResNetDiscriminator 7,299,265

Differences from GAN_stability: unconditional only (no class embedding; with one class its
normalised embedding only adds a constant bias to the first linear layer) and a discriminator
width cap of 512 by default (their code's default is 1024, their CelebA-HQ config uses 512).
PyTorch's default initialisation, as theirs.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.geometry import sample_image_patches
from anerf.geometry.random import randn
from anerf.models.gan.discriminator import check_positive_int, check_power_of_two

__all__ = ["ResNetGenerator", "ResNetDiscriminator", "ResBlock", "Gan2dGenerator"]

_SLOPE = 0.2
_RESIDUAL_SCALE = 0.1


class ResBlock(nn.Module):
    """Pre-activation residual block with a 0.1-scaled residual branch (module docstring).

    Args:
        in_channels, out_channels: widths; a learned bias-free 1x1 shortcut when they differ.
        hidden_channels: width between the two 3x3 convs (``min(in, out)`` by default).
    """

    def __init__(self, in_channels: int, out_channels: int, hidden_channels: int | None = None) -> None:
        super().__init__()
        hidden = min(in_channels, out_channels) if hidden_channels is None else hidden_channels
        self.conv_0 = nn.Conv2d(in_channels, hidden, 3, padding=1)
        self.conv_1 = nn.Conv2d(hidden, out_channels, 3, padding=1)
        self.shortcut = (nn.Conv2d(in_channels, out_channels, 1, bias=False)
                         if in_channels != out_channels else nn.Identity())

    def forward(self, x: Tensor) -> Tensor:
        """``(B, in, H, W) -> (B, out, H, W)``."""
        dx = self.conv_1(F.leaky_relu(self.conv_0(F.leaky_relu(x, _SLOPE)), _SLOPE))
        return self.shortcut(x) + _RESIDUAL_SCALE * dx


def _num_levels(resolution: int) -> int:
    return int(math.log2(check_power_of_two("resolution", resolution, 8) // 4))


class ResNetGenerator(nn.Module):
    """GAN_stability ResNet generator ``z -> image`` (module docstring: layout and sizes).

    Args:
        latent_dim: size of ``z``.
        resolution: output side ``R``, a power of two ``>= 8``.
        base_channels: width at full resolution (``nf``).
        max_channels: cap on the width (``nf_max``).

    Raises:
        ValueError: naming the argument for a bad resolution or width.
    """

    def __init__(self, latent_dim: int = 256, resolution: int = 64, base_channels: int = 64,
                 max_channels: int = 512) -> None:
        super().__init__()
        self.latent_dim = check_positive_int("latent_dim", latent_dim)
        nf = check_positive_int("base_channels", base_channels)
        nf_max = check_positive_int("max_channels", max_channels)
        levels = _num_levels(resolution)
        self.resolution = int(resolution)
        widths = [min(nf * 2 ** (levels - i), nf_max) for i in range(levels + 1)]
        self.channels = widths
        self.fc = nn.Linear(self.latent_dim, widths[0] * 4 * 4)
        blocks: list[nn.Module] = []
        for i in range(levels):
            blocks += [ResBlock(widths[i], widths[i + 1]), nn.Upsample(scale_factor=2, mode="nearest")]
        blocks.append(ResBlock(widths[-1], nf))
        self.blocks = nn.Sequential(*blocks)
        self.to_rgb = nn.Conv2d(nf, 3, 3, padding=1)

    def forward(self, z: Tensor) -> Tensor:
        """Images of the latents ``z``.

        Args:
            z: ``(B, latent_dim)`` latent codes (a standard normal prior, as GAN_stability).

        Returns:
            ``(B, 3, R, R)`` images in ``[-1, 1]`` (tanh).
        """
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"ResNetGenerator expects z of shape (B, {self.latent_dim}), got {tuple(z.shape)}")
        x = self.fc(z).reshape(z.shape[0], self.channels[0], 4, 4)
        x = self.blocks(x)
        return self.to_rgb(F.leaky_relu(x, _SLOPE)).tanh()


class ResNetDiscriminator(nn.Module):
    """GAN_stability ResNet discriminator ``image -> logit`` (module docstring: layout and sizes).

    Args:
        resolution: input side ``R``, a power of two ``>= 8``.
        base_channels: width at full resolution (``nf``).
        max_channels: cap on the width (``nf_max``).

    Raises:
        ValueError: naming the argument for a bad resolution or width.
    """

    def __init__(self, resolution: int = 64, base_channels: int = 64, max_channels: int = 512) -> None:
        super().__init__()
        nf = check_positive_int("base_channels", base_channels)
        nf_max = check_positive_int("max_channels", max_channels)
        levels = _num_levels(resolution)
        self.resolution = int(resolution)
        widths = [min(nf * 2 ** i, nf_max) for i in range(levels + 1)]
        self.channels = widths
        self.from_rgb = nn.Conv2d(3, nf, 3, padding=1)
        blocks: list[nn.Module] = [ResBlock(nf, widths[0])]
        for i in range(levels):
            # 3x3 average with zero padding counted (count_include_pad): GAN_stability's pooling.
            blocks += [nn.AvgPool2d(3, stride=2, padding=1), ResBlock(widths[i], widths[i + 1])]
        self.blocks = nn.Sequential(*blocks)
        self.fc = nn.Linear(widths[-1] * 4 * 4, 1)

    def forward(self, x: Tensor) -> Tensor:
        """Logits of the images ``x``.

        Args:
            x: ``(B, 3, R, R)`` images in ``[-1, 1]``.

        Returns:
            ``(B,)`` raw logits.
        """
        if x.ndim != 4 or x.shape[1:] != (3, self.resolution, self.resolution):
            raise ValueError(f"ResNetDiscriminator expects x of shape (B, 3, {self.resolution}, "
                             f"{self.resolution}), got {tuple(x.shape)}")
        h = self.blocks(self.from_rgb(x))
        return self.fc(F.leaky_relu(h.flatten(1), _SLOPE)).reshape(x.shape[0])


class Gan2dGenerator(nn.Module):
    """The 2D baseline behind the generator interface: poses are ignored, patches are resampled.

    Args:
        shape_dim, appearance_dim: the latent split (concatenated: a 2D GAN has one code).
        resolution: output image side.
        base_channels: ``nf`` of :class:`ResNetGenerator`.
    """

    def __init__(self, shape_dim: int, appearance_dim: int, resolution: int, base_channels: int = 64) -> None:
        super().__init__()
        self.net = ResNetGenerator(latent_dim=shape_dim + appearance_dim, resolution=resolution,
                                   base_channels=base_channels)
        self.shape_dim, self.appearance_dim = shape_dim, appearance_dim
        self.register_buffer("anchor", torch.zeros(()))  # device of the module
        self._res = resolution

    @property
    def resolution(self) -> tuple[int, int]:
        return self._res, self._res

    def sample_latents(self, n: int, generator: torch.Generator | None = None):
        z = randn((n, self.shape_dim + self.appearance_dim), generator, self.anchor.device)
        return z[:, :self.shape_dim], z[:, self.shape_dim:]

    def sample_poses(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        return torch.eye(4, device=self.anchor.device).expand(n, 4, 4)

    def render(self, z_shape, z_app, c2w, grid=None, *, raw_noise_std=0.0, generator=None, training=True, chunk=None):
        """``rgb (B, 3, h, w)`` in ``[0, 1]``; no depth, no opacity (``None``): a 2D image has neither."""
        img = self.net(torch.cat([z_shape, z_app], -1))
        if grid is not None:
            img = sample_image_patches(img, grid)
        return {"rgb": (img + 1.0) * 0.5, "depth": None, "opacity": None,
                "samples_evaluated": torch.zeros((), dtype=torch.float64)}

    def forward(self, z_shape, z_app, c2w, grid=None, raw_noise_std=0.0, generator=None):
        return self.render(z_shape, z_app, c2w, grid)["rgb"] * 2.0 - 1.0
