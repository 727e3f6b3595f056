"""Ray samplers: rays in, samples along them out (nerfacc's estimators, nerfstudio's ray samplers).

Every sampler has one method, ``sample(rays, generator=None) -> samples``, and returns either
**padded** samples (:class:`RaySamples`: ``t``, ``deltas`` of shape ``(R, S)`` and an optional
``skip`` mask of slots that hold no sample) or **packed** ones
(:class:`~anerf.models.rendering.packed.PackedSamples`: flat ``(N,)`` with ray indices); ``packed`` says
which. The field is not called here: :class:`~anerf.models.rendering.volume_renderer.VolumeRenderer` evaluates it
through an ``rgb_sigma_fn`` callback and composites.

* :class:`StratifiedSampler` -- ``num_samples`` jittered (or midpoint) samples in ``[near, far]``;
* :class:`PDFSampler` -- NeRF's fine pass: ``num_importance`` more samples drawn from the weights
  of a previous pass (:meth:`PDFSampler.resample`), merged and sorted with its samples;
* :class:`OccupancySampler` -- uniform steps through the occupied cells of an
  :class:`~anerf.models.rendering.occupancy.OccupancyGrid`, padded (``skip`` marks the empty slots);
* :class:`PackedOccupancySampler` -- the same samples, packed (:func:`~anerf.models.rendering.packed.march_packed`).

Interval lengths (``deltas``) come with the samples: bounded rays end at ``far``, unbounded ones
(NDC, ``unbounded=True``) get ``last_delta`` as the last interval (:func:`~anerf.models.rendering.compositing.deltas_from_t`).

Sample positions, the functions under the samplers (rays are ``x(t) = o + t d`` with unit ``d``, so ``t``
is a distance; shapes for ``R`` rays with ``S`` samples, ``(R, S)``, any leading shape works the same):

* :func:`stratified_samples` splits ``[near, far]`` into ``S`` equal bins. With ``perturb``
  each sample is uniform in its bin (from ``generator``); without it each sample is the
  **bin midpoint** ``near + (i + 1/2) (far - near) / S`` -- the mean of the perturbed sample, so
  evaluation renders see the same quadrature on average as training, and no sample sits exactly
  on ``near`` or ``far``. The midpoints pair with :func:`sample_edges`: ``sample_edges(t, near,
  far).diff(dim=-1)`` is exactly the bin width, i.e. the interval each sample stands for.
* :func:`sample_pdf` draws from the piecewise-constant pdf that ``weights`` define over ``bins``
  by inverting its (piecewise-linear) CDF. ``u`` is stratified: ``(i + U_i) / N`` in training,
  ``(i + 1/2) / N`` with ``deterministic=True`` (evaluation), so the outputs are sorted without a
  sort and the deterministic samples are the pdf's evenly spaced quantiles. ``eps`` is added to
  every weight (as nerf-pytorch does) so empty regions keep a little probability and all-zero
  weights give the uniform pdf; inputs are **detached** -- the fine samples are a proposal and no
  gradient flows through their positions (as in nerf-pytorch / nerfstudio).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from anerf.geometry.random import rand
from anerf.geometry.rays import RayBundle
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.packed import PackedSamples, march_packed
from anerf.models.rendering.compositing import deltas_from_t

__all__ = ["sample_edges", "sample_pdf", "stratified_samples", "RaySamples", "PackedSamples", "Sampler", "StratifiedSampler",
           "PDFSampler", "OccupancySampler",
           "PackedOccupancySampler"]


def _compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """float32 for half / bfloat16 inputs (CDF arithmetic needs the mantissa), else unchanged."""
    return torch.promote_types(dtype, torch.float32)


def stratified_samples(
    near: torch.Tensor,
    far: torch.Tensor,
    num_samples: int,
    perturb: bool = True,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Stratified sample positions in ``[near, far]``.

    Args:
        near, far: ``(R,)`` ray bounds (``far >= near``; ``near == far`` gives all samples at
            ``near``, e.g. for rays that miss the scene bounds).
        num_samples: ``S``, the number of equal bins.
        perturb: uniform jitter within each bin (training); ``False`` gives the bin midpoints.
        generator: randomness for the jitter (on the device of ``near``).

    Returns:
        ``t (R, S)``, sorted along the last dim and within ``[near, far]``. Differentiable with
        respect to ``near`` and ``far`` (an affine map of them).
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    near = torch.as_tensor(near)
    if not near.is_floating_point():
        near = near.float()
    far = torch.as_tensor(far, dtype=near.dtype, device=near.device)
    near, far = torch.broadcast_tensors(near, far)
    shape = (*near.shape, num_samples)
    offset = torch.arange(num_samples, device=near.device, dtype=near.dtype)
    if perturb:
        u = rand(shape, generator, near.device, near.dtype)
    else:
        u = torch.full(shape, 0.5, device=near.device, dtype=near.dtype)
    # (i + u) / S is non-decreasing in i for u in [0, 1), and so is the affine map below, so the
    # samples come out sorted without a sort; the clamp only absorbs the last ulp of rounding.
    frac = (offset + u) / num_samples
    t = near[..., None] + frac * (far - near)[..., None]
    return torch.minimum(torch.maximum(t, near[..., None]), far[..., None])


def sample_edges(t: torch.Tensor, near: torch.Tensor, far: torch.Tensor) -> torch.Tensor:
    """Bin edges around sample positions: midpoints between samples, ``near`` / ``far`` at the ends.

    Args:
        t: ``(R, S)`` sorted sample positions.
        near, far: ``(R,)`` (or scalars) ray bounds.

    Returns:
        ``edges (R, S + 1)``: ``[near, (t_0 + t_1) / 2, ..., (t_{S-2} + t_{S-1}) / 2, far]``.
        For the midpoints of :func:`stratified_samples` (``perturb=False``) these are exactly the
        stratification bins.
    """
    near = torch.as_tensor(near, dtype=t.dtype, device=t.device).expand(t.shape[:-1])
    far = torch.as_tensor(far, dtype=t.dtype, device=t.device).expand(t.shape[:-1])
    mids = 0.5 * (t[..., 1:] + t[..., :-1])
    return torch.cat([near[..., None], mids, far[..., None]], dim=-1)


def sample_pdf(
    bins: torch.Tensor,
    weights: torch.Tensor,
    num_samples: int,
    deterministic: bool = False,
    generator: torch.Generator | None = None,
    eps: float = 1e-5,
) -> torch.Tensor:
    """Hierarchical (importance) samples by inverse-transform sampling of a histogram.

    The pdf is piecewise constant: bin ``k`` (``[bins_k, bins_{k+1}]``) has probability
    ``(w_k + eps) / sum_j (w_j + eps)``; its CDF is piecewise linear and is inverted exactly.

    Args:
        bins: ``(R, S + 1)`` sorted bin edges (e.g. :func:`sample_edges` of the coarse samples).
        weights: ``(R, S)`` non-negative weights (e.g. the coarse compositing weights); negative
            values are clamped to 0. All zero gives the uniform pdf (also with ``eps = 0``).
        num_samples: ``N``.
        deterministic: ``u = (i + 1/2) / N`` (evenly spaced quantiles) instead of ``(i + U) / N``.
        generator: randomness for ``u`` when not deterministic (on the device of ``bins``).
        eps: padding added to every weight.

    Returns:
        ``t (R, N)`` sorted, within ``[bins_0, bins_S]``, detached (no gradient), in the dtype of
        ``bins``.
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if bins.shape[:-1] != weights.shape[:-1] or bins.shape[-1] != weights.shape[-1] + 1:
        raise ValueError(f"bins {tuple(bins.shape)} must be weights {tuple(weights.shape)} plus one edge")
    out_dtype = bins.dtype
    dtype = _compute_dtype(torch.promote_types(bins.dtype, weights.dtype))
    bins = bins.detach().to(dtype)
    w = weights.detach().to(dtype).clamp_min(0.0) + eps

    # Unnormalised CDF; dividing by its own last entry makes that entry exactly 1, so every
    # u < 1 lands inside a bin. A zero total (all weights 0 and eps = 0) falls back to uniform.
    cum = torch.cumsum(w, dim=-1)
    total = cum[..., -1:]
    uniform = torch.arange(1, w.shape[-1] + 1, device=w.device, dtype=dtype) / w.shape[-1]
    cum = torch.where(total > 0, cum / total.clamp_min(torch.finfo(dtype).tiny), uniform)
    cdf = torch.cat([torch.zeros_like(cum[..., :1]), cum], dim=-1)  # (R, S + 1)

    shape = (*bins.shape[:-1], num_samples)
    offset = torch.arange(num_samples, device=bins.device, dtype=dtype)
    if deterministic:
        u = (offset + 0.5) / num_samples
        u = u.expand(shape)
    else:
        u = (offset + rand(shape, generator, bins.device, dtype)) / num_samples
    u = u.contiguous()

    # First edge with cdf > u, minus one: the bin with cdf_k <= u < cdf_{k+1}. Such a bin has a
    # positive cdf step, so the division below is safe; the clamp covers u rounding up to 1.
    num_bins = w.shape[-1]
    k = (torch.searchsorted(cdf.contiguous(), u, right=True) - 1).clamp(0, num_bins - 1)
    cdf_lo = torch.gather(cdf, -1, k)
    cdf_hi = torch.gather(cdf, -1, k + 1)
    bin_lo = torch.gather(bins, -1, k)
    bin_hi = torch.gather(bins, -1, k + 1)
    step = cdf_hi - cdf_lo
    frac = ((u - cdf_lo) / torch.where(step > 0, step, torch.ones_like(step))).clamp(0.0, 1.0)
    t = bin_lo + frac * (bin_hi - bin_lo)
    # Keep each sample inside its own bin despite rounding, so the output is sorted.
    t = torch.minimum(torch.maximum(t, bin_lo), bin_hi)
    return t.to(out_dtype)



