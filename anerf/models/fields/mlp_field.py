"""Conditional radiance field ``F(gamma(x), gamma(d); z_shape, z_app) -> (sigma, rgb)``.

Architecture (NeRF, Mildenhall et al. 2020, with GRAF's latent split)::

    [gamma(x), z_shape] -> depth x (Linear(width) + ReLU), [gamma(x), z_shape] concatenated again
                           to the activation of every layer index in ``skips`` (0-based; NeRF: 4)
        trunk h --Linear(1)--> raw --(+ density_bias, activation)--> sigma >= 0
        trunk h --Linear(width)--> feature
            [feature, gamma(d) (view_dependent only), z_app] -> Linear(color_width) + ReLU
                                                            -> Linear(3) -> sigmoid -> rgb

``z_shape`` conditions the trunk, ``z_app`` only the colour head: sigma is computed without
ever touching ``z_app`` (or ``d``), so changing the appearance code cannot change density or
depth, bit for bit. With ``shape_dim = appearance_dim = 0`` it is a plain supervised NeRF.

Concatenations are never materialised: a linear layer on ``[a, b, ...]`` is the sum of one
matmul per part, and parts after the first may have *broadcastable* leading shapes, so a latent
shared by an image, ``(B, 1, 1, dim)`` against points ``(B, R, S, 3)``, or a direction per ray,
``(R, 1, 3)`` against ``(R, S, 3)``, is encoded and multiplied once, not once per sample. The
weights are one ``nn.Linear`` over the whole concatenation (default init with the full fan-in).

Density (docs/architecture.md "Numerics")
    ``sigma = act(raw + density_bias)``, ``raw`` from a final linear layer whose bias starts at 0,
    so ``density_bias`` sets the initial level (a constant shift, mip-NeRF's ``softplus(x - 1)``).
    ``"softplus"``: never exactly zero, gradient ``sigmoid(.) > 0`` everywhere, so training cannot
    start (or become) dead the way NeRF's ReLU can. ``"trunc_exp"`` (instant-NGP / torch-ngp):
    ``exp`` forward, backward with the input clamped to ``<= 15`` so a huge pre-activation cannot
    blow up the gradients. Default init, ``density_bias = -1``: ``raw`` is close to 0, so the
    initial mean sigma is ``softplus(-1) = 0.31`` (``trunc_exp``: ``exp(-1) = 0.37``) per
    encoding unit; measured 0.31-0.33 / 0.36-0.39 (5 seeds, random points in ``[-1, 1]^3``)
    for the default 8 x 256 field. A ray crossing a unit sphere (length 2) then starts half opaque
    (``1 - exp(-0.63) = 0.47``): neither empty nor saturated, so gradients reach every sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.geometry.random import randn
from anerf.models.fields.encodings.positional import PositionalEncoding

__all__ = ["RadianceField", "trunc_exp"]

# Backward of trunc_exp clamps its input here: exp(15) = 3.3e6 bounds the gradient factor.
_TRUNC_EXP_MAX = 15.0


class _TruncExp(torch.autograd.Function):
    """``exp(x)`` forward; backward ``grad * exp(min(x, 15))`` (built from differentiable ops,
    so double backward works too)."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # type: ignore[override]
        (x,) = ctx.saved_tensors
        return grad * torch.exp(x.clamp(max=_TRUNC_EXP_MAX))


def trunc_exp(x: Tensor) -> Tensor:
    """Truncated exponential: ``exp(x)`` with its gradient computed at ``min(x, 15)``.

    Args:
        x: ``(...)`` pre-activations.

    Returns:
        ``(...)`` ``exp(x)`` (``inf`` past the dtype's range, like ``torch.exp``; the gradient stays finite).
    """
    return _TruncExp.apply(x)


class SplitLinear(nn.Module):
    """``Linear`` applied to ``cat(parts, -1)`` without building the concatenation.

    ``parts[0]`` has the full leading shape ``(...)``; later parts may have any leading shape
    broadcastable to it (their products are computed at their own size and broadcast-added).
    """

    def __init__(self, in_dims: Sequence[int], out_dim: int) -> None:
        super().__init__()
        self.in_dims = tuple(int(n) for n in in_dims)
        self.linear = nn.Linear(sum(self.in_dims), out_dim)

    def forward(self, parts: Sequence[Tensor]) -> Tensor:
        if len(parts) == 1:
            return self.linear(parts[0])
        out = None
        start = 0
        for i, (part, n) in enumerate(zip(parts, self.in_dims)):
            w = self.linear.weight[:, start:start + n]
            start += n
            y = F.linear(part, w, self.linear.bias if i == 0 else None)
            out = y if out is None else out + y
        return out


