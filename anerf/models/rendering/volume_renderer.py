"""Rays in, pixels out: a sampler places samples, the field is evaluated through a callback, the
compositor turns them into pixels (nerfstudio's sampler / field / renderer split, nerfacc's
``sampling`` + ``rendering``).

:class:`VolumeRenderer` composes

* a **sampler** (:mod:`anerf.models.rendering.samplers`): :class:`~anerf.models.rendering.samplers.StratifiedSampler`,
  :class:`~anerf.models.rendering.samplers.OccupancySampler` (padded, ``skip`` mask) or
  :class:`~anerf.models.rendering.samplers.PackedOccupancySampler` (flat samples + ray indices);
* optionally an **importance** pass, :class:`~anerf.models.rendering.samplers.PDFSampler` (NeRF's fine pass on
  the coarse weights, with an optional separate fine field);
* the **field** as ``rgb_sigma_fn(points, dirs, ray_indices) -> (sigma, rgb)``: padded samples come
  as ``points (R, S, 3)``, ``dirs (R, 1, 3)``, ``ray_indices (R, 1)``; packed ones as ``(N, 3)``,
  ``(N, 3)``, ``(N,)``; ``ray_indices`` index the rays given to :meth:`VolumeRenderer.render`, so
  per-ray data (latent codes) is looked up by the callback (:func:`conditional_field` builds one for a
  field that takes ``z_shape`` / ``z_app``). Any field (MLP, grids, tri-planes, voxels) plugs in;
* the **compositor**: :func:`~anerf.models.rendering.compositing.composite` (padded) or
  :func:`~anerf.models.rendering.packed.composite_packed` (packed). At inference (``training=False``,
  ``early_stop_eps > 0``) marched samples are evaluated ``segment`` steps at a time and a ray stops
  once its transmittance is below ``early_stop_eps`` (early ray termination).

:class:`RenderSettings` describes a renderer by its settings (what configs and checkpoints carry);
:meth:`VolumeRenderer.from_settings` composes the one it describes, and :func:`render_rays` /
:func:`render_rays_chunked` are that composition applied to a field in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from anerf.geometry.rays import RayBundle
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.packed import PackedSamples, composite_packed, segment_cumsum
from anerf.models.rendering.compositing import composite
from anerf.models.rendering.samplers import (OccupancySampler, PackedOccupancySampler, PDFSampler, RaySamples, Sampler,
                                   StratifiedSampler)

__all__ = ["RenderSettings", "RGBSigmaFn", "VolumeRenderer", "conditional_field", "render_rays",
           "render_rays_chunked"]

#: ``(points, dirs, ray_indices) -> (sigma, rgb)``; shapes in the module docstring
RGBSigmaFn = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]


@dataclass
class RenderSettings:
    """How rays are sampled and composited (composed by :meth:`VolumeRenderer.from_settings`).

    Attributes:
        num_samples: stratified samples per ray (coarse pass).
        num_importance: extra hierarchical samples per ray (0: no fine pass).
        perturb: jitter sample positions (training); ``False`` gives deterministic positions.
        occupancy: march with the occupancy grid instead of stratified sampling.
        step_size: marching step in world units (occupancy mode).
        early_stop_eps: at inference, stop a ray once its transmittance is below this.
        segment: samples per segment between early-termination checks.
        train_stop_eps: while training packed samples, drop those behind a transmittance below this (0: keep
            all), found by a no-grad density prepass whose lookups the gradient pass reuses (fields with
            ``prepass``, as :class:`~anerf.models.fields.grid_field.GridField`).
        last_delta: length of the last interval for unbounded rays (NDC); bounded rays end at far.
        unbounded: treat ``far`` as infinity (NDC, LLFF): the last interval is ``last_delta``.
        packed: occupancy mode only: packed samples (flat + ray indices) instead of padded ``(R, S)``.
    """

    num_samples: int = 64
    num_importance: int = 0
    perturb: bool = True
    occupancy: bool = False
    step_size: float = 0.01
    early_stop_eps: float = 1e-4
    segment: int = 32
    train_stop_eps: float = 0.0
    last_delta: float = 1e10
    unbounded: bool = False
    packed: bool = False


def conditional_field(field, z_shape: Tensor | None = None, z_app: Tensor | None = None) -> RGBSigmaFn:
    """The ``rgb_sigma_fn`` of a field ``(x, d, z_shape=, z_app=) -> (sigma, rgb)`` with per-ray codes
    ``(R, D)`` (or ``None``): each sample gets the codes of its ray. Outputs in float32 at least.

    For a field with ``prepass`` / ``forward_from_prepass`` (:class:`~anerf.models.fields.grid_field.GridField`)
    the callback has them too (``fn.prepass(points, ray_indices)``, ``fn.finish(cache, keep, dirs,
    ray_indices)``), so a renderer can drop occluded samples before it evaluates with gradients."""
    return _FieldFn(field, z_shape, z_app)


class _FieldFn:
    def __init__(self, field, z_shape: Tensor | None, z_app: Tensor | None) -> None:
        self.field, self.z_shape, self.z_app = field, z_shape, z_app
        if not hasattr(field, "prepass"):
            self.prepass = None

    def _codes(self, z: Tensor | None, ray_indices: Tensor) -> Tensor | None:
        return None if z is None else z[ray_indices]

    def __call__(self, points: Tensor, dirs: Tensor, ray_indices: Tensor) -> tuple[Tensor, Tensor]:
        sigma, rgb = self.field(points, dirs, z_shape=self._codes(self.z_shape, ray_indices),
                                z_app=self._codes(self.z_app, ray_indices))
        return sigma.float(), rgb.float()

    def prepass(self, points: Tensor, ray_indices: Tensor) -> tuple[Tensor, object]:
        """No-grad densities ``(N,)`` of packed ``points (N, 3)`` and the field's cache for :meth:`finish`."""
        sigma, cache = self.field.prepass(points, z_shape=self._codes(self.z_shape, ray_indices))
        return sigma.float(), cache

    def finish(self, cache, keep: Tensor, dirs: Tensor, ray_indices: Tensor) -> tuple[Tensor, Tensor]:
        """``(sigma, rgb)`` with gradients of the prepass points where ``keep (N,)``; ``dirs``, ``ray_indices``
        of the kept points."""
        sigma, rgb = self.field.forward_from_prepass(cache, keep, dirs, z_shape=self._codes(self.z_shape, ray_indices),
                                                     z_app=self._codes(self.z_app, ray_indices))
        return sigma.float(), rgb.float()


