"""Ray / box and ray / sphere intersection: closed forms, parallel and grazing rays, inside starts."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry.bounds import intersect_aabb, intersect_sphere, rays_with_aabb_bounds
from anerf.geometry.rays import RayBundle

DT = torch.float64


def _unit(v):
    v = torch.as_tensor(v, dtype=DT)
    return v / v.norm(dim=-1, keepdim=True)


def test_aabb_axis_aligned_and_diagonal():
    o = torch.tensor([[-5.0, 0.0, 0.0], [-5.0, -5.0, -5.0], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0]], dtype=DT)
    d = torch.cat([_unit([[1.0, 0.0, 0.0]]), _unit([[1.0, 1.0, 1.0]]), _unit([[0.3, -0.2, 0.9]]),
                   _unit([[1.0, 1.0, 1.0]])])
    near, far, hit = intersect_aabb(o, d)
    assert hit.tolist() == [True, True, True, False]
    assert near[0].item() == pytest.approx(4.0) and far[0].item() == pytest.approx(6.0)
    s3 = math.sqrt(3)
    assert near[1].item() == pytest.approx(4 * s3) and far[1].item() == pytest.approx(6 * s3)
    # starting inside: near clamps to 0, far is the exit through z = 1
    assert near[2].item() == 0.0 and far[2].item() == pytest.approx(1.0 / d[2, 2].item())
    assert near[3].item() == 0.0 and far[3].item() == 0.0  # misses are finite


def test_aabb_parallel_to_faces():
    # zero direction components: inside the slab -> hit, outside -> miss, on the face -> hit
    o = torch.tensor([[-3.0, 0.5, 0.2], [-3.0, 1.5, 0.2], [-3.0, 1.0, 1.0], [-3.0, -1.0, 0.0]], dtype=DT)
    d = torch.tensor([[1.0, 0.0, 0.0]] * 4, dtype=DT)
    near, far, hit = intersect_aabb(o, d)
    assert hit.tolist() == [True, False, True, True]
    assert near[0].item() == pytest.approx(2.0) and far[0].item() == pytest.approx(4.0)
    assert torch.isfinite(near).all() and torch.isfinite(far).all()


def test_aabb_gradients_finite_for_parallel_rays():
    o = torch.tensor([[-3.0, 0.5, 0.2], [-3.0, 1.5, 0.2]], dtype=DT, requires_grad=True)
    d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=DT, requires_grad=True)
    near, far, _ = intersect_aabb(o, d)
    (near.sum() + far.sum()).backward()
    assert torch.isfinite(o.grad).all() and torch.isfinite(d.grad).all()


def test_aabb_against_brute_force():
    g = torch.Generator().manual_seed(0)
    o = torch.randn(2000, 3, generator=g, dtype=DT) * 2.5
    d = _unit(torch.randn(2000, 3, generator=g, dtype=DT))
    lo, hi = torch.tensor([-1.0, -0.5, -0.2], dtype=DT), torch.tensor([0.8, 1.0, 0.6], dtype=DT)
    near, far, hit = intersect_aabb(o, d, lo, hi)
    t = torch.linspace(0, 10, 20001, dtype=DT)
    pts = o[:, None] + t[None, :, None] * d[:, None]
    inside = ((pts >= lo) & (pts <= hi)).all(-1)
    assert (inside.any(1) == hit).float().mean() > 0.995  # grazing rays may differ by the grid step
    both = inside.any(1) & hit
    first = torch.where(inside, t, torch.full_like(t, 1e9)).amin(1)
    last = torch.where(inside, t, torch.full_like(t, -1e9)).amax(1)
    assert (first[both] - near[both]).abs().max() < 1e-3
    assert (last[both] - far[both]).abs().max() < 1e-3


def test_sphere_closed_form_and_inside():
    o = torch.tensor([[0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 2.0, -5.0], [0.0, 0.6, -5.0]], dtype=DT)
    d = torch.tensor([[0.0, 0.0, 1.0]] * 4, dtype=DT)
    near, far, hit = intersect_sphere(o, d, radius=1.0)
    assert hit.tolist() == [True, True, False, True]
    assert near[0].item() == pytest.approx(4.0) and far[0].item() == pytest.approx(6.0)
    assert near[1].item() == 0.0 and far[1].item() == pytest.approx(1.0)
    assert near[3].item() == pytest.approx(5 - 0.8) and far[3].item() == pytest.approx(5 + 0.8)


def test_sphere_grazing_and_distant_rays_are_accurate():
    # a ray at height y = 1 - eps grazes the unit sphere: chord half-length sqrt(2 eps - eps^2)
    for eps in (1e-4, 1e-8):
        o = torch.tensor([[0.0, 1.0 - eps, -3.0]], dtype=DT)
        near, far, hit = intersect_sphere(o, torch.tensor([[0.0, 0.0, 1.0]], dtype=DT))
        half = math.sqrt(2 * eps - eps * eps)
        assert hit.item()
        assert far.item() - near.item() == pytest.approx(2 * half, rel=1e-6)
    # exactly tangent: not a hit, finite
    near, far, hit = intersect_sphere(torch.tensor([[0.0, 1.0, -3.0]], dtype=DT), torch.tensor([[0.0, 0, 1]], dtype=DT))
    assert not hit.item() and torch.isfinite(near).all()
    # a camera 1e7 away keeps the chord exact (the naive formula loses it to cancellation)
    o = torch.tensor([[0.0, 0.5, -1e7]], dtype=DT)
    near, far, hit = intersect_sphere(o, torch.tensor([[0.0, 0.0, 1.0]], dtype=DT), radius=1.0)
    chord = 2 * math.sqrt(1 - 0.25)
    assert far.item() - near.item() == pytest.approx(chord, rel=1e-8)


def test_sphere_float32_far_camera():
    o = torch.tensor([[0.0, 0.0, -1e4]])
    near, far, hit = intersect_sphere(o, torch.tensor([[0.0, 0.0, 1.0]]), radius=1.0)
    assert hit.item() and near.item() == pytest.approx(1e4 - 1, abs=2e-3)


def test_rays_with_bounds():
    rays = RayBundle(torch.tensor([[-3.0, 0, 0]]), torch.tensor([[1.0, 0, 0]]), torch.ones(1))
    out, hit = rays_with_aabb_bounds(rays, min_near=0.5)
    assert hit.item() and out.near.item() == pytest.approx(2.0) and out.far.item() == pytest.approx(4.0)


def test_ndc_box_holds_every_ray_point_and_is_tight():
    """World points from the near plane to far away, mapped to NDC by the formula, lie in the box;
    z spans exactly [-1, 1]; x / y reach the box (no slack beyond the margin)."""
    from anerf.geometry import Intrinsics, look_at, ndc_box, ndc_rays, rays_from_intrinsics

    dt = torch.float64
    w, h, f = 24, 18, 20.0
    intr = Intrinsics(torch.tensor([f], dtype=dt), torch.tensor([f], dtype=dt), torch.tensor([(w - 1) / 2], dtype=dt),
                      torch.tensor([(h - 1) / 2], dtype=dt), w, h)
    g = torch.Generator().manual_seed(0)
    eye = torch.randn(4, 3, generator=g, dtype=dt) * 0.3
    c2w = look_at(eye, eye + torch.tensor([0.1, 0.05, 1.0], dtype=dt), up=(0.0, -1.0, 0.0))
    rays = rays_from_intrinsics(intr, c2w)
    nd = ndc_rays(rays, intr, near=1.0)
    margin = 0.02
    box = ndc_box(nd.origins, nd.directions, margin=margin).double()
    assert box[0, 2] == -1.0 and box[1, 2] == 1.0
    # independent: world points on the rays beyond the near plane, NDC by the closed form
    o, d = rays.origins.reshape(-1, 3), rays.directions.reshape(-1, 3)
    t_near = (1.0 - o[:, 2]) / d[:, 2]
    pts = []
    for z in (1.0, 1.5, 3.0, 10.0, 1e6):
        p = o + (t_near + (z - 1.0) / d[:, 2])[:, None] * d
        pts.append(torch.stack([2 * f / w * p[:, 0] / p[:, 2], 2 * f / h * p[:, 1] / p[:, 2], 1 - 2 / p[:, 2]], -1))
    pts = torch.cat(pts)
    assert (pts >= box[0] - 1e-9).all() and (pts <= box[1] + 1e-9).all()
    lo, hi = pts.amin(0), pts.amax(0)
    span = hi - lo
    for axis in (0, 1):
        assert float(lo[axis] - box[0, axis]) <= margin * span[axis] * 1.01 + 1e-9
        assert float(box[1, axis] - hi[axis]) <= margin * span[axis] * 1.01 + 1e-9
