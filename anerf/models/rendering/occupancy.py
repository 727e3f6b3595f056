"""Occupancy grid for empty-space skipping (a small, pure-torch OccGridEstimator).

The grid covers an axis-aligned box ``[aabb_min, aabb_max]`` with ``res**3`` cubic-ish cells
(cell size ``(aabb_max - aabb_min) / res`` per axis). Cell ``(i, j, k)`` spans
``aabb_min + [i, i+1) * cell_size`` along x (j: y, k: z); buffers are indexed ``[i, j, k]`` and
flat cell ids are ``i * res**2 + j * res + k``.

State (persistent buffers, so they go into ``state_dict`` / checkpoints and follow ``.to``):

* ``density_ema`` ``(res, res, res)`` float32: a decayed running max of sampled densities;
* ``occupied`` ``(res, res, res)`` bool: the binary grid used for skipping;
* ``aabb_min``, ``aabb_max`` ``(3,)`` float32;
* ``prior`` ``(res, res, res)`` bool: the cells that may hold anything (all by default;
  :meth:`OccupancyGrid.restrict` narrows it, e.g. to the visual hull of the training silhouettes).
  Cells outside it are never evaluated and never occupied.

Note on the name ``occupied``: the contract wants both a buffer ``occupied`` (the state-dict
key) and a method ``occupied(points)``. The method wins attribute lookup, so the buffer is
read through :attr:`OccupancyGrid.binaries` (nerfacc's name) or ``grid._buffers["occupied"]``;
``state_dict()["occupied"]``, ``named_buffers()``, ``.to()`` and ``load_state_dict`` (also
with ``assign=True``) all see it as an ordinary buffer.

Update rule (nerfacc's ``OccGridEstimator._update``), applied when ``step % update_every == 0``:

1. cells: all of them while ``step < warmup_steps``; afterwards a random quarter
   (``res**3 // 4`` distinct cells, drawn without replacement) united with every currently
   occupied cell (nerfacc caps the occupied ones at a quarter as well; we take all of them);
   in both cases only the cells of ``prior``;
2. one point per evaluated cell, uniform in the cell (``aabb_min + (ijk + U[0,1)^3) * cell``);
3. ``sigma = density_fn(points)`` in chunks of :attr:`chunk_size` under ``torch.no_grad()``;
   NaN densities count as 0 (one NaN would otherwise poison the mean and empty the grid);
4. for evaluated cells only: ``density_ema = max(density_ema * ema_decay, sigma)``;
   cells not evaluated keep their value (no decay);
5. ``occupied = density_ema > min(threshold, density_ema.mean())`` over *all* cells of ``prior``
   (strict ``>``: an all-zero grid is all empty), then dilated by :attr:`dilation` cells and
   cut back to ``prior``.

``threshold`` is in the units ``density_fn`` returns: pass ``sigma`` for a density threshold, or
``sigma * step_size`` (nerfacc's convention, an opacity-like value) to threshold on that.
Quirk kept from nerfacc: because the threshold is capped by the mean, a scene whose density
drops to zero *everywhere* keeps its previously occupied cells (their EMA stays above the
shrinking mean) until the EMA underflows; cells that empty while others stay dense drop out
once ``ema_0 * ema_decay**n <= threshold``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.geometry.bounds import intersect_aabb
from anerf.geometry.random import rand, randperm
from anerf.geometry.visual_hull import box_of_cells

__all__ = ["OccupancyGrid"]

DensityFn = Callable[[Tensor], Tensor]




class OccupancyGrid(nn.Module):
    """Binary occupancy grid over an AABB, updated from a density function by EMA.

    Args:
        aabb_min, aabb_max: box corners ``(3,)``.
        resolution: cells per axis ``res``.
        ema_decay: decay of the running max per update of a cell.
        threshold: occupancy threshold (density units of ``density_fn``), capped by the mean EMA.
        warmup_steps: until this step every update evaluates all cells.

    Attributes (plain, settable on an instance):
        chunk_size: points per ``density_fn`` call in :meth:`update`.
        dilation: cells of binary dilation applied after each update (0 = none); a
            conservative margin against thin structures missed by the jittered samples.
    """

    chunk_size: int = 65536
    dilation: int = 0

    def __init__(
        self,
        aabb_min: Sequence[float] | Tensor = (-1.0, -1.0, -1.0),
        aabb_max: Sequence[float] | Tensor = (1.0, 1.0, 1.0),
        resolution: int = 64,
        ema_decay: float = 0.95,
        threshold: float = 0.01,
        warmup_steps: int = 256,
    ) -> None:
        super().__init__()
        lo = torch.as_tensor(aabb_min, dtype=torch.float32).reshape(3).clone()
        hi = torch.as_tensor(aabb_max, dtype=torch.float32).reshape(3).clone()
        if not bool((hi > lo).all()):
            raise ValueError(f"aabb_max {hi.tolist()} must exceed aabb_min {lo.tolist()} on every axis")
        if int(resolution) < 1:
            raise ValueError(f"resolution must be >= 1, got {resolution}")
        if not 0.0 <= ema_decay <= 1.0:
            raise ValueError(f"ema_decay must be in [0, 1], got {ema_decay}")
        self.resolution = int(resolution)
        self.ema_decay = float(ema_decay)
        self.threshold = float(threshold)
        self.warmup_steps = int(warmup_steps)
        res = self.resolution
        self.register_buffer("aabb_min", lo)
        self.register_buffer("aabb_max", hi)
        self.register_buffer("density_ema", torch.zeros(res, res, res, dtype=torch.float32))
        # register_buffer refuses a name that is also a method; write the buffer dict directly
        # so "occupied" is the state-dict key while occupied(points) stays the lookup method.
        self._buffers["occupied"] = torch.zeros(res, res, res, dtype=torch.bool)
        self.register_buffer("prior", torch.ones(res, res, res, dtype=torch.bool))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints from before the prior existed: every cell may hold something
        if prefix + "occupied" in state_dict and prefix + "prior" not in state_dict:
            state_dict[prefix + "prior"] = torch.ones_like(state_dict[prefix + "occupied"])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ properties
    @property
    def binaries(self) -> Tensor:
        """The ``occupied`` buffer ``(res, res, res)`` bool (the live tensor, not a copy)."""
        return self._buffers["occupied"]

    @property
    def cell_size(self) -> Tensor:
        """``(3,)`` edge lengths of one cell."""
        return (self.aabb_max - self.aabb_min) / self.resolution

    @property
    def num_cells(self) -> int:
        return self.resolution**3

    def extra_repr(self) -> str:
        return (
            f"resolution={self.resolution}, aabb_min={self.aabb_min.tolist()}, aabb_max={self.aabb_max.tolist()}, "
            f"ema_decay={self.ema_decay}, threshold={self.threshold}, warmup_steps={self.warmup_steps}"
        )

    # ------------------------------------------------------------------ geometry helpers
    def _cell_coords(self, flat: Tensor) -> Tensor:
        """Flat cell ids ``(N,)`` -> integer coordinates ``(N, 3)`` (i, j, k)."""
        res = self.resolution
        return torch.stack((flat // (res * res), (flat // res) % res, flat % res), dim=-1)

    def cell_centers(self) -> Tensor:
        """World centres of all cells, ``(res, res, res, 3)`` indexed ``[i, j, k]``."""
        idx = torch.arange(self.resolution, device=self.aabb_min.device, dtype=torch.float32) + 0.5
        grid = torch.stack(torch.meshgrid(idx, idx, idx, indexing="ij"), dim=-1)
        return self.aabb_min + grid * self.cell_size

    def _flat_index(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest-cell flat ids and an inside-box mask for ``points (..., 3)``.

        The box is closed: points on ``aabb_max`` belong to the last cell. NaN points are outside.
        """
        lo = self.aabb_min.to(points.dtype)
        hi = self.aabb_max.to(points.dtype)
        inside = ((points >= lo) & (points <= hi)).all(dim=-1)
        res = self.resolution
        ijk = torch.floor((points - lo) / (hi - lo) * res)
        # nan_to_num: NaN -> 0 keeps the cast to long defined; such points are already outside.
        ijk = torch.nan_to_num(ijk, nan=0.0).clamp(0, res - 1).long()
        flat = (ijk[..., 0] * res + ijk[..., 1]) * res + ijk[..., 2]
        return flat, inside

    # ------------------------------------------------------------------ queries
    def occupied(self, points: Tensor) -> Tensor:  # type: ignore[override]
        """Nearest-cell (no interpolation) occupancy of ``points (..., 3)`` -> bool ``(...)``.

        Points outside the box (or NaN) are ``False``.
        """
        flat, inside = self._flat_index(points)
        return self.binaries.reshape(-1)[flat] & inside

    def occupied_box(self, pad_cells: float = 0.5) -> tuple[Tensor, Tensor] | None:
        """The box of the occupied cells, grown by ``pad_cells`` cells on every side (and kept inside
        the grid's box): ``(lo (3,), hi (3,))``, or ``None`` when no cell is occupied.

        Every point that :meth:`occupied` calls occupied lies inside it; the padding covers the rounding
        of a point computed elsewhere (``o + t d``) that sits on the border of an occupied cell."""
        # every march asks; the grid changes every few steps
        return self._cached("occupied_box", (pad_cells,), (self.binaries, self.aabb_min, self.aabb_max),
                            lambda: box_of_cells(self.binaries, self.aabb_min, self.aabb_max, pad_cells))

    def _cached(self, name: str, args: tuple, tensors: tuple[Tensor, ...], compute: Callable[[], object]):
        # compute() again only when args or one of the tensors changed: an in-place write bumps a tensor's
        # version, a load with assign=True gives a new tensor
        key = args + tuple((id(t), t._version) for t in tensors)
        cache = self.__dict__.setdefault("_derived_cache", {})
        if name not in cache or cache[name][0] != key:
            cache[name] = (key, compute())
        return cache[name][1]

    def fraction_occupied(self) -> float:
        """Fraction of cells currently occupied, in ``[0, 1]``."""
        return float(self.binaries.float().mean().item())

    def prior_fraction(self) -> float:
        """Fraction of the box's cells that :attr:`prior` allows, in ``[0, 1]``."""
        return float(self.prior.float().mean().item())

    @torch.no_grad()
    def random_points_in_prior(self, count: int, generator: torch.Generator | None = None) -> Tensor:
        """``count`` points ``(count, 3)`` uniform over the cells that :attr:`prior` allows (cells drawn with
        replacement, a uniform point in each): the volume where the field is ever evaluated."""
        cells = self._cached("prior_cells", (), (self.prior,), lambda: self.prior.reshape(-1).nonzero().squeeze(-1))
        if cells.numel() == 0:
            raise ValueError("the occupancy prior allows no cell: there is nowhere to draw points")
        device = self.aabb_min.device
        pick = torch.randint(0, cells.numel(), (count,), generator=generator).to(device)
        jitter = rand((count, 3), generator, device)
        return self.aabb_min + (self._cell_coords(cells[pick]).float() + jitter) * self.cell_size

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def restrict(self, cells: Tensor) -> None:
        """Narrow :attr:`prior` to ``cells (res, res, res)`` bool (``True``: may hold something); the
        occupied cells outside it are emptied at once."""
        if tuple(cells.shape) != (self.resolution,) * 3:
            raise ValueError(f"cells must be {(self.resolution,) * 3}, got {tuple(cells.shape)}")
        self.prior.logical_and_(cells.to(device=self.prior.device, dtype=torch.bool))
        self.binaries.logical_and_(self.prior)
        self.density_ema.masked_fill_(~self.prior, 0.0)

    @torch.no_grad()
    def update(
        self,
        density_fn: DensityFn,
        step: int,
        generator: torch.Generator | None = None,
        update_every: int = 16,
    ) -> None:
        """EMA update from ``density_fn(points (N, 3)) -> sigma (N,)``; no-op unless ``step % update_every == 0``.

        See the module docstring for the exact rule. ``density_fn`` receives float32 points on
        the grid's device and may return ``(N,)`` or ``(N, 1)`` of any float dtype.
        """
        if update_every < 1:
            raise ValueError(f"update_every must be >= 1, got {update_every}")
        if step % update_every != 0:
            return
        device = self.density_ema.device
        ema = self.density_ema.view(-1)
        n = self.num_cells
        prior = self.prior.reshape(-1)
        full = bool(prior.all())
        if step < self.warmup_steps:
            cells = torch.arange(n, device=device) if full else prior.nonzero().squeeze(-1)
        else:
            # Boolean union: no duplicate ids, so the indexed write below is deterministic.
            chosen = self.binaries.reshape(-1).clone()
            chosen[randperm(n, generator, device)[: n // 4]] = True
            cells = (chosen if full else chosen & prior).nonzero().squeeze(-1)
        if cells.numel() == 0:
            return
        jitter = rand((cells.numel(), 3), generator, device)
        points = self.aabb_min + (self._cell_coords(cells).float() + jitter) * self.cell_size

        sigma = torch.empty(cells.numel(), dtype=torch.float32, device=device)
        for start in range(0, cells.numel(), self.chunk_size):
            chunk = points[start : start + self.chunk_size]
            out = density_fn(chunk)
            sigma[start : start + chunk.shape[0]] = out.reshape(chunk.shape[0]).to(torch.float32)
        sigma = torch.nan_to_num(sigma, nan=0.0)

        ema[cells] = torch.maximum(ema[cells] * self.ema_decay, sigma)
        thre = torch.clamp(ema.mean() if full else ema[prior].mean(), max=self.threshold)
        self.binaries.copy_(self.density_ema > thre)
        if self.dilation > 0:
            self.dilate(self.dilation)
            if not full:
                self.binaries.logical_and_(self.prior)

    @torch.no_grad()
    def dilate(self, cells: int = 1) -> None:
        """Binary dilation of ``occupied`` in place by ``cells`` (26-neighbourhood, a cube of side ``2 cells + 1``).

        Lasts until the next :meth:`update` recomputes the grid; set :attr:`dilation` to dilate after every update.
        """
        if cells <= 0:
            return
        k = 2 * int(cells) + 1
        grid = self.binaries.float()[None, None]
        self.binaries.copy_(F.max_pool3d(grid, kernel_size=k, stride=1, padding=int(cells))[0, 0] > 0)

    # ------------------------------------------------------------------ marching
    @torch.no_grad()
    def march(
        self,
        origins: Tensor,
        directions: Tensor,
        near: Tensor,
        far: Tensor,
        step_size: float,
        max_samples: int | None = None,
        stratified: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Uniform samples along rays with a skip mask from the grid (dense output).

        Per ray, the marched segment is ``[t0, t1] = [max(near, t_enter), min(far, t_exit)]``
        with ``t_enter, t_exit`` the box intersection; a ray misses when ``t1 <= t0``. Samples are
        ``t_k = t0 + (k + u) * step_size`` for ``k = 0..S-1`` with ``u = 0.5`` (interval
        midpoints) or, if ``stratified``, one ``u ~ U[0, 1)`` per ray (so spacing stays exactly
        ``step_size``). ``S = max(1, ceil(max over hit rays of (t1 - t0) / step_size))``, capped
        at ``max_samples`` (a cap truncates long rays: their far end is not sampled).

        Args:
            origins, directions: ``(R, 3)`` (any leading shape ``(...)``); ``t`` is in units of
                the direction length (unit directions: distance).
            near, far: ``(R,)`` ray bounds (e.g. ``RayBundle.near/far``).
            step_size: marching step, same units as ``t``.
            max_samples: optional cap on ``S``.
            stratified: per-ray random offset (training) instead of midpoints (eval).
            generator: randomness for ``stratified``.

        Returns:
            ``t (R, S)`` float, increasing and finite on every ray (missed rays included), and
            ``mask (R, S)`` bool, ``True`` = skip: the ray misses the box, ``t_k > t1`` (beyond
            ``far`` or the box exit), or the sample's cell is unoccupied. Not differentiable
            (computed under ``no_grad``); build points as ``origins + t * directions`` outside.
        """
        lead = origins.shape[:-1]
        o = origins.reshape(-1, 3)
        d = directions.reshape(-1, 3)
        t0, t1, hit, _, num, u = self.march_segments(o, d, near.reshape(-1), far.reshape(-1), step_size,
                                                    max_samples, stratified, generator)
        k = torch.arange(num, dtype=o.dtype, device=o.device)
        t = t0[:, None] + (k[None, :] + u[:, None]) * step_size

        valid = hit[:, None] & (t <= t1[:, None])
        points = o[:, None, :] + t[..., None] * d[:, None, :]
        keep = valid & self.occupied(points)
        return t.reshape(*lead, num), (~keep).reshape(*lead, num)

    @torch.no_grad()
    def march_segments(self, o: Tensor, d: Tensor, near: Tensor, far: Tensor, step_size: float,
                       max_samples: int | None = None, stratified: bool = False,
                       generator: torch.Generator | None = None
                       ) -> tuple[Tensor, Tensor, Tensor, Tensor, int, Tensor]:
        """The per-ray quantities of :meth:`march`, shared with the packed marcher so that both
        take exactly the same samples: ``o, d (R, 3)``, ``near, far (R,)`` -> ``t0, t1 (R,)``,
        ``hit (R,)`` bool, ``extent (R,)`` (0 on misses), the column count ``S`` and the offsets
        ``u (R,)``."""
        if not step_size > 0:
            raise ValueError(f"step_size must be positive, got {step_size}")
        if max_samples is not None and max_samples < 1:
            raise ValueError(f"max_samples must be >= 1, got {max_samples}")
        near = near.to(o.dtype)
        far = far.to(o.dtype)
        t_enter, t_exit, hit = intersect_aabb(o, d, self.aabb_min.to(o.dtype), self.aabb_max.to(o.dtype))
        t0 = torch.maximum(near, t_enter)
        t1 = torch.minimum(far, t_exit)
        hit = hit & (t1 > t0)
        t0 = torch.where(hit, t0, near)  # finite start for misses, so t stays finite and sorted
        extent = torch.where(hit, t1 - t0, torch.zeros_like(t0))
        num = max(1, math.ceil(float(extent.max().item()) / step_size)) if extent.numel() else 1
        if max_samples is not None:
            num = min(num, int(max_samples))
        if stratified:
            u = rand((o.shape[0], 1), generator, o.device).to(o.dtype)[:, 0]
        else:
            u = torch.full((o.shape[0],), 0.5, dtype=o.dtype, device=o.device)
        return t0, t1, hit, extent, num, u

    @staticmethod
    def samples_per_ray(mask: Tensor) -> Tensor:
        """Kept (unmasked) samples per ray: ``mask (..., S)`` bool -> ``(...)`` int64."""
        return (~mask).sum(dim=-1)

    @staticmethod
    def sample_stats(mask: Tensor) -> dict[str, float]:
        """Summary of a march mask ``(R, S)``: kept samples in total, per ray (mean, max) and the kept fraction of ``R * S``."""
        counts = (~mask).sum(dim=-1).float()
        total = float(counts.sum().item())
        return {
            "kept": total,
            "mean_per_ray": float(counts.mean().item()) if counts.numel() else 0.0,
            "max_per_ray": float(counts.max().item()) if counts.numel() else 0.0,
            "kept_fraction": total / max(1, mask.numel()),
        }