@dataclass
class RaySamples:
    """Padded samples: ``t (R, S)`` sorted along each ray, ``deltas (R, S)`` the interval each stands
    for, ``skip (R, S)`` bool where a slot holds no sample (occupancy marching) or ``None``."""

    t: Tensor
    deltas: Tensor
    skip: Tensor | None = None


class Sampler:
    """The interface: ``sample(rays, generator) -> RaySamples`` (``packed = False``) or
    :class:`PackedSamples` (``packed = True``)."""

    packed: bool = False

    def sample(self, rays: RayBundle, generator: torch.Generator | None = None) -> RaySamples | PackedSamples:
        raise NotImplementedError


class StratifiedSampler(Sampler):
    """``num_samples`` samples in equal bins of ``[near, far]``: uniform in each bin with ``perturb``,
    else the bin midpoints (:func:`~anerf.models.rendering.sampling.stratified_samples`)."""

    def __init__(self, num_samples: int, perturb: bool = True, *, unbounded: bool = False,
                 last_delta: float = 1e10) -> None:
        self.num_samples, self.perturb = int(num_samples), bool(perturb)
        self.unbounded, self.last_delta = bool(unbounded), float(last_delta)

    def sample(self, rays: RayBundle, generator: torch.Generator | None = None) -> RaySamples:
        t = stratified_samples(rays.near, rays.far, self.num_samples, perturb=self.perturb, generator=generator)
        return RaySamples(t, deltas_from_t(t, None if self.unbounded else rays.far, last=self.last_delta))