def check_broadcast(name: str, value: Tensor, dim: int, lead: torch.Size) -> Tensor:
    """Validate ``value (..., dim)`` with leading shape broadcastable to (and not beyond) ``lead``."""
    if value.shape[-1:] != (dim,):
        raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(value.shape)}")
    try:
        full = torch.broadcast_shapes(value.shape[:-1], lead)
    except RuntimeError:
        full = None
    if full != lead:
        raise ValueError(f"{name} of shape {tuple(value.shape)} does not broadcast to the points' "
                         f"leading shape {tuple(lead)}")
    return value


def code_inputs(name: str, z: Tensor | None, dim: int, lead: torch.Size) -> list[Tensor]:
    """``[z]`` (``name`` is ``"z_shape"`` or ``"z_app"``) validated against ``lead``, or ``[]`` for a field
    built without that code (``dim`` 0); ``ValueError`` when a code is given to, or missing from, a field."""
    dim_name = "shape_dim" if name == "z_shape" else "appearance_dim"
    if dim == 0:
        if z is not None:
            raise ValueError(f"{name} given but the field was built with {dim_name}=0")
        return []
    if z is None:
        raise ValueError(f"the field was built with {dim_name}={dim}; pass {name}")
    return [check_broadcast(name, z, dim, lead)]