def _shifted(fn: RGBSigmaFn, offset: int) -> RGBSigmaFn:
    """``fn`` seen from a chunk of rays starting at ``offset``."""
    return lambda points, dirs, ray_indices: fn(points, dirs, ray_indices + offset)


class VolumeRenderer:
    """``sampler`` (+ ``importance``) -> ``rgb_sigma_fn`` -> compositor; see the module docstring.

    Args:
        sampler: a :class:`~anerf.models.rendering.samplers.Sampler`.
        importance: a :class:`~anerf.models.rendering.samplers.PDFSampler` for a fine pass on the weights of
            the first (padded samples without ``skip`` only), or ``None``.
        early_stop_eps, segment: early ray termination of marched samples at inference.
        train_stop_eps: early ray termination of packed samples while training (:class:`RenderSettings`).
    """

    def __init__(self, sampler: Sampler, importance: PDFSampler | None = None, *, early_stop_eps: float = 1e-4,
                 segment: int = 32, train_stop_eps: float = 0.0) -> None:
        if importance is not None and not isinstance(sampler, StratifiedSampler):
            raise ValueError("VolumeRenderer: the importance pass refines stratified samples only")
        self.sampler, self.importance = sampler, importance
        self.early_stop_eps, self.segment = float(early_stop_eps), int(segment)
        if not 0.0 <= train_stop_eps < 1.0:
            raise ValueError(f"train_stop_eps must be in [0, 1), got {train_stop_eps}")
        self.train_stop_eps = float(train_stop_eps)

    @classmethod
    def from_settings(cls, settings: RenderSettings, occupancy: OccupancyGrid | None = None) -> "VolumeRenderer":
        """The renderer ``settings`` describe (``occupancy``: the grid of ``settings.occupancy``)."""
        stop = dict(early_stop_eps=settings.early_stop_eps, segment=settings.segment,
                    train_stop_eps=settings.train_stop_eps)
        if settings.occupancy:
            if occupancy is None:
                raise ValueError("settings.occupancy needs an OccupancyGrid")
            kind = PackedOccupancySampler if settings.packed else OccupancySampler
            return cls(kind(occupancy, settings.step_size, settings.perturb), **stop)
        bounds = dict(unbounded=settings.unbounded, last_delta=settings.last_delta)
        sampler = StratifiedSampler(settings.num_samples, settings.perturb, **bounds)
        importance = (PDFSampler(settings.num_importance, settings.perturb, **bounds)
                      if settings.num_importance > 0 else None)
        return cls(sampler, importance, **stop)

    # ------------------------------------------------------------------ one batch
    def render(self, rays: RayBundle, rgb_sigma_fn: RGBSigmaFn, *, background: Tensor | None = None,
               generator: torch.Generator | None = None, training: bool = True,
               fine_rgb_sigma_fn: RGBSigmaFn | None = None) -> dict[str, Tensor]:
        """Render ``rays``.

        Args:
            rays: :class:`~anerf.geometry.rays.RayBundle` (unit directions for metric depth; NDC ones are not).
            rgb_sigma_fn: the field, see the module docstring.
            background: ``(3,)`` or ``(R, 3)`` composited behind, or ``None``.
            generator: randomness of sample jitter.
            training: early termination only when ``False``.
            fine_rgb_sigma_fn: the field of the importance pass (default: ``rgb_sigma_fn``).

        Returns:
            ``rgb (R, 3)``, ``depth (R,)`` (expected t), ``depth_median (R,)``, ``opacity (R,)``,
            ``weights``, ``samples_evaluated`` (float64 scalar, field evaluations); with an importance
            pass also ``rgb_coarse`` / ``opacity_coarse``. Packed samples give ``weights (N,)`` with
            ``ray_indices (N,)`` and ``t (N,)``.
        """
        samples = self.sampler.sample(rays, generator)
        if isinstance(samples, PackedSamples):
            return self._render_packed(rays, samples, rgb_sigma_fn, background, training)
        coarse = self._render_padded(rays, samples, rgb_sigma_fn, background, training)
        if self.importance is None:
            return coarse
        fine_samples = self.importance.resample(rays, samples, coarse["weights"], generator)
        fine = self._render_padded(rays, fine_samples, fine_rgb_sigma_fn or rgb_sigma_fn, background, training)
        fine["rgb_coarse"] = coarse["rgb"]
        fine["opacity_coarse"] = coarse["opacity"]
        fine["samples_evaluated"] = fine["samples_evaluated"] + coarse["samples_evaluated"]
        return fine

    def render_chunked(self, rays: RayBundle, rgb_sigma_fn: RGBSigmaFn, chunk: int = 8192, *,
                       background: Tensor | None = None, **kwargs) -> dict[str, Tensor]:
        """:meth:`render` over ``chunk`` rays at a time (fixed memory), per-ray outputs (rgb, depth,
        depth_median, opacity) concatenated, ``samples_evaluated`` summed. A per-ray ``background
        (R, 3)`` is split with the rays; the callbacks see the indices of the whole batch."""
        keys = ("rgb", "depth", "depth_median", "opacity")
        parts: dict[str, list[Tensor]] = {k: [] for k in keys}
        evaluated = torch.zeros((), dtype=torch.float64)
        r = len(rays)
        fine = kwargs.pop("fine_rgb_sigma_fn", None)
        for start in range(0, r, chunk):
            sl = slice(start, min(r, start + chunk))
            bg = background[sl] if isinstance(background, Tensor) and background.dim() >= 2 and \
                background.shape[0] == r else background
            out = self.render(rays[sl], _shifted(rgb_sigma_fn, start), background=bg,
                              fine_rgb_sigma_fn=None if fine is None else _shifted(fine, start), **kwargs)
            for k in keys:
                parts[k].append(out[k])
            evaluated = evaluated + out["samples_evaluated"]
        result = {k: torch.cat(v) for k, v in parts.items()}
        result["samples_evaluated"] = evaluated
        return result

    # ------------------------------------------------------------------ compositing
    def _early_stop(self, training: bool) -> bool:
        return not training and self.early_stop_eps > 0

    def _render_padded(self, rays: RayBundle, samples: RaySamples, fn: RGBSigmaFn, background, training
                       ) -> dict[str, Tensor]:
        o, d, t = rays.origins, rays.directions, samples.t
        if samples.skip is None:  # every slot is a sample: one field call
            pts = o[:, None, :] + t[..., None] * d[:, None, :]
            index = torch.arange(t.shape[0], device=t.device)[:, None]
            sigma, rgb = fn(pts, d[:, None, :], index)
            out = composite(sigma, rgb, t, samples.deltas, background=background)
            out["samples_evaluated"] = torch.tensor(t.numel(), dtype=torch.float64)
            return out
        skip, deltas = samples.skip, samples.deltas
        r, s = t.shape
        sigma = torch.zeros(r, s, dtype=torch.float32, device=t.device)
        rgb = torch.zeros(r, s, 3, dtype=torch.float32, device=t.device)
        evaluated = 0
        # inference: march segment by segment and drop rays that are already opaque
        segment = max(1, self.segment) if self._early_stop(training) else s
        log_t = torch.zeros(r, dtype=torch.float32, device=t.device)  # log transmittance so far
        for start in range(0, s, segment):
            stop = min(s, start + segment)
            todo = ~skip[:, start:stop]
            if self._early_stop(training):
                todo &= (log_t > torch.log(torch.tensor(self.early_stop_eps)))[:, None]
            ray_idx, local = todo.nonzero(as_tuple=True)
            if ray_idx.numel():
                tt = t[ray_idx, start + local]
                pts = o[ray_idx] + tt[:, None] * d[ray_idx]
                sg, cl = fn(pts, d[ray_idx], ray_idx)
                # index_put (not in-place slicing of a view) keeps autograd through the scatter
                sigma = sigma.index_put((ray_idx, start + local), sg)
                rgb = rgb.index_put((ray_idx, start + local), cl)
                evaluated += ray_idx.numel()
            log_t = log_t - (sigma[:, start:stop] * deltas[:, start:stop]).sum(1).detach()
        not_evaluated = sigma == 0
        out = composite(sigma, rgb, t, deltas, background=background, mask=skip & not_evaluated)
        out["samples_evaluated"] = torch.tensor(float(evaluated), dtype=torch.float64)
        return out

    def _render_packed(self, rays: RayBundle, samples: PackedSamples, fn: RGBSigmaFn, background, training
                       ) -> dict[str, Tensor]:
        o, d = rays.origins, rays.directions
        r = len(rays)

        def evaluate(s: PackedSamples) -> tuple[Tensor, Tensor]:
            ray = s.ray_indices
            sg, cl = fn(o[ray] + s.t[:, None].to(o.dtype) * d[ray], d[ray], ray)
            return sg.reshape(-1), cl.reshape(-1, 3)

        evaluated = None  # field evaluations: the samples composited, unless a prepass saw more
        if training and self.train_stop_eps > 0 and getattr(fn, "prepass", None) is not None and len(samples):
            # densities without gradients first; only the samples a ray still sees get the gradient pass
            # (nerfacc's training-time termination; the prepass's grid lookups are reused, not repeated)
            ray = samples.ray_indices
            sigma0, cache = fn.prepass(o[ray] + samples.t[:, None].to(o.dtype) * d[ray], ray)
            optical = segment_cumsum((sigma0 * samples.deltas).float(), ray, r, exclusive=True)
            keep = optical < -math.log(self.train_stop_eps)  # T before the sample > eps (NaN: dropped)
            used = samples.select(keep)
            sigma, rgb = fn.finish(cache, keep, d[used.ray_indices], used.ray_indices)
            sigma, rgb = sigma.reshape(-1), rgb.reshape(-1, 3)
            evaluated = len(samples)  # every sample passed the prepass's lookups
        elif not self._early_stop(training):
            sigma, rgb = evaluate(samples)
            used = samples
        else:
            segment = max(1, self.segment)
            log_eps = float(torch.log(torch.tensor(self.early_stop_eps)))
            log_t = torch.zeros(r, dtype=torch.float32, device=o.device)
            last_step = int(samples.steps.max().item()) if len(samples) else -1
            parts: list[tuple[PackedSamples, Tensor, Tensor]] = []
            for start in range(0, last_step + 1, segment):
                in_seg = (samples.steps >= start) & (samples.steps < start + segment)
                todo = samples.select(in_seg & (log_t > log_eps)[samples.ray_indices])
                if len(todo) == 0:
                    continue
                sg, cl = evaluate(todo)
                parts.append((todo, sg, cl))
                log_t = log_t - torch.zeros_like(log_t).index_add(0, todo.ray_indices, (sg * todo.deltas).detach())
            if parts:
                ray = torch.cat([p[0].ray_indices for p in parts])
                order = torch.argsort(ray, stable=True)  # segments came in step order: stable keeps t sorted per ray
                used = PackedSamples(ray[order], torch.cat([p[0].t for p in parts])[order],
                                     torch.cat([p[0].deltas for p in parts])[order],
                                     torch.cat([p[0].steps for p in parts])[order], r)
                sigma = torch.cat([p[1] for p in parts])[order]
                rgb = torch.cat([p[2] for p in parts])[order]
            else:
                used = samples.select(torch.zeros(len(samples), dtype=torch.bool, device=o.device))
                sigma = torch.zeros(0, device=o.device)
                rgb = torch.zeros(0, 3, device=o.device)
        out = composite_packed(sigma, rgb, used.t, used.deltas, used.ray_indices, r, background=background)
        out["ray_indices"] = used.ray_indices
        out["t"] = used.t
        out["deltas"] = used.deltas
        out["samples_evaluated"] = torch.tensor(float(len(used) if evaluated is None else evaluated), dtype=torch.float64)
        return out


