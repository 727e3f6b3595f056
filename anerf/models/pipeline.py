"""Rays in, pixels out: sampler -> field -> volume renderer, in chunks.

Three ways to place samples along a ray (nerfstudio's sampler / field / renderer split):

* **stratified** ``num_samples`` in ``[near, far]`` (NeRF's coarse pass),
* plus **hierarchical** ``num_importance`` samples drawn from the coarse weights (NeRF's fine
  pass; an optional separate fine field as in the paper),
* or **occupancy marching**: uniform steps of ``step_size`` through the scene box where an
  :class:`~anerf.models.occupancy.OccupancyGrid` says "occupied"; the field is evaluated only
  at those samples (the dense ``(R, S)`` tensors carry a skip mask), and at inference rays stop
  once their transmittance drops below ``early_stop_eps`` (early ray termination). With
  ``packed=True`` the same samples travel flat with their ray indices
  (:mod:`anerf.models.packed`): nothing is padded to the longest ray.

Latent codes (for the generator) are per ray, ``(R, D)``, and follow the samples they belong to.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from anerf.models.packed import render_rays_packed
from anerf.models.renderer import composite, deltas_from_t
from anerf.models.sampling import sample_edges, sample_pdf, stratified_samples

__all__ = ["RenderSettings", "render_rays", "render_rays_chunked"]


@dataclass
class RenderSettings:
    """How rays are sampled and composited.

    Attributes:
        num_samples: stratified samples per ray (coarse pass).
        num_importance: extra hierarchical samples per ray (0: no fine pass).
        perturb: jitter sample positions (training); ``False`` gives deterministic positions.
        occupancy: march with the occupancy grid instead of stratified sampling.
        step_size: marching step in world units (occupancy mode).
        early_stop_eps: at inference, stop a ray once its transmittance is below this.
        segment: samples per segment between early-termination checks.
        last_delta: length of the last interval for unbounded rays (NDC); bounded rays end at far.
        unbounded: treat ``far`` as infinity (NDC, LLFF): the last interval is ``last_delta``.
        packed: occupancy mode only: packed samples (flat + ray indices,
            :func:`~anerf.models.packed.render_rays_packed`) instead of padded ``(R, S)`` tensors.
    """

    num_samples: int = 64
    num_importance: int = 0
    perturb: bool = True
    occupancy: bool = False
    step_size: float = 0.01
    early_stop_eps: float = 1e-4
    segment: int = 32
    last_delta: float = 1e10
    unbounded: bool = False
    packed: bool = False


def _per_ray(z: torch.Tensor | None) -> torch.Tensor | None:
    """Per-ray ``(R, D)`` -> ``(R, 1, D)``: the field broadcasts it over the samples of each ray."""
    return None if z is None else z[:, None, :]


def _evaluate(field, points, dirs, z_shape, z_app):
    sigma, rgb = field(points, dirs, z_shape=z_shape, z_app=z_app)
    return sigma.float(), rgb.float()


def _stratified_pass(field, origins, directions, near, far, t, settings, background, z_shape, z_app):
    pts = origins[:, None, :] + t[..., None] * directions[:, None, :]
    sigma, rgb = _evaluate(field, pts, directions[:, None, :], _per_ray(z_shape), _per_ray(z_app))
    deltas = deltas_from_t(t, None if settings.unbounded else far, last=settings.last_delta)
    out = composite(sigma, rgb, t, deltas, background=background)
    out["samples_evaluated"] = torch.tensor(t.numel(), dtype=torch.float64)
    return out


def _occupancy_pass(field, origins, directions, near, far, settings, occupancy, background, z_shape, z_app,
                    generator, training):
    t, skip = occupancy.march(origins, directions, near, far, settings.step_size, stratified=settings.perturb,
                              generator=generator)
    r, s = t.shape
    sigma = torch.zeros(r, s, dtype=torch.float32, device=t.device)
    rgb = torch.zeros(r, s, 3, dtype=torch.float32, device=t.device)
    deltas = torch.full_like(t, settings.step_size)
    evaluated = 0
    # inference: march segment by segment and drop rays that are already opaque
    segment = s if training or settings.early_stop_eps <= 0 else max(1, settings.segment)
    log_t = torch.zeros(r, dtype=torch.float32, device=t.device)  # log transmittance so far
    for start in range(0, s, segment):
        stop = min(s, start + segment)
        todo = ~skip[:, start:stop]
        if not training and settings.early_stop_eps > 0:
            todo &= (log_t > torch.log(torch.tensor(settings.early_stop_eps)))[:, None]
        ray_idx, local = todo.nonzero(as_tuple=True)
        if ray_idx.numel():
            tt = t[ray_idx, start + local]
            pts = origins[ray_idx] + tt[:, None] * directions[ray_idx]
            sg, cl = _evaluate(field, pts, directions[ray_idx], None if z_shape is None else z_shape[ray_idx],
                               None if z_app is None else z_app[ray_idx])
            # index_put (not in-place slicing of a view) keeps autograd through the scatter
            sigma = sigma.index_put((ray_idx, start + local), sg)
            rgb = rgb.index_put((ray_idx, start + local), cl)
            evaluated += ray_idx.numel()
        log_t = log_t - (sigma[:, start:stop] * deltas[:, start:stop]).sum(1).detach()
    not_evaluated = sigma == 0
    out = composite(sigma, rgb, t, deltas, background=background, mask=skip & not_evaluated)
    out["samples_evaluated"] = torch.tensor(float(evaluated), dtype=torch.float64)
    return out


def render_rays(
    field,
    origins: torch.Tensor,
    directions: torch.Tensor,
    near: torch.Tensor,
    far: torch.Tensor,
    settings: RenderSettings,
    *,
    fine_field=None,
    occupancy=None,
    background: torch.Tensor | None = None,
    z_shape: torch.Tensor | None = None,
    z_app: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    training: bool = True,
) -> dict[str, torch.Tensor]:
    """Render a batch of rays.

    Args:
        field: callable ``(x (..., 3), d (..., 3), z_shape=, z_app=) -> (sigma (...), rgb (..., 3))``.
        origins, directions: ``(R, 3)`` (directions unit for metric depth; NDC directions are not).
        near, far: ``(R,)`` ray bounds (from the scene box, sphere or NDC ``[0, 1]``).
        settings: :class:`RenderSettings`.
        fine_field: field of the hierarchical pass (default: ``field``).
        occupancy: an ``OccupancyGrid`` for ``settings.occupancy``.
        background: ``(3,)`` or ``(R, 3)`` colour composited behind, or ``None``.
        z_shape, z_app: ``(R, D)`` per-ray latent codes, or ``None``.
        generator: randomness of sample jitter.
        training: early termination only when ``False``.

    Returns:
        ``rgb (R, 3)``, ``depth (R,)`` (expected t), ``depth_median (R,)``, ``opacity (R,)``,
        ``weights``, ``samples_evaluated`` (scalar, total field evaluations); with a fine pass also
        ``rgb_coarse`` / ``opacity_coarse`` (the coarse pass is supervised too, as in NeRF).
        Packed occupancy marching (``settings.packed``) returns ``weights`` packed ``(N,)`` with
        ``ray_indices (N,)`` and ``t (N,)``.
    """
    if settings.occupancy:
        if occupancy is None:
            raise ValueError("settings.occupancy needs an OccupancyGrid")
        if settings.packed:
            return render_rays_packed(field, origins, directions, near, far, settings, occupancy=occupancy,
                                      background=background, z_shape=z_shape, z_app=z_app, generator=generator,
                                      training=training)
        return _occupancy_pass(field, origins, directions, near, far, settings, occupancy, background, z_shape,
                               z_app, generator, training)
    t = stratified_samples(near, far, settings.num_samples, perturb=settings.perturb, generator=generator)
    coarse = _stratified_pass(field, origins, directions, near, far, t, settings, background, z_shape, z_app)
    if settings.num_importance <= 0:
        return coarse
    edges = sample_edges(t, near, far)
    t_fine = sample_pdf(edges, coarse["weights"].detach()[:, :edges.shape[1] - 1], settings.num_importance,
                        deterministic=not settings.perturb, generator=generator)
    t_all, _ = torch.sort(torch.cat([t, t_fine.detach()], -1), -1)
    fine = _stratified_pass(fine_field or field, origins, directions, near, far, t_all, settings, background,
                            z_shape, z_app)
    fine["rgb_coarse"] = coarse["rgb"]
    fine["opacity_coarse"] = coarse["opacity"]
    fine["samples_evaluated"] = fine["samples_evaluated"] + coarse["samples_evaluated"]
    return fine


def _rows(value, sl: slice, r: int):
    """Slice per-ray tensors (``(R, ...)`` with at least 2 dims: latents, per-ray backgrounds)."""
    if isinstance(value, torch.Tensor) and value.dim() >= 2 and value.shape[0] == r:
        return value[sl]
    return value


def render_rays_chunked(field, origins, directions, near, far, settings: RenderSettings, chunk: int = 8192,
                        **kwargs) -> dict[str, torch.Tensor]:
    """:func:`render_rays` over ``chunk`` rays at a time (fixed memory), outputs concatenated.

    Per-ray tensors (``background (R, 3)``, latents) are split with the rays. Only the per-ray
    outputs (rgb, depth, depth_median, opacity) and ``samples_evaluated`` are kept.
    """
    keys = ("rgb", "depth", "depth_median", "opacity")
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    evaluated = torch.zeros((), dtype=torch.float64)
    r = origins.shape[0]
    for start in range(0, r, chunk):
        sl = slice(start, min(r, start + chunk))
        kw = {k: _rows(v, sl, r) for k, v in kwargs.items()}
        out = render_rays(field, origins[sl], directions[sl], near[sl], far[sl], settings, **kw)
        for k in keys:
            parts[k].append(out[k])
        evaluated = evaluated + out["samples_evaluated"]
    result = {k: torch.cat(v) for k, v in parts.items()}
    result["samples_evaluated"] = evaluated
    return result