class RadianceField(nn.Module):
    """Latent-conditioned NeRF MLP (module docstring: architecture, density, initial sigma).

    Args:
        pos_bands: positional-encoding bands of ``x`` (resolve "auto" with
            :func:`anerf.models.fields.encodings.positional.auto_num_bands` before building the field).
        dir_bands: encoding bands of ``d`` (unused when ``view_dependent=False``).
        width: trunk width.
        depth: number of trunk layers (>= 1).
        skips: 0-based trunk layers whose activation gets ``[gamma(x), z_shape]`` concatenated
            (NeRF: ``(4,)`` -- the input re-enters after the fifth layer); each in ``[0, depth - 1)``.
        color_width: hidden width of the colour head.
        shape_dim: size of ``z_shape`` (0: no shape code).
        appearance_dim: size of ``z_app`` (0: no appearance code).
        view_dependent: feed ``gamma(d)`` to the colour head; when False ``d`` is ignored (may be None).
        density_activation: ``"softplus"`` or ``"trunc_exp"``.
        density_bias: constant added to the raw density before the activation (see module docstring).
        coord_scale: world points are multiplied by this before encoding (map the scene into ~[-1, 1]).
    """

    def __init__(
        self,
        pos_bands: int = 10,
        dir_bands: int = 4,
        width: int = 256,
        depth: int = 8,
        skips: Sequence[int] = (4,),
        color_width: int = 128,
        shape_dim: int = 0,
        appearance_dim: int = 0,
        view_dependent: bool = True,
        density_activation: Literal["softplus", "trunc_exp"] = "softplus",
        density_bias: float = -1.0,
        coord_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if depth < 1 or width < 1 or color_width < 1:
            raise ValueError(f"depth, width and color_width must be >= 1, got {depth}, {width}, {color_width}")
        skips = tuple(sorted({int(s) for s in skips}))
        if any(not 0 <= s < depth - 1 for s in skips):
            raise ValueError(f"skips must lie in [0, depth - 1) = [0, {depth - 1}), got {skips}")
        if shape_dim < 0 or appearance_dim < 0:
            raise ValueError(f"latent sizes must be >= 0, got shape_dim={shape_dim}, appearance_dim={appearance_dim}")
        if density_activation not in ("softplus", "trunc_exp"):
            raise ValueError(f"density_activation must be 'softplus' or 'trunc_exp', got {density_activation!r}")
        self.width, self.depth, self.skips = int(width), int(depth), skips
        self.shape_dim, self.appearance_dim = int(shape_dim), int(appearance_dim)
        self.view_dependent = bool(view_dependent)
        self.density_activation = density_activation
        self.density_bias = float(density_bias)
        self.coord_scale = float(coord_scale)

        self.pos_encoding = PositionalEncoding(3, pos_bands)
        self.dir_encoding = PositionalEncoding(3, dir_bands) if self.view_dependent else None

        # Trunk: the input parts are [gamma(x), z_shape] (z_shape only when shape_dim > 0).
        input_dims = (self.pos_encoding.out_dim,) + ((self.shape_dim,) if self.shape_dim else ())
        layers = [SplitLinear(input_dims, self.width)]
        for i in range(1, self.depth):
            layers.append(SplitLinear((self.width, *input_dims) if i - 1 in skips else (self.width,), self.width))
        self.trunk = nn.ModuleList(layers)

        self.density_head = nn.Linear(self.width, 1)
        nn.init.zeros_(self.density_head.bias)  # so density_bias alone sets the initial level
        self.feature = nn.Linear(self.width, self.width)
        color_dims = (self.width,)
        if self.view_dependent:
            color_dims += (self.dir_encoding.out_dim,)
        if self.appearance_dim:
            color_dims += (self.appearance_dim,)
        self.color_hidden = SplitLinear(color_dims, color_width)
        self.color_out = nn.Linear(color_width, 3)

    def extra_repr(self) -> str:
        return (f"shape_dim={self.shape_dim}, appearance_dim={self.appearance_dim}, "
                f"view_dependent={self.view_dependent}, "
                f"density_activation={self.density_activation!r}, density_bias={self.density_bias}, "
                f"coord_scale={self.coord_scale}, skips={self.skips}")

    def set_progress(self, progress: float) -> None:
        """Coarse-to-fine (BARF) progress in ``[0, 1]`` for both encodings (1.0: all bands)."""
        self.pos_encoding.set_progress(progress)
        if self.dir_encoding is not None:
            self.dir_encoding.set_progress(progress)

    # ------------------------------------------------------------------ internals
    def _trunk(self, x: Tensor, z_shape: Tensor | None) -> Tensor:
        """``x (..., 3)`` -> trunk features ``(..., width)``."""
        if x.shape[-1:] != (3,):
            raise ValueError(f"x must have shape (..., 3), got {tuple(x.shape)}")
        lead = x.shape[:-1]
        encoded = self.pos_encoding(x * self.coord_scale if self.coord_scale != 1.0 else x)
        inputs = [encoded, *code_inputs("z_shape", z_shape, self.shape_dim, lead)]
        h = F.relu(self.trunk[0](inputs))
        for i in range(1, self.depth):
            h = F.relu(self.trunk[i]([h, *inputs] if i - 1 in self.skips else [h]))
        return h

    def _sigma(self, h: Tensor, raw_noise_std: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
        raw = self.density_head(h).squeeze(-1)
        if raw.dtype in (torch.float16, torch.bfloat16):
            raw = raw.float()  # exp / softplus of a half-precision logit overflows early
        raw = raw + self.density_bias
        if raw_noise_std > 0:
            # NeRF / GRAF regulariser: Gaussian noise on the raw density (before the activation)
            noise = randn(raw.shape, generator, raw.device, raw.dtype)
            raw = raw + raw_noise_std * noise
        return F.softplus(raw) if self.density_activation == "softplus" else trunc_exp(raw)

    # ------------------------------------------------------------------ public
    def density(self, x: Tensor, z_shape: Tensor | None = None, *, raw_noise_std: float = 0.0,
                generator: torch.Generator | None = None) -> Tensor:
        """Density only (no colour head).

        Args:
            x: ``(..., 3)`` world points.
            z_shape: ``(..., shape_dim)`` broadcastable to ``x.shape[:-1]``, or None when ``shape_dim == 0``.
            raw_noise_std: std of Gaussian noise added to the raw density before the activation
                (NeRF's ``raw_noise_std``; GRAF decays it to 0 early in training).
            generator: randomness of that noise.

        Returns:
            ``sigma (...)``, ``>= 0``.
        """
        return self._sigma(self._trunk(x, z_shape), raw_noise_std, generator)

    def forward(
        self,
        x: Tensor,
        d: Tensor | None = None,
        z_shape: Tensor | None = None,
        z_app: Tensor | None = None,
        *,
        raw_noise_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Evaluate the field.

        Args:
            x: ``(..., 3)`` world points (times ``coord_scale`` before encoding).
            d: ``(..., 3)`` unit view directions, leading shape broadcastable to ``x.shape[:-1]``
                (e.g. ``(R, 1, 3)`` per ray for ``(R, S, 3)`` points); ignored, may be None,
                when ``view_dependent=False``.
            z_shape: ``(..., shape_dim)`` broadcastable to ``x.shape[:-1]`` (e.g. ``(B, 1, 1, shape_dim)``).
            z_app: ``(..., appearance_dim)`` broadcastable to ``x.shape[:-1]``.
            raw_noise_std, generator: density noise, as in :meth:`density`.

        Returns:
            ``sigma (...)`` ``>= 0`` and ``rgb (..., 3)`` in ``[0, 1]``.
        """
        h = self._trunk(x, z_shape)
        sigma = self._sigma(h, raw_noise_std, generator)
        lead = x.shape[:-1]
        parts = [self.feature(h)]
        if self.view_dependent:
            if d is None:
                raise ValueError("a view-dependent field needs directions d (or build it with view_dependent=False)")
            parts.append(self.dir_encoding(check_broadcast("d", d, 3, lead)))
        parts += code_inputs("z_app", z_app, self.appearance_dim, lead)
        rgb = torch.sigmoid(self.color_out(F.relu(self.color_hidden(parts))))
        return sigma, rgb
