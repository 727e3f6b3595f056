"""GRAF's DCGAN-style patch discriminator: ``(B, 3, K, K)`` images or patches in ``[-1, 1]`` -> ``(B,)`` logits.

Architecture (Radford et al. 2016 as used by GRAF, Schwarz et al. 2020), for a power-of-two
patch size ``K >= 4`` and ``L = log2(K / 4)``::

    x (B, C_in, K, K)
      -> L x [Conv2d(4x4, stride 2, padding 1) (+ norm) + LeakyReLU(0.2)]     K -> K/2 -> ... -> 4
         channels base, 2 base, 4 base, ... (each capped at max_channels)
      -> Conv2d(4x4, stride 1, no padding) to 1 channel                         4x4 -> 1x1
      -> logits (B,)   (raw, no sigmoid: the losses in :mod:`anerf.models.gan.losses` take logits)

With the defaults, ``K = 64`` gives ``3 -> 64 -> 128 -> 256 -> 512 -> 1``, GRAF's 64-pixel
discriminator (GRAF hard-codes other starting widths for 32 and 128 pixels; here the widths
always start at ``base_channels``). Parameters with the defaults and spectral norm: 16 px
136,385; 32 px 662,977; 64 px 2,764,737; 128 px 6,959,553 (instance norm drops the biases it
would cancel).

Normalisation (``norm``)
    ``"spectral"`` (default): spectral norm (Miyato et al. 2018,
    :func:`torch.nn.utils.parametrizations.spectral_norm`) on every conv, one power iteration
    per training-mode forward. Its ``u`` / ``v`` vectors are the only buffers written in
    ``forward``; under DDP they are broadcast from rank 0 like any buffer.
    ``"instance"``: :class:`~torch.nn.InstanceNorm2d` (no affine, no running stats, so no
    buffers at all) after every downsampling conv except the first (as in DCGAN / GRAF).
    ``"spectral+instance"``: both, GRAF's exact choice.
    ``"none"``: plain convs.
    Instance norm is only placed on maps larger than 1x1 (a single pixel per channel would
    normalise to exactly zero); with this layout every normalised map is at least 4x4, so
    batch size 1 and ``K = 8`` are fine. Convs followed by instance norm have no bias (the
    normalisation would subtract it); all others have one.
"""

from __future__ import annotations

import math
import operator
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn.utils.parametrizations import spectral_norm

__all__ = ["PatchDiscriminator", "TwoScaleDiscriminator", "NormKind"]

NormKind = Literal["spectral", "instance", "spectral+instance", "none"]
_NORMS = ("spectral", "instance", "spectral+instance", "none")


