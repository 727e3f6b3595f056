"""Vector-matrix (VM) factorised feature grid, TensoRF's (Chen et al. 2022) decomposition, as an encoding.

A dense ``S^3 x R`` feature volume costs ``S^3 R`` numbers; TensoRF writes it as a sum of outer products of
planes and lines, ``V[x, y, z] ~ sum_p M_p[a, b] (x) v_p[c]`` over the three axis pairs. Here each of the
``3 R`` products is one feature for the decoder (TensoRF's appearance branch: the concatenation, then a
small network), so a point's encoding is::

    u = (x - aabb_min) / (aabb_max - aabb_min)                     clamped to [0, 1]^3
    plane p in {xy, xz, yz}, line p along {z, y, x}:
        feature[p, r] = bilinear(M_p[..., r])(u_a, u_b) * linear(v_p[..., r])(u_c),  r < R
    encoding(x) = [scale 0 (3 R) | scale 1 (3 R) | ...]                                (..., K * 3 R)

Storage: per scale a plane tensor ``(3, S, S, R)`` indexed ``[p, b, a, r]`` and a line tensor ``(3, S, R)``
(``S = N + 1`` texels for ``N`` cells; texel ``i`` at ``u = i / N``). Components last: the ``R`` values of a
texel share cache lines, so a point reads 12 plane texels and 6 line texels per scale, against the
8 random rows per level of the hashed grid (:mod:`anerf.models.fields.grid_field`). A scale costs ``3 S^2 R + 3 S R``
numbers (lego's 291 cells, R = 16: 4.1 M).

Initialisation: planes and lines ``N(0, init_scale^2)`` (TensoRF's 0.1): a product of two factors has no
gradient while both are 0.

Scales run coarse to fine, the finest has ``finest_resolution`` cells, each coarser half as many; coarse-to-
fine progress switches scales on as :class:`~anerf.models.fields.grid_field.GridEncoding` switches levels.

On the CPU the lookup runs as numba kernels (:mod:`anerf.models.kernels.vm_numba`) unless the positions
need gradients; ``ANERF_GRID_BACKEND=torch`` or ``VMEncoding.backend = "torch"`` selects the PyTorch path
(:func:`torch.nn.functional.grid_sample`), which the tests compare with the kernels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from anerf.geometry.random import randint
from anerf.models.kernels import grid_cpu
from anerf.models.fields.encodings.box import BoxEncoding

__all__ = ["PLANE_AXES", "VMEncoding", "vm_resolutions"]

# plane p spans box axes (a, b); its line runs along c
PLANE_AXES = ((0, 1, 2), (0, 2, 1), (1, 2, 0))


def vm_resolutions(num_scales: int, finest_resolution: int, min_resolution: int = 2) -> list[int]:
    """Cells per axis of each scale, coarse to fine: ``finest / 2^(K - 1 - k)`` (rounded, at least
    ``min_resolution``)."""
    if num_scales < 1:
        raise ValueError(f"num_scales must be >= 1, got {num_scales}")
    if finest_resolution < 1:
        raise ValueError(f"finest_resolution must be >= 1, got {finest_resolution}")
    return [max(min_resolution, round(finest_resolution / 2 ** (num_scales - 1 - k))) for k in range(num_scales)]


def _kernels():
    return grid_cpu.kernel_module("vm_numba")


def _component_blocks(threads: int, components: int) -> int:
    # the backward's 3 * blocks tasks (plane, block of components) split evenly over the threads where they can;
    # blocks of at least 2 components (a row of the output gradient is read once per block)
    return max(1, min(threads // math.gcd(3, threads), components // 2))


def _vm_forward(u: Tensor, params: Sequence[Tensor], weights: Sequence[float]) -> Tensor:
    n, scales, components = u.shape[0], len(params) // 2, params[0].shape[-1]
    out = torch.zeros(n, scales * 3 * components, dtype=torch.float32)
    un, on = u.numpy(), out.numpy()
    with grid_cpu.KERNEL_LOCK:
        kernels = _kernels()
        fwd = kernels.forward_parallel if grid_cpu.kernel_threads() > 1 else kernels.forward_serial
        for k in range(scales):
            if weights[k] > 0:
                fwd(un, params[2 * k].detach().numpy(), params[2 * k + 1].detach().numpy(),
                    np.float32(weights[k]), k * 3 * components, on)
    return out


def _vm_backward(u: Tensor, params: Sequence[Tensor], weights: Sequence[float], grad_out: Tensor) -> list[Tensor]:
    g = grad_out.float().contiguous()
    grads = [torch.zeros(p.shape, dtype=torch.float32) for p in params]
    components = params[0].shape[-1]
    un, gn = u.numpy(), g.numpy()
    with grid_cpu.KERNEL_LOCK:
        kernels = _kernels()
        threads = grid_cpu.kernel_threads()
        blocks = _component_blocks(threads, components)
        for k in range(len(params) // 2):
            if weights[k] > 0:
                args = (un, params[2 * k].detach().numpy(), params[2 * k + 1].detach().numpy(), np.float32(weights[k]),
                        k * 3 * components, gn, grads[2 * k].numpy(), grads[2 * k + 1].numpy())
                if threads > 1:
                    kernels.backward_parallel(*args, blocks)
                else:
                    kernels.backward_serial(*args)
    return grads


class _VMLookup(torch.autograd.Function):
    @staticmethod
    def forward(ctx, u, weights, *params):
        ctx.save_for_backward(u, *params)
        ctx.weights = weights
        return _vm_forward(u, params, weights)

    @staticmethod
    @once_differentiable  # no double backward through the kernels (an error, not a silent zero)
    def backward(ctx, grad_out):
        u, *params = ctx.saved_tensors
        return (None, None, *_vm_backward(u, params, ctx.weights, grad_out))


class _VMAttach(torch.autograd.Function):
    # features looked up earlier without gradients, given back with the factors' gradient of that lookup
    @staticmethod
    def forward(ctx, u, features, weights, *params):
        ctx.save_for_backward(u, *params)
        ctx.weights = weights
        return features.clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        u, *params = ctx.saved_tensors
        return (None, None, None, *_vm_backward(u, params, ctx.weights, grad_out))


class VMEncoding(BoxEncoding):
    """Multi-scale vector-matrix feature grid over a box (layout in the module docstring).

    Args:
        aabb_min, aabb_max: ``(3,)`` box corners (world units).
        num_scales: ``K`` scales, the finest with ``finest_resolution`` cells per axis.
        components: ``R`` components per plane-line pair (features: ``K * 3 * R``).
        init_scale: factors start ``N(0, init_scale^2)``.
        start_levels: scales on at coarse-to-fine progress 0 (default: all).
        generator: randomness of the initialisation (default: the global RNG).

    Attributes:
        resolutions: cells per axis of each scale; out_dim: ``K * 3 * R``; tables: the factors
        ``[plane_0, line_0, plane_1, line_1, ...]`` (the name :class:`GridField` gives its grid parameters).
    """

    def __init__(
        self,
        aabb_min: Sequence[float] | Tensor = (-1.0, -1.0, -1.0),
        aabb_max: Sequence[float] | Tensor = (1.0, 1.0, 1.0),
        num_scales: int = 1,
        components: int = 16,
        finest_resolution: int = 128,
        init_scale: float = 0.1,
        start_levels: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if components < 1:
            raise ValueError(f"components must be >= 1, got {components}")
        resolutions = vm_resolutions(num_scales, finest_resolution)
        super().__init__(aabb_min, aabb_max, len(resolutions), start_levels)
        self.resolutions = resolutions
        self.components = int(components)
        self.out_dim = self.num_levels * 3 * self.components
        factors = []
        for res in self.resolutions:
            s = res + 1
            for shape in ((3, s, s, self.components), (3, s, self.components)):
                factors.append(nn.Parameter(torch.randn(shape, generator=generator) * init_scale))
        self.tables = nn.ParameterList(factors)

    def extra_repr(self) -> str:
        return f"scales={self.resolutions}, R={self.components}"

    # ------------------------------------------------------------------ lookups (coarse-to-fine and box
    # coordinates: BoxEncoding)
    def _kernels_apply(self) -> bool:
        return all(t.is_contiguous() for t in self.tables) and _kernels() is not None

    def _torch_scale(self, plane: Tensor, line: Tensor, u: Tensor) -> Tensor:
        # grid_sample on channel-first views: plane p (R, S_b, S_a) at (x, y) = (u_a, u_b); line p (R, S, 1) at u_c
        g = u * 2 - 1
        feats = []
        for p, (a, b, c) in enumerate(PLANE_AXES):
            pg = torch.stack((g[:, a], g[:, b]), -1).reshape(1, -1, 1, 2)
            pv = F.grid_sample(plane[p].permute(2, 0, 1)[None], pg, mode="bilinear", align_corners=True)
            lg = torch.stack((torch.zeros_like(g[:, c]), g[:, c]), -1).reshape(1, -1, 1, 2)
            lv = F.grid_sample(line[p].t()[None, :, :, None], lg, mode="bilinear", align_corners=True)
            feats.append((pv * lv).reshape(self.components, -1).t())
        return torch.cat(feats, -1)  # (N, 3 R)

    def forward(self, x: Tensor, sparse_grad: bool = False) -> Tensor:
        """Encode world points ``x (..., 3)`` -> ``(..., K * 3 R)`` float32, scale-major then plane then component.

        ``sparse_grad`` is accepted for :class:`GridEncoding`'s interface; the factors' gradients are dense."""
        if x.shape[-1:] != (3,):
            raise ValueError(f"x must have shape (..., 3), got {tuple(x.shape)}")
        lead = x.shape[:-1]
        u = self.normalize(x.reshape(-1, 3).float())
        weights = self.level_weights()
        if self._use_kernels(x):
            return _VMLookup.apply(u.contiguous(), weights, *self.tables).reshape(*lead, self.out_dim)
        n = u.shape[0]
        feats = []
        for k, w in enumerate(weights):
            if w <= 0.0 or n == 0:
                feats.append(u.new_zeros(n, 3 * self.components))
                continue
            f = self._torch_scale(self.tables[2 * k], self.tables[2 * k + 1], u)
            feats.append(f if w >= 1.0 else f * w)
        return torch.cat(feats, -1).reshape(*lead, self.out_dim)

    def attach(self, x: Tensor, u: Tensor, features: Tensor) -> Tensor:
        """``features`` of :meth:`lookup_detached` at ``x``, differentiable in the factors (the kernels do not
        repeat the lookup; elsewhere it is repeated with gradients)."""
        if self._use_kernels(x):
            return _VMAttach.apply(u.float().contiguous(), features.detach(), self.level_weights(), *self.tables)
        return self.forward(x)

    # ------------------------------------------------------------------ regularisers
    def total_variation(self, num_vertices: int, generator: torch.Generator | None = None) -> Tensor:
        """Mean squared difference between neighbouring texels of the planes (``num_vertices`` random texels
        per scale and plane, both directions) and of the whole lines, averaged over the scales."""
        terms = []
        for k, w in enumerate(self.level_weights()):
            if w <= 0.0:
                continue
            plane, line = self.tables[2 * k], self.tables[2 * k + 1]
            s = plane.shape[1]
            ij = randint(0, s - 1, (3, num_vertices, 2), generator, plane.device)
            p = torch.arange(3, device=plane.device)[:, None]
            v = plane[p, ij[..., 1], ij[..., 0]]
            tv = ((plane[p, ij[..., 1], ij[..., 0] + 1] - v) ** 2).mean() + ((plane[p, ij[..., 1] + 1, ij[..., 0]] - v) ** 2).mean()
            terms.append(tv + ((line[:, 1:] - line[:, :-1]) ** 2).mean())
        if not terms:
            return self.aabb_min.new_zeros(())
        return torch.stack(terms).mean()
