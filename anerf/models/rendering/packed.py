"""Packed occupancy marching and compositing: flat samples + ray indices instead of ``(R, S)`` tensors.

A batch of ``R`` rays carries ``N`` samples in total, stored flat and grouped by ray (nerfacc's
"packed" layout)::

    ray_indices (N,) int64, non-decreasing: the ray of each sample
    t, deltas   (N,)   position along the ray and interval length
    steps       (N,) int64: the sample's step index k along its ray (t = t0 + (k + u) step_size)

Only samples in occupied cells reach the field, and nothing is padded to the longest ray: the
march's temporary candidates follow each ray's own stretch through the box, the field and the
compositing only the ``N`` kept samples (not ``R`` times the longest ray).

Compositing (the rules of :mod:`anerf.models.rendering.compositing`): ``alpha = -expm1(-sigma delta)``;
``T_i = exp(-sum_{j<i in ray} sigma_j delta_j)`` from a **segmented exclusive** cumulative sum,
computed by a Hillis-Steele scan over the flat tensor (``ceil(log2 S_max)`` shifted adds masked to
stay inside each ray) -- never a global cumsum minus the ray's start (``cumsum - x``), which loses
every digit once earlier rays have piled up optical depth and gives ``inf - inf`` at huge sigma.
All sums are of non-negative terms, so values and gradients stay finite at ``sigma = 0`` and
``sigma -> 1e10``. Accumulation is float32 at least (autocast off, like :func:`composite`). Float32
samples on the CPU are composited by numba kernels instead (:mod:`anerf.models.kernels.composite_numba`:
one pass per ray forward and one backward, sums in float64; the tests hold them to the tensor ops).

Marching reproduces :meth:`OccupancyGrid.march` sample for sample (same ``t``, same random offset
``u`` drawn from the same generator), so a packed render equals the padded one on the same field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from anerf.geometry.bounds import intersect_aabb
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.compositing import OPACITY_EPS  # opacity at or below: "nothing hit", depths 0

__all__ = ["PackedSamples", "composite_packed", "distortion_loss_packed", "march_packed", "segment_cumsum"]


@dataclass
class PackedSamples:
    """Samples of ``num_rays`` rays, flat and grouped by ray (layout in the module docstring)."""

    ray_indices: Tensor  # (N,) int64, non-decreasing
    t: Tensor  # (N,)
    deltas: Tensor  # (N,)
    steps: Tensor  # (N,) int64
    num_rays: int

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def select(self, keep: Tensor) -> "PackedSamples":
        """The samples where ``keep (N,)`` bool is True (order kept, so still grouped by ray)."""
        return PackedSamples(self.ray_indices[keep], self.t[keep], self.deltas[keep], self.steps[keep], self.num_rays)

    def counts(self) -> Tensor:
        """Samples per ray ``(R,)`` int64."""
        return torch.bincount(self.ray_indices, minlength=self.num_rays)


@torch.no_grad()
def march_packed(
    occupancy: OccupancyGrid,
    origins: Tensor,
    directions: Tensor,
    near: Tensor,
    far: Tensor,
    step_size: float,
    max_samples: int | None = None,
    stratified: bool = False,
    generator: torch.Generator | None = None,
) -> PackedSamples:
    """Uniform steps through the occupied cells of ``occupancy``, packed.

    Exactly the samples :meth:`OccupancyGrid.march` keeps (its docstring has the rule: per ray
    ``t_k = t0 + (k + u) * step_size`` on ``[t0, t1] = [max(near, t_enter), min(far, t_exit)]``,
    ``k < S``, kept when ``t_k <= t1`` and the cell of the point is occupied), without building the
    ``(R, S)`` tensors: each ray gets only its own ``~(t1 - t0) / step_size`` candidates.

    Args:
        occupancy: the grid (its box bounds the march).
        origins, directions: ``(R, 3)``.
        near, far: ``(R,)``.
        step_size: marching step (units of ``t``).
        max_samples: optional cap on the steps per ray (as ``march``).
        stratified: one random offset ``u ~ U[0, 1)`` per ray (drawn like ``march``) instead of 0.5.
        generator: randomness for ``stratified``.

    Returns:
        :class:`PackedSamples` with ``deltas = step_size`` (every kept sample stands for one step).
    """
    if origins.shape[-1:] != (3,) or directions.shape != origins.shape or origins.dim() != 2:
        raise ValueError(f"origins and directions must be (R, 3), got {tuple(origins.shape)}, {tuple(directions.shape)}")
    o, d = origins, directions
    r = o.shape[0]
    near, far = near.reshape(-1), far.reshape(-1)
    if near.shape[0] != r or far.shape[0] != r:
        raise ValueError(f"near and far must be (R,) = ({r},), got {tuple(near.shape)}, {tuple(far.shape)}")
    # march's own segments, column count S (no ray has more than S steps) and offsets
    t0, t1, hit, extent, num, u = occupancy.march_segments(o, d, near, far, step_size, max_samples, stratified,
                                                           generator)

    # candidates per ray: steps k in [k_lo, k_hi), an upper bound (t_k <= t1 is re-checked below with
    # march's own arithmetic); only the stretch through the box of the occupied cells can keep a sample,
    # so the candidates start and end there (the step grid t_k stays march's: same samples, far fewer
    # candidates -- most rays of an object scene pass beside it)
    k_hi = torch.where(hit, torch.ceil(extent / step_size).long() + 1, torch.zeros_like(t0, dtype=torch.long))
    k_hi = k_hi.clamp(0, num)
    k_lo = torch.zeros_like(k_hi)
    box = occupancy.occupied_box()
    if box is None:
        k_hi = torch.zeros_like(k_hi)
    else:
        t_in, t_out, crosses = intersect_aabb(o, d, box[0].to(o.dtype), box[1].to(o.dtype))
        k_lo = torch.where(crosses, torch.floor((t_in - t0) / step_size - u).long() - 1, k_hi).clamp_min(0)
        k_hi = torch.where(crosses, torch.minimum(k_hi, torch.ceil((t_out - t0) / step_size - u).long() + 2), k_lo)
    cand = (k_hi - k_lo).clamp_min(0)
    total = int(cand.sum().item())
    kernel = _march_kernel(o, d, t0, u)
    if kernel is not None:  # the same samples, one pass over the candidates (march_numba)
        lo, hi = occupancy.aabb_min, occupancy.aabb_max
        ray_idx, t, k = (torch.empty(total, dtype=dt) for dt in (torch.int64, o.dtype, torch.int64))
        kept = kernel.march_kept(o.contiguous().numpy(), d.contiguous().numpy(), t0.contiguous().numpy(),
                                 t1.contiguous().numpy(), u.contiguous().numpy(), k_lo.contiguous().numpy(),
                                 k_hi.contiguous().numpy(), np.float32(step_size), lo.numpy(), hi.numpy(),
                                 occupancy.resolution, occupancy.binaries.reshape(-1).numpy(),
                                 ray_idx.numpy(), t.numpy(), k.numpy())
        ray_idx, t, k = ray_idx[:kept], t[:kept], k[:kept]
        return PackedSamples(ray_idx, t, torch.full_like(t, step_size), k, r)
    ray_idx = torch.repeat_interleave(torch.arange(r, device=o.device), cand, output_size=total)
    starts = torch.cumsum(cand, 0) - cand
    k = torch.arange(total, device=o.device) - starts[ray_idx] + k_lo[ray_idx]
    t = t0[ray_idx] + (k.to(o.dtype) + u[ray_idx]) * step_size
    keep = t <= t1[ray_idx]
    points = o[ray_idx] + t[:, None] * d[ray_idx]
    keep &= occupancy.occupied(points)
    ray_idx, t, k = ray_idx[keep], t[keep], k[keep]
    return PackedSamples(ray_idx, t, torch.full_like(t, step_size), k, r)


def _march_kernel(o: Tensor, d: Tensor, t0: Tensor, u: Tensor):
    # the numba march for float32 CPU rays (anerf.models.kernels.grid_cpu.kernel_module decides whether it can run)
    if o.device.type != "cpu" or any(x.dtype != torch.float32 for x in (o, d, t0, u)):
        return None
    from anerf.models.kernels.grid_cpu import kernel_module

    return kernel_module("march_numba")


def _positions(ray_indices: Tensor, num_rays: int) -> tuple[Tensor, Tensor, Tensor]:
    """Per sample its position inside its ray ``(N,)``; per ray the first sample and the count ``(R,)``."""
    counts = torch.bincount(ray_indices, minlength=num_rays)
    starts = torch.cumsum(counts, 0) - counts
    pos = torch.arange(ray_indices.shape[0], device=ray_indices.device) - starts[ray_indices]
    return pos, starts, counts


def segment_cumsum(values: Tensor, ray_indices: Tensor, num_rays: int | None = None,
                   exclusive: bool = False) -> Tensor:
    """Cumulative sum of ``values (N,)`` restarted at every ray (samples grouped by ray).

    Hillis-Steele scan: for ``s = 1, 2, 4, ...`` each element adds the element ``s`` before it when
    that one belongs to the same ray; ``ceil(log2 S_max)`` rounds of ``O(N)`` with no subtraction
    (module docstring). Differentiable. ``exclusive`` shifts by one inside each ray (first: 0).

    Args:
        values: ``(N,)``.
        ray_indices: ``(N,)`` int64, non-decreasing.
        num_rays: ``R`` (default ``max + 1``).
        exclusive: exclusive instead of inclusive sums.

    Returns:
        ``(N,)``, same dtype as ``values``.
    """
    if values.shape != ray_indices.shape or values.dim() != 1:
        raise ValueError(f"values and ray_indices must be (N,), got {tuple(values.shape)}, {tuple(ray_indices.shape)}")
    n = values.shape[0]
    if n == 0:
        return values.clone()
    if num_rays is None:
        num_rays = int(ray_indices.max().item()) + 1
    pos, _, counts = _positions(ray_indices, num_rays)
    out = values
    if exclusive:
        # shift right by one inside each ray: the value of the previous sample, 0 at the first
        prev = torch.cat([values.new_zeros(1), values[:-1]])
        out = torch.where(pos > 0, prev, torch.zeros_like(values))
    longest = int(counts.max().item())
    shift = 1
    while shift < longest:
        shifted = torch.cat([out.new_zeros(shift), out[:-shift]]) if shift < n else torch.zeros_like(out)
        out = out + torch.where(pos >= shift, shifted, torch.zeros_like(out))
        shift *= 2
    return out


def composite_packed(
    sigma: Tensor,
    rgb: Tensor,
    t: Tensor,
    deltas: Tensor,
    ray_indices: Tensor,
    num_rays: int,
    background: Tensor | None = None,
) -> dict[str, Tensor]:
    """Alpha-composite packed samples (the equations of :func:`~anerf.models.rendering.compositing.composite`).

    Args:
        sigma: ``(N,)`` densities ``>= 0``.
        rgb: ``(N, 3)`` colours.
        t, deltas: ``(N,)`` positions and interval lengths.
        ray_indices: ``(N,)`` int64, non-decreasing (samples of a ray contiguous, in order of ``t``).
        num_rays: ``R``; rays without samples get opacity 0 and the background.
        background: ``(3,)`` or ``(R, 3)``, or ``None`` (premultiplied colour).

    Returns:
        Per ray (``(R, ...)``, float32 or float64 for float64 inputs): ``rgb``, ``depth`` (expected
        t, 0 where opacity <= 1e-10), ``depth_sum``, ``depth_median`` (first t where the cumulative
        weight reaches half the ray's total weight, as ``composite``), ``opacity``; per sample
        (``(N,)``): ``weights``, ``transmittance``.
    """
    n = t.shape[0]
    if sigma.shape != (n,) or deltas.shape != (n,) or ray_indices.shape != (n,) or t.dim() != 1:
        raise ValueError(f"sigma {tuple(sigma.shape)}, t {tuple(t.shape)}, deltas {tuple(deltas.shape)} and "
                         f"ray_indices {tuple(ray_indices.shape)} must all be (N,)")
    if rgb.shape != (n, 3):
        raise ValueError(f"rgb must be ({n}, 3), got {tuple(rgb.shape)}")
    dtype = torch.promote_types(torch.promote_types(sigma.dtype, rgb.dtype), torch.float32)
    dtype = torch.promote_types(dtype, torch.promote_types(t.dtype, deltas.dtype))
    device = t.device
    with torch.autocast(device_type=device.type, enabled=False):
        sigma, rgb, t, deltas = sigma.to(dtype), rgb.to(dtype), t.to(dtype), deltas.to(dtype)
        fused = _packed_kernels(t, deltas) if n else None
        if fused is not None:
            weights, transmittance, color, opacity, depth_sum, first = _FusedComposite.apply(
                fused, sigma.contiguous(), rgb.contiguous(), t.contiguous(), deltas.contiguous(),
                ray_indices.contiguous(), num_rays)
        else:
            weights, transmittance, color, opacity, depth_sum, first = _composite_ops(
                sigma, rgb, t, deltas, ray_indices, num_rays)
        # median: t of the first sample whose cumulative weight reaches half of the ray's total (none: 0)
        median = (torch.where(first < n, t[first.clamp_max(n - 1)], torch.zeros((), dtype=dtype, device=device))
                  if n else torch.zeros(num_rays, dtype=dtype, device=device))
        if background is not None:
            background = torch.as_tensor(background, device=device).to(dtype)
            color = color + (1.0 - opacity)[:, None] * background
        hit = opacity > OPACITY_EPS
        depth = torch.where(hit, depth_sum / opacity.clamp_min(OPACITY_EPS), torch.zeros_like(depth_sum))
        depth_median = torch.where(hit, median, torch.zeros_like(median))
    return {"rgb": color, "depth": depth, "depth_sum": depth_sum, "depth_median": depth_median,
            "opacity": opacity, "weights": weights, "transmittance": transmittance}


def _composite_ops(sigma: Tensor, rgb: Tensor, t: Tensor, deltas: Tensor, ray_indices: Tensor, num_rays: int):
    # the compositing of composite_packed out of tensor ops (any device and dtype): weights, transmittance,
    # premultiplied colour, opacity, depth sum and the median's sample per ray (n where a ray has none)
    n, dtype, device = t.shape[0], t.dtype, t.device
    optical_depth = sigma * deltas
    alpha = -torch.expm1(-optical_depth)
    transmittance = torch.exp(-segment_cumsum(optical_depth, ray_indices, num_rays, exclusive=True))
    weights = transmittance * alpha

    zeros = torch.zeros(num_rays, dtype=dtype, device=device)
    opacity = zeros.index_add(0, ray_indices, weights)
    color = torch.zeros(num_rays, 3, dtype=dtype, device=device).index_add(0, ray_indices, weights[:, None] * rgb)
    depth_sum = zeros.index_add(0, ray_indices, weights * t)

    # median: first sample whose cumulative weight reaches half of the ray's last cumulative
    # weight (the same scan's last value, so rounding cannot put it out of reach)
    first = torch.full((num_rays,), n, dtype=torch.long, device=device)
    if n:
        cum = segment_cumsum(weights.detach(), ray_indices, num_rays)
        _, starts, counts = _positions(ray_indices, num_rays)
        last = (starts + counts - 1).clamp_min(0)
        half = 0.5 * cum[last]
        reached = cum >= half[ray_indices]
        flat = torch.arange(n, device=device)
        first = first.scatter_reduce(0, ray_indices[reached], flat[reached], reduce="amin")
    return weights, transmittance, color, opacity, depth_sum, first


def _packed_kernels(t: Tensor, deltas: Tensor):
    # the numba kernels for float32 CPU samples whose t and deltas need no gradient, else None (the callers
    # have cast every input to t's dtype)
    if t.device.type != "cpu" or t.dtype != torch.float32 or t.requires_grad or deltas.requires_grad:
        return None
    from anerf.models.kernels.grid_cpu import kernel_module

    return kernel_module("composite_numba")


class _FusedComposite(torch.autograd.Function):
    # composite_packed's sums in one pass per ray forward and one backward (composite_numba);
    # gradients reach sigma and rgb (t and deltas are sample positions, not parameters)
    @staticmethod
    def forward(ctx, kernels, sigma, rgb, t, deltas, ray_indices, num_rays):
        n = sigma.shape[0]
        if int(ray_indices[0]) < 0 or int(ray_indices[-1]) >= num_rays:  # the kernels write rays unchecked
            raise ValueError(f"ray_indices must lie in [0, {num_rays}) and be non-decreasing, got "
                             f"{int(ray_indices[0])} .. {int(ray_indices[-1])}")
        weights = torch.empty(n, dtype=torch.float32)
        trans = torch.empty(n, dtype=torch.float32)
        color = torch.zeros(num_rays, 3, dtype=torch.float32)
        opacity = torch.zeros(num_rays, dtype=torch.float32)
        depth_sum = torch.zeros(num_rays, dtype=torch.float32)
        first = torch.full((num_rays,), n, dtype=torch.int64)
        kernels.composite_forward(sigma.detach().numpy(), rgb.detach().numpy(), t.numpy(), deltas.numpy(),
                                  ray_indices.numpy(), weights.numpy(), trans.numpy(), color.numpy(),
                                  opacity.numpy(), depth_sum.numpy(), first.numpy())
        ctx.save_for_backward(sigma, rgb, t, deltas, ray_indices, weights, trans)
        ctx.kernels, ctx.num_rays = kernels, num_rays
        ctx.mark_non_differentiable(first)
        return weights, trans, color, opacity, depth_sum, first

    @staticmethod
    @once_differentiable
    def backward(ctx, g_weights, g_trans, g_color, g_opacity, g_depth, _g_first):
        sigma, rgb, t, deltas, ray_indices, weights, trans = ctx.saved_tensors
        n, num_rays = sigma.shape[0], ctx.num_rays

        def given(g, shape):  # an output that was not used has no gradient: zeros
            return torch.zeros(shape, dtype=torch.float32) if g is None else g.float().contiguous()

        d_sigma = torch.empty(n, dtype=torch.float32)
        d_rgb = torch.empty(n, 3, dtype=torch.float32)
        ctx.kernels.composite_backward(
            sigma.detach().numpy(), rgb.detach().numpy(), t.numpy(), deltas.numpy(), ray_indices.numpy(),
            weights.numpy(), trans.numpy(), given(g_color, (num_rays, 3)).numpy(), given(g_opacity, num_rays).numpy(),
            given(g_depth, num_rays).numpy(), given(g_weights, n).numpy(), given(g_trans, n).numpy(),
            d_sigma.numpy(), d_rgb.numpy())
        return None, d_sigma, d_rgb, None, None, None, None


def distortion_loss_packed(weights: Tensor, t: Tensor, deltas: Tensor, ray_indices: Tensor, num_rays: int) -> Tensor:
    """Mip-NeRF 360's distortion loss of packed samples, averaged over the rays.

    Per ray, with interval midpoints ``s_i = t_i`` and widths ``delta_i`` (the samples are the
    intervals' centres)::

        L = sum_{i,j} w_i w_j |s_i - s_j| + 1/3 sum_i w_i^2 delta_i
          = 2 sum_i w_i (s_i W_{<i} - S_{<i}) + 1/3 sum_i w_i^2 delta_i

    ``W_{<i}``, ``S_{<i}``: the exclusive in-ray sums of ``w`` and ``w s`` (:func:`segment_cumsum`,
    samples sorted by ``t`` inside each ray), so the cost is ``O(N log S)``, not ``O(N S)``. The loss
    pulls each ray's weight together into one short stretch: it removes floaters and haze in front
    of and behind surfaces. ``t`` is in the ray's own units (NDC ``t`` in ``[0, 1]`` for LLFF).

    Args:
        weights: ``(N,)`` compositing weights.
        t, deltas: ``(N,)`` sample positions (interval centres) and interval lengths.
        ray_indices: ``(N,)`` int64, non-decreasing.
        num_rays: ``R`` (the mean is over all ``R`` rays, empty ones count 0).

    Returns:
        A scalar (float32 at least), 0 without samples.
    """
    n = weights.shape[0]
    if t.shape != (n,) or deltas.shape != (n,) or ray_indices.shape != (n,) or weights.dim() != 1:
        raise ValueError(f"weights {tuple(weights.shape)}, t {tuple(t.shape)}, deltas {tuple(deltas.shape)} and "
                         f"ray_indices {tuple(ray_indices.shape)} must all be (N,)")
    if n == 0 or num_rays == 0:
        return weights.new_zeros((), dtype=torch.promote_types(weights.dtype, torch.float32))
    dtype = torch.promote_types(weights.dtype, torch.float32)
    w, s, dl = weights.to(dtype), t.to(dtype), deltas.to(dtype)
    if (kernels := _packed_kernels(s, dl)) is not None:  # one pass per ray (sums in float64)
        return _FusedDistortion.apply(kernels, w.contiguous(), s.contiguous(), dl.contiguous(),
                                      ray_indices.contiguous(), num_rays)
    w_before = segment_cumsum(w, ray_indices, num_rays, exclusive=True)
    ws_before = segment_cumsum(w * s, ray_indices, num_rays, exclusive=True)
    inter = 2.0 * (w * (s * w_before - ws_before)).sum()
    intra = (w * w * dl).sum() / 3.0
    return (inter + intra) / num_rays


class _FusedDistortion(torch.autograd.Function):
    # distortion_loss_packed in one pass per ray forward and one backward (composite_numba); the
    # gradient reaches the weights (t and deltas are sample positions, not parameters)
    @staticmethod
    def forward(ctx, kernels, w, s, dl, ray_indices, num_rays):
        ctx.save_for_backward(w, s, dl, ray_indices)
        ctx.kernels, ctx.num_rays = kernels, num_rays
        total = kernels.distortion_forward(w.detach().numpy(), s.numpy(), dl.numpy(), ray_indices.numpy())
        return torch.tensor(total / num_rays, dtype=torch.float32)

    @staticmethod
    @once_differentiable
    def backward(ctx, g):
        w, s, dl, ray_indices = ctx.saved_tensors
        d_w = torch.empty_like(w)
        ctx.kernels.distortion_backward(w.detach().numpy(), s.numpy(), dl.numpy(), ray_indices.numpy(),
                                        float(g) / ctx.num_rays, d_w.numpy())
        return None, d_w, None, None, None, None