def check_power_of_two(name: str, value: int, minimum: int) -> int:
    """``value`` as an int, or a ``ValueError`` naming ``name`` unless it is a power of two ``>= minimum``."""
    try:
        ivalue = _as_int(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer power of two >= {minimum}, got {value!r}") from None
    if ivalue < minimum or ivalue & (ivalue - 1):
        raise ValueError(f"{name} must be a power of two >= {minimum}, got {value!r}")
    return ivalue


def _as_int(value) -> int:
    """Integers (Python, NumPy, integral floats) as ``int``; ``TypeError`` for anything else (bools too)."""
    if isinstance(value, bool):
        raise TypeError(value)
    if isinstance(value, float):
        if not value.is_integer():
            raise TypeError(value)
        return int(value)
    return operator.index(value)


def check_positive_int(name: str, value: int) -> int:
    """``value`` as an int, or a ``ValueError`` naming ``name`` unless it is an integer ``>= 1``."""
    try:
        ivalue = _as_int(value)
    except TypeError:
        ivalue = 0
    if ivalue < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return ivalue


class PatchDiscriminator(nn.Module):
    """DCGAN / GRAF discriminator sized from the patch resolution (module docstring: layout, norms).

    Args:
        resolution: patch (or image) side ``K``, a power of two ``>= 4``.
        in_channels: input channels (3 for RGB).
        base_channels: width of the first conv; doubled at each further downsampling.
        max_channels: cap on the width.
        norm: ``"spectral"``, ``"instance"``, ``"spectral+instance"`` or ``"none"``.
        leaky_slope: negative slope of the LeakyReLUs.
        pose_conditioned: a projection discriminator on the camera (EG3D conditions D on the pose):
            ``logit += <embed(c), mean_xy(h)> / sqrt(C)`` with ``h`` the last ``(C, 4, 4)`` map and
            ``c`` the pose's ``3 x 4`` camera-to-world block flattened (12 values); ``forward`` then
            needs ``c2w``.
        minibatch_std: group size of StyleGAN's minibatch standard deviation (0: off): the std of
            the last feature map over each group of samples, averaged to one number, is appended as
            an extra channel before the head, so D can see a batch without variety (mode collapse).

    Raises:
        ValueError: naming the argument when ``resolution`` is not a power of two ``>= 4``, a
            width is not a positive integer, or ``norm`` is unknown.
    """

    def __init__(
        self,
        resolution: int,
        in_channels: int = 3,
        base_channels: int = 64,
        max_channels: int = 512,
        norm: NormKind = "spectral",
        leaky_slope: float = 0.2,
        pose_conditioned: bool = False,
        minibatch_std: int = 0,
    ) -> None:
        super().__init__()
        self.resolution = check_power_of_two("resolution", resolution, 4)
        self.in_channels = check_positive_int("in_channels", in_channels)
        base_channels = check_positive_int("base_channels", base_channels)
        max_channels = check_positive_int("max_channels", max_channels)
        if norm not in _NORMS:
            raise ValueError(f"norm must be one of {_NORMS}, got {norm!r}")
        self.norm = norm
        use_sn = norm in ("spectral", "spectral+instance")
        use_in = norm in ("instance", "spectral+instance")
        sn = spectral_norm if use_sn else (lambda m: m)

        num_down = int(math.log2(self.resolution // 4))
        layers: list[nn.Module] = []
        self.channels = [self.in_channels]
        size = self.resolution
        for i in range(num_down):
            c_in, c_out = self.channels[-1], min(base_channels * 2 ** i, max_channels)
            size //= 2
            # No norm after the first conv (it would wipe the input's per-image colour statistics).
            normed = use_in and i > 0 and size > 1
            layers.append(sn(nn.Conv2d(c_in, c_out, 4, stride=2, padding=1, bias=not normed)))
            if normed:
                layers.append(nn.InstanceNorm2d(c_out, affine=False, track_running_stats=False))
            layers.append(nn.LeakyReLU(leaky_slope))
            self.channels.append(c_out)
        self.main = nn.Sequential(*layers)
        self.minibatch_std = int(minibatch_std)
        self.head = sn(nn.Conv2d(self.channels[-1] + (1 if self.minibatch_std else 0), 1, 4, stride=1, padding=0))
        self.pose_embed = (nn.Sequential(nn.Linear(12, 64), nn.LeakyReLU(leaky_slope), nn.Linear(64, self.channels[-1]))
                           if pose_conditioned else None)

    @property
    def num_downsamplings(self) -> int:
        """Number of stride-2 convs, ``log2(resolution / 4)``."""
        return len(self.channels) - 1

    def forward(self, x: Tensor, c2w: Tensor | None = None) -> Tensor:
        """Logits of ``x``.

        Args:
            x: ``(B, in_channels, K, K)`` images in ``[-1, 1]``, ``K = resolution``.
            c2w: ``(B, 4, 4)`` camera poses (pose-conditioned discriminators only; ignored otherwise).

        Returns:
            ``(B,)`` raw logits (positive: "real").
        """
        if x.ndim != 4 or x.shape[1] != self.in_channels or x.shape[2:] != (self.resolution, self.resolution):
            raise ValueError(f"PatchDiscriminator expects x of shape (B, {self.in_channels}, {self.resolution}, "
                             f"{self.resolution}), got {tuple(x.shape)}")
        h = self.main(x)
        logits = self.head(self._with_minibatch_std(h) if self.minibatch_std else h).reshape(x.shape[0])
        if self.pose_embed is not None:
            if c2w is None:
                raise ValueError("a pose-conditioned PatchDiscriminator needs c2w (B, 4, 4)")
            emb = self.pose_embed(c2w[:, :3, :4].reshape(-1, 12).to(h.dtype))
            logits = logits + (h.mean((2, 3)) * emb).sum(1) / math.sqrt(h.shape[1])
        return logits

    def _with_minibatch_std(self, h: Tensor) -> Tensor:
        b, c, hh, ww = h.shape
        g = min(self.minibatch_std, b)
        while b % g:  # the largest group size <= minibatch_std that divides the batch
            g -= 1
        y = h.reshape(g, b // g, c, hh, ww)
        std = (y.var(0, unbiased=False) + 1e-8).sqrt().mean((1, 2, 3))  # (b // g,)
        std = std.reshape(1, b // g, 1, 1, 1).expand(g, b // g, 1, hh, ww).reshape(b, 1, hh, ww)
        return torch.cat([h, std], 1)

    def extra_repr(self) -> str:
        return f"resolution={self.resolution}, channels={self.channels}, norm={self.norm!r}"


class TwoScaleDiscriminator(nn.Module):
    """Two discriminators trained together: ``whole`` judges whole frames, ``local`` patches of the image at a
    finer pixel density (``GanConfig.disc_local_scale``). One module, so one optimiser, one checkpoint entry
    and one gradient average under torch.distributed serve both; calling it is calling ``whole``.

    Args:
        whole: the discriminator of whole frames.
        local: the discriminator of local patches (the same input size).
    """

    def __init__(self, whole: nn.Module, local: nn.Module) -> None:
        super().__init__()
        self.whole, self.local = whole, local

    @property
    def resolution(self) -> int:
        return self.whole.resolution

    def forward(self, x: Tensor, c2w: Tensor | None = None) -> Tensor:
        """``whole``'s ``(B,)`` logits of ``x``; ``self.local(x)`` for a patch's."""
        return self.whole(x) if c2w is None else self.whole(x, c2w)