class PDFSampler:
    """Hierarchical sampling: ``num_importance`` samples from the piecewise-constant pdf of a previous
    pass's weights over its bins (:func:`~anerf.models.rendering.sampling.sample_pdf`; deterministic quantiles
    without ``perturb``), merged with that pass's samples. No gradient flows through the positions."""

    def __init__(self, num_importance: int, perturb: bool = True, *, unbounded: bool = False,
                 last_delta: float = 1e10) -> None:
        self.num_importance, self.perturb = int(num_importance), bool(perturb)
        self.unbounded, self.last_delta = bool(unbounded), float(last_delta)

    def resample(self, rays: RayBundle, previous: RaySamples, weights: Tensor,
                 generator: torch.Generator | None = None) -> RaySamples:
        """The samples of ``previous`` plus the new ones, sorted along each ray; ``weights (R, S)``."""
        t = previous.t
        edges = sample_edges(t, rays.near, rays.far)
        t_fine = sample_pdf(edges, weights.detach()[:, :edges.shape[1] - 1], self.num_importance,
                            deterministic=not self.perturb, generator=generator)
        t_all, _ = torch.sort(torch.cat([t, t_fine.detach()], -1), -1)
        return RaySamples(t_all, deltas_from_t(t_all, None if self.unbounded else rays.far, last=self.last_delta))


class OccupancySampler(Sampler):
    """Uniform steps of ``step_size`` through the box of ``grid``, kept where it is occupied
    (:meth:`~anerf.models.rendering.occupancy.OccupancyGrid.march`), padded to the longest ray; one random offset
    per ray with ``perturb``."""

    def __init__(self, grid: OccupancyGrid, step_size: float, perturb: bool = True) -> None:
        self.grid, self.step_size, self.perturb = grid, float(step_size), bool(perturb)

    def sample(self, rays: RayBundle, generator: torch.Generator | None = None) -> RaySamples:
        t, skip = self.grid.march(rays.origins, rays.directions, rays.near, rays.far, self.step_size,
                                  stratified=self.perturb, generator=generator)
        return RaySamples(t, torch.full_like(t, self.step_size), skip)


class PackedOccupancySampler(OccupancySampler):
    """The samples of :class:`OccupancySampler`, packed: flat, with ray indices, nothing padded."""

    packed = True

    def sample(self, rays: RayBundle, generator: torch.Generator | None = None) -> PackedSamples:
        return march_packed(self.grid, rays.origins, rays.directions, rays.near, rays.far, self.step_size,
                            stratified=self.perturb, generator=generator)
