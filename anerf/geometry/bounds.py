"""Per-ray near/far bounds from scene bounds: axis-aligned boxes and spheres.

Each function returns ``(near, far, hit)`` for rays ``x(t) = o + t d``, with ``near`` clamped
to ``min_near`` (a ray starting inside the volume gets ``near = min_near``). Rays that miss get
``hit = False`` and ``near = far = min_near`` so downstream sampling stays finite. Gradients
are finite everywhere (no ``0 * inf`` in either branch of a ``where``).
"""

from __future__ import annotations

import math

import torch

from anerf.geometry.rays import RayBundle

__all__ = ["intersect_aabb", "intersect_sphere", "ndc_box", "rays_with_aabb_bounds", "rays_with_sphere_bounds"]


def intersect_aabb(
    origins: torch.Tensor,
    directions: torch.Tensor,
    aabb_min: torch.Tensor | tuple[float, float, float] = (-1.0, -1.0, -1.0),
    aabb_max: torch.Tensor | tuple[float, float, float] = (1.0, 1.0, 1.0),
    min_near: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab-method ray / axis-aligned box intersection.

    A direction component of exactly zero (a ray parallel to a pair of faces) is handled
    explicitly: the slab is then ``(-inf, inf)`` if the origin lies between the faces
    (boundary included) and empty otherwise.

    Args:
        origins: ``(..., 3)``.
        directions: ``(..., 3)`` (any length; ``t`` is in units of the direction's length).
        aabb_min, aabb_max: ``(3,)`` or broadcastable ``(..., 3)`` box corners.
        min_near: lower clamp of ``near`` (e.g. a camera's near plane).

    Returns:
        ``near (...)``, ``far (...)``, ``hit (...)`` bool.
    """
    lo = torch.as_tensor(aabb_min, dtype=origins.dtype, device=origins.device)
    hi = torch.as_tensor(aabb_max, dtype=origins.dtype, device=origins.device)
    if (lo > hi).any():
        raise ValueError(f"aabb_min {lo.tolist()} exceeds aabb_max {hi.tolist()}")
    parallel = directions == 0
    safe = torch.where(parallel, torch.ones_like(directions), directions)
    t0 = (lo - origins) / safe
    t1 = (hi - origins) / safe
    inside_slab = (origins >= lo) & (origins <= hi)
    inf = torch.full_like(t0, float("inf"))
    t_enter = torch.where(parallel, torch.where(inside_slab, -inf, inf), torch.minimum(t0, t1))
    t_exit = torch.where(parallel, torch.where(inside_slab, inf, -inf), torch.maximum(t0, t1))
    near = t_enter.amax(dim=-1).clamp_min(min_near)
    far = t_exit.amin(dim=-1)
    hit = far > near
    return _finite_on_miss(near, far, hit, min_near)


def intersect_sphere(
    origins: torch.Tensor,
    directions: torch.Tensor,
    center: torch.Tensor | tuple[float, float, float] = (0.0, 0.0, 0.0),
    radius: float | torch.Tensor = 1.0,
    min_near: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Ray / sphere intersection, stable for grazing rays and distant origins.

    Solves ``|o + t d - c|^2 = r^2``. The discriminant is computed from the perpendicular
    distance of the centre to the ray, and the roots use the cancellation-free pair
    ``q = -(b + sign(b) sqrt(disc))``, ``t = q / a`` and ``t = c' / q`` instead of
    ``(-b +- sqrt(disc)) / a``, which loses all digits when ``|o - c| >> r``.

    Args:
        origins: ``(..., 3)``.
        directions: ``(..., 3)`` (need not be unit).
        center: ``(3,)`` or ``(..., 3)``.
        radius: scalar or ``(...)``.
        min_near: lower clamp of ``near``.

    Returns:
        ``near (...)``, ``far (...)``, ``hit (...)`` bool; a tangent ray (``disc = 0``) does
        not count as a hit.
    """
    c = torch.as_tensor(center, dtype=origins.dtype, device=origins.device)
    r = torch.as_tensor(radius, dtype=origins.dtype, device=origins.device)
    oc = origins - c
    a = (directions * directions).sum(-1)
    half_b = (oc * directions).sum(-1)
    c_term = (oc * oc).sum(-1) - r * r
    # b^2 - a c = a r^2 - |d x (o - c)|^2 (Lagrange's identity); the right side avoids the
    # cancellation of two huge, nearly equal terms for origins far from the sphere.
    perp = torch.linalg.cross(directions, oc, dim=-1)
    disc = a * r * r - (perp * perp).sum(-1)
    crosses = (disc > 0) & (a > 0)
    sqrt_disc = torch.sqrt(torch.where(crosses, disc, torch.ones_like(disc)))
    sign = torch.where(half_b >= 0, torch.ones_like(half_b), -torch.ones_like(half_b))
    q = -(half_b + sign * sqrt_disc)
    q_safe = torch.where(crosses & (q != 0), q, torch.ones_like(q))
    a_safe = torch.where(a > 0, a, torch.ones_like(a))
    t_a = q_safe / a_safe
    t_b = c_term / q_safe
    near = torch.minimum(t_a, t_b).clamp_min(min_near)
    far = torch.maximum(t_a, t_b)
    hit = crosses & (far > near)
    return _finite_on_miss(near, far, hit, min_near)


def _finite_on_miss(near, far, hit, min_near):
    fill = torch.full_like(near, min_near)
    return torch.where(hit, near, fill), torch.where(hit, far, fill), hit


def rays_with_aabb_bounds(
    rays: RayBundle, aabb_min=(-1.0, -1.0, -1.0), aabb_max=(1.0, 1.0, 1.0), min_near: float = 0.0
) -> tuple[RayBundle, torch.Tensor]:
    """Rays with ``near``/``far`` set from a box; also returns the ``hit`` mask."""
    near, far, hit = intersect_aabb(rays.origins, rays.directions, aabb_min, aabb_max, min_near)
    return rays.with_bounds(near, far), hit


def rays_with_sphere_bounds(
    rays: RayBundle, center=(0.0, 0.0, 0.0), radius: float = 1.0, min_near: float = 0.0
) -> tuple[RayBundle, torch.Tensor]:
    """Rays with ``near``/``far`` set from a sphere; also returns the ``hit`` mask."""
    near, far, hit = intersect_sphere(rays.origins, rays.directions, center, radius, min_near)
    return rays.with_bounds(near, far), hit


def ndc_box(origins: torch.Tensor, directions: torch.Tensor, margin: float = 0.01,
            chunk: int = 1 << 20) -> torch.Tensor:
    """The box ``(2, 3)`` that holds NDC rays (:func:`~anerf.geometry.rays.ndc_rays`) over ``t in [0, 1]``.

    An NDC ray is a straight segment from ``o`` (on the near plane, ``z = -1``) to ``o + d``
    (``z = +1``, infinity), so the box of all ``o`` and ``o + d`` holds every ray whole; ``z``
    is set to exactly ``[-1, 1]``. ``x`` and ``y`` reach a little beyond ``[-1, 1]`` where a
    camera sees past the reference camera's frustum; they are widened by ``margin`` times
    their extent on each side (views near the training views stay inside).

    Args:
        origins, directions: ``(..., 3)`` NDC rays.
        margin: relative widening of ``x`` and ``y``.
        chunk: rays per reduction step (memory).

    Returns:
        ``(2, 3)`` float32 ``[min, max]``.
    """
    o = origins.reshape(-1, 3)
    d = directions.reshape(-1, 3)
    if o.shape[0] == 0:
        raise ValueError("ndc_box needs at least one ray")
    lo = torch.full((3,), math.inf, dtype=o.dtype, device=o.device)
    hi = torch.full((3,), -math.inf, dtype=o.dtype, device=o.device)
    for start in range(0, o.shape[0], chunk):
        oo, dd = o[start:start + chunk], d[start:start + chunk]
        ends = torch.cat([oo, oo + dd])
        lo = torch.minimum(lo, ends.amin(0))
        hi = torch.maximum(hi, ends.amax(0))
    pad = (hi - lo) * margin
    lo, hi = lo - pad, hi + pad
    lo[2], hi[2] = -1.0, 1.0
    return torch.stack([lo, hi]).float()