def render_rays(field, origins: Tensor, directions: Tensor, near: Tensor, far: Tensor, settings: RenderSettings, *,
                fine_field=None, occupancy: OccupancyGrid | None = None, background: Tensor | None = None,
                z_shape: Tensor | None = None, z_app: Tensor | None = None,
                generator: torch.Generator | None = None, training: bool = True) -> dict[str, Tensor]:
    """The renderer of ``settings`` applied to ``field`` ``(x, d, z_shape=, z_app=) -> (sigma, rgb)``
    with per-ray codes ``z_shape`` / ``z_app`` ``(R, D)``; outputs as :meth:`VolumeRenderer.render`."""
    renderer = VolumeRenderer.from_settings(settings, occupancy)
    return renderer.render(RayBundle(origins, directions, near=near, far=far), conditional_field(field, z_shape, z_app),
                           fine_rgb_sigma_fn=None if fine_field is None else conditional_field(fine_field, z_shape, z_app),
                           background=background, generator=generator, training=training)


def render_rays_chunked(field, origins, directions, near, far, settings: RenderSettings, chunk: int = 8192, *,
                        fine_field=None, occupancy: OccupancyGrid | None = None, background: Tensor | None = None,
                        z_shape: Tensor | None = None, z_app: Tensor | None = None,
                        generator: torch.Generator | None = None, training: bool = True) -> dict[str, Tensor]:
    """:func:`render_rays` over ``chunk`` rays at a time (:meth:`VolumeRenderer.render_chunked`)."""
    renderer = VolumeRenderer.from_settings(settings, occupancy)
    return renderer.render_chunked(RayBundle(origins, directions, near=near, far=far), conditional_field(field, z_shape, z_app),
                                   chunk, background=background, generator=generator, training=training,
                                   fine_rgb_sigma_fn=None if fine_field is None
                                   else conditional_field(fine_field, z_shape, z_app))
