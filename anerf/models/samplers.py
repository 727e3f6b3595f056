"""Ray samplers: rays in, samples along them out (nerfacc's estimators, nerfstudio's ray samplers).

Every sampler has one method, ``sample(rays, generator=None) -> samples``, and returns either
**padded** samples (:class:`RaySamples`: ``t``, ``deltas`` of shape ``(R, S)`` and an optional
``skip`` mask of slots that hold no sample) or **packed** ones
(:class:`~anerf.models.packed.PackedSamples`: flat ``(N,)`` with ray indices); ``packed`` says
which. The field is not called here: :class:`~anerf.models.pipeline.VolumeRenderer` evaluates it
through an ``rgb_sigma_fn`` callback and composites.

* :class:`StratifiedSampler` -- ``num_samples`` jittered (or midpoint) samples in ``[near, far]``;
* :class:`PDFSampler` -- NeRF's fine pass: ``num_importance`` more samples drawn from the weights
  of a previous pass (:meth:`PDFSampler.resample`), merged and sorted with its samples;
* :class:`OccupancySampler` -- uniform steps through the occupied cells of an
  :class:`~anerf.models.occupancy.OccupancyGrid`, padded (``skip`` marks the empty slots);
* :class:`PackedOccupancySampler` -- the same samples, packed (:func:`~anerf.models.packed.march_packed`).

Interval lengths (``deltas``) come with the samples: bounded rays end at ``far``, unbounded ones
(NDC, ``unbounded=True``) get ``last_delta`` as the last interval (:func:`~anerf.models.renderer.deltas_from_t`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from anerf.models.occupancy import OccupancyGrid
from anerf.models.packed import PackedSamples, march_packed
from anerf.models.renderer import deltas_from_t
from anerf.models.sampling import sample_edges, sample_pdf, stratified_samples

__all__ = ["Rays", "RaySamples", "PackedSamples", "Sampler", "StratifiedSampler", "PDFSampler", "OccupancySampler",
           "PackedOccupancySampler"]


@dataclass
class Rays:
    """A batch of ``R`` rays ``x(t) = o + t d`` with their bounds: ``origins, directions (R, 3)``,
    ``near, far (R,)``."""

    origins: Tensor
    directions: Tensor
    near: Tensor
    far: Tensor

    def __len__(self) -> int:
        return int(self.origins.shape[0])

    def __getitem__(self, rows: slice) -> "Rays":
        return Rays(self.origins[rows], self.directions[rows], self.near[rows], self.far[rows])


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

    def sample(self, rays: Rays, generator: torch.Generator | None = None) -> RaySamples | PackedSamples:
        raise NotImplementedError


class StratifiedSampler(Sampler):
    """``num_samples`` samples in equal bins of ``[near, far]``: uniform in each bin with ``perturb``,
    else the bin midpoints (:func:`~anerf.models.sampling.stratified_samples`)."""

    def __init__(self, num_samples: int, perturb: bool = True, *, unbounded: bool = False,
                 last_delta: float = 1e10) -> None:
        self.num_samples, self.perturb = int(num_samples), bool(perturb)
        self.unbounded, self.last_delta = bool(unbounded), float(last_delta)

    def sample(self, rays: Rays, generator: torch.Generator | None = None) -> RaySamples:
        t = stratified_samples(rays.near, rays.far, self.num_samples, perturb=self.perturb, generator=generator)
        return RaySamples(t, deltas_from_t(t, None if self.unbounded else rays.far, last=self.last_delta))


class PDFSampler:
    """Hierarchical sampling: ``num_importance`` samples from the piecewise-constant pdf of a previous
    pass's weights over its bins (:func:`~anerf.models.sampling.sample_pdf`; deterministic quantiles
    without ``perturb``), merged with that pass's samples. No gradient flows through the positions."""

    def __init__(self, num_importance: int, perturb: bool = True, *, unbounded: bool = False,
                 last_delta: float = 1e10) -> None:
        self.num_importance, self.perturb = int(num_importance), bool(perturb)
        self.unbounded, self.last_delta = bool(unbounded), float(last_delta)

    def resample(self, rays: Rays, previous: RaySamples, weights: Tensor,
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
    (:meth:`~anerf.models.occupancy.OccupancyGrid.march`), padded to the longest ray; one random offset
    per ray with ``perturb``."""

    def __init__(self, grid: OccupancyGrid, step_size: float, perturb: bool = True) -> None:
        self.grid, self.step_size, self.perturb = grid, float(step_size), bool(perturb)

    def sample(self, rays: Rays, generator: torch.Generator | None = None) -> RaySamples:
        t, skip = self.grid.march(rays.origins, rays.directions, rays.near, rays.far, self.step_size,
                                  stratified=self.perturb, generator=generator)
        return RaySamples(t, torch.full_like(t, self.step_size), skip)


class PackedOccupancySampler(OccupancySampler):
    """The samples of :class:`OccupancySampler`, packed: flat, with ray indices, nothing padded."""

    packed = True

    def sample(self, rays: Rays, generator: torch.Generator | None = None) -> PackedSamples:
        return march_packed(self.grid, rays.origins, rays.directions, rays.near, rays.far, self.step_size,
                            stratified=self.perturb, generator=generator)
