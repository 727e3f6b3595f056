"""The renderer as it was before the modular samplers (issue 18): ``render_rays`` switched by the
flags of ``RenderSettings``, frozen here as the reference the new composition is compared with
(tests/models/test_render_composition.py). Not used by the package."""

from __future__ import annotations

import torch
from torch import Tensor

from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.packed import PackedSamples, composite_packed, march_packed
from anerf.models.rendering.compositing import composite, deltas_from_t
from anerf.models.rendering.samplers import sample_edges, sample_pdf, stratified_samples

def _evaluate_packed(field, samples: PackedSamples, origins, directions, z_shape, z_app) -> tuple[Tensor, Tensor]:
    ray = samples.ray_indices
    pts = origins[ray] + samples.t[:, None].to(origins.dtype) * directions[ray]
    sigma, rgb = field(pts, directions[ray], z_shape=None if z_shape is None else z_shape[ray],
                       z_app=None if z_app is None else z_app[ray])
    return sigma.float().reshape(-1), rgb.float().reshape(-1, 3)


def legacy_render_rays_packed(
    field,
    origins: Tensor,
    directions: Tensor,
    near: Tensor,
    far: Tensor,
    settings,
    *,
    occupancy: OccupancyGrid,
    background: Tensor | None = None,
    z_shape: Tensor | None = None,
    z_app: Tensor | None = None,
    generator: torch.Generator | None = None,
    training: bool = True,
) -> dict[str, Tensor]:
    """Occupancy marching with packed samples (``settings.packed``; see :func:`render_rays`).

    Training (or ``early_stop_eps <= 0``): one march, one field call on every kept sample, one
    packed composite (differentiable in the field's outputs). Inference: the steps are taken
    ``settings.segment`` at a time and a ray stops once its transmittance is below
    ``early_stop_eps`` (the rule of the padded pass, so the same samples are evaluated); the
    evaluated samples are composited together at the end.

    Args:
        field: ``(x (N, 3), d (N, 3), z_shape=, z_app=) -> (sigma (N,), rgb (N, 3))``.
        origins, directions: ``(R, 3)``; near, far: ``(R,)``.
        settings: a :class:`~anerf.models.rendering.volume_renderer.RenderSettings` (step_size, perturb,
            early_stop_eps, segment are used).
        occupancy: the :class:`OccupancyGrid`.
        background: ``(3,)`` / ``(R, 3)`` or ``None``; z_shape, z_app: ``(R, D)`` or ``None``.
        generator: randomness of the per-ray offset (``settings.perturb``).
        training: early termination only when False.

    Returns:
        ``rgb (R, 3)``, ``depth (R,)``, ``depth_median (R,)``, ``depth_sum (R,)``, ``opacity (R,)``;
        packed ``weights (N,)``, ``ray_indices (N,)``, ``t (N,)``; ``samples_evaluated`` (float64
        scalar: field evaluations, ``N``).
    """
    if occupancy is None:
        raise ValueError("packed rendering needs an OccupancyGrid (settings.occupancy)")
    r = origins.shape[0]
    samples = march_packed(occupancy, origins, directions, near, far, settings.step_size,
                           stratified=settings.perturb, generator=generator)
    early = not training and settings.early_stop_eps > 0
    if not early:
        sigma, rgb = _evaluate_packed(field, samples, origins, directions, z_shape, z_app)
        used = samples
    else:
        segment = max(1, int(settings.segment))
        log_eps = float(torch.log(torch.tensor(settings.early_stop_eps)))
        log_t = torch.zeros(r, dtype=torch.float32, device=origins.device)
        last_step = int(samples.steps.max().item()) if len(samples) else -1
        parts: list[tuple[PackedSamples, Tensor, Tensor]] = []
        for start in range(0, last_step + 1, segment):
            in_seg = (samples.steps >= start) & (samples.steps < start + segment)
            todo = samples.select(in_seg & (log_t > log_eps)[samples.ray_indices])
            if len(todo) == 0:
                continue
            sg, cl = _evaluate_packed(field, todo, origins, directions, z_shape, z_app)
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
            used = samples.select(torch.zeros(len(samples), dtype=torch.bool, device=origins.device))
            sigma = torch.zeros(0, device=origins.device)
            rgb = torch.zeros(0, 3, device=origins.device)
    out = composite_packed(sigma, rgb, used.t, used.deltas, used.ray_indices, r, background=background)
    out["ray_indices"] = used.ray_indices
    out["t"] = used.t
    out["samples_evaluated"] = torch.tensor(float(len(used)), dtype=torch.float64)
    return out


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


def legacy_render_rays(
    field,
    origins: torch.Tensor,
    directions: torch.Tensor,
    near: torch.Tensor,
    far: torch.Tensor,
    settings,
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
            return legacy_render_rays_packed(field, origins, directions, near, far, settings, occupancy=occupancy,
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


def legacy_render_rays_chunked(field, origins, directions, near, far, settings, chunk: int = 8192,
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
        out = legacy_render_rays(field, origins[sl], directions[sl], near[sl], far[sl], settings, **kw)
        for k in keys:
            parts[k].append(out[k])
        evaluated = evaluated + out["samples_evaluated"]
    result = {k: torch.cat(v) for k, v in parts.items()}
    result["samples_evaluated"] = evaluated
    return result
