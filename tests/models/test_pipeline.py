"""Sampler -> field -> renderer on an analytic field: the three sampling paths agree."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import intersect_aabb
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.volume_renderer import RenderSettings, render_rays, render_rays_chunked


class SphereField(torch.nn.Module):
    """Density ``sigma`` inside a sphere of radius ``r`` (colour = position-dependent), 0 outside."""

    def __init__(self, r: float = 0.5, sigma: float = 50.0):
        super().__init__()
        self.r, self.sigma = r, sigma

    def density(self, x, z_shape=None):
        return torch.where(x.norm(dim=-1) < self.r, torch.full_like(x[..., 0], self.sigma), torch.zeros_like(x[..., 0]))

    def forward(self, x, d=None, z_shape=None, z_app=None):
        return self.density(x), (x * 0.5 + 0.5).clamp(0, 1)


def _rays(n: int = 256, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    target = (torch.rand(n, 3, generator=g) - 0.5) * 1.2
    origins = torch.tensor([0.0, -3.0, 0.5]).expand(n, 3).clone()
    dirs = target - origins
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    near, far, hit = intersect_aabb(origins, dirs, (-1, -1, -1), (1, 1, 1), min_near=0.0)
    return origins, dirs, near, far


def _exact_opacity(origins, dirs, r=0.5, sigma=50.0):
    # chord length through the sphere: 1 - exp(-sigma * chord)
    b = (origins * dirs).sum(-1)
    c = (origins * origins).sum(-1) - r * r
    disc = (b * b - c).clamp_min(0)
    chord = 2 * disc.sqrt()
    return 1 - torch.exp(-sigma * chord)


def test_stratified_matches_closed_form_opacity():
    o, d, n, f = _rays()
    field = SphereField()
    out = render_rays(field, o, d, n, f, RenderSettings(num_samples=512, perturb=False))
    exact = _exact_opacity(o, d)
    assert (out["opacity"] - exact).abs().median() < 0.02


def test_occupancy_marching_agrees_with_dense_sampling_and_skips():
    o, d, n, f = _rays()
    field = SphereField()
    grid = OccupancyGrid(resolution=32, warmup_steps=10)
    step = 2.0 / 256
    for s in range(0, 10 * 16, 16):
        grid.update(lambda x: field.density(x) * step, s, generator=torch.Generator().manual_seed(s))
    dense = render_rays(field, o, d, n, f, RenderSettings(num_samples=256, perturb=False))
    marched = render_rays(field, o, d, n, f, RenderSettings(occupancy=True, step_size=step, perturb=False),
                          occupancy=grid, training=True)
    assert (marched["opacity"] - dense["opacity"]).abs().max() < 0.05
    assert (marched["rgb"] - dense["rgb"]).abs().median() < 0.02
    assert marched["samples_evaluated"] < dense["samples_evaluated"] / 4
    # early termination at inference changes nothing visible and evaluates fewer samples
    early = render_rays(field, o, d, n, f, RenderSettings(occupancy=True, step_size=step, perturb=False,
                                                          early_stop_eps=1e-4, segment=8),
                        occupancy=grid, training=False)
    assert (early["rgb"] - marched["rgb"]).abs().max() < 1e-3
    assert early["samples_evaluated"] < marched["samples_evaluated"]


def test_hierarchical_pass_concentrates_samples_and_chunking_is_exact():
    o, d, n, f = _rays(64)
    field = SphereField()
    coarse = render_rays(field, o, d, n, f, RenderSettings(num_samples=16, perturb=False))
    fine = render_rays(field, o, d, n, f, RenderSettings(num_samples=16, num_importance=64, perturb=False))
    exact = _exact_opacity(o, d)
    assert (fine["opacity"] - exact).abs().mean() < (coarse["opacity"] - exact).abs().mean()
    assert "rgb_coarse" in fine
    whole = render_rays(field, o, d, n, f, RenderSettings(num_samples=32, perturb=False),
                        background=torch.ones(3))
    parts = render_rays_chunked(field, o, d, n, f, RenderSettings(num_samples=32, perturb=False), chunk=10,
                                background=torch.ones(3))
    torch.testing.assert_close(parts["rgb"], whole["rgb"])
    assert float(parts["samples_evaluated"]) == 64 * 32


def test_gradients_flow_through_the_occupancy_path():
    o, d, n, f = _rays(32)

    class Learnable(SphereField):
        def __init__(self):
            super().__init__()
            self.scale = torch.nn.Parameter(torch.tensor(1.0))

        def forward(self, x, d=None, z_shape=None, z_app=None):
            s, c = super().forward(x, d)
            return s * self.scale, c * self.scale.clamp(0, 1)

    field = Learnable()
    grid = OccupancyGrid(resolution=16, warmup_steps=5)
    grid.update(lambda x: field.density(x), 0)
    out = render_rays(field, o, d, n, f, RenderSettings(occupancy=True, step_size=0.02), occupancy=grid,
                      generator=torch.Generator().manual_seed(0))
    out["rgb"].sum().backward()
    assert field.scale.grad is not None and math.isfinite(field.scale.grad.item()) and field.scale.grad != 0
    with pytest.raises(ValueError, match="OccupancyGrid"):
        render_rays(field, o, d, n, f, RenderSettings(occupancy=True))


def test_rays_missing_the_box_get_the_background_and_cameras_inside_work():
    field = SphereField()
    origins = torch.tensor([[0.0, -3.0, 3.0], [0.0, -3.0, 1.0], [0.0, 0.0, 0.9]])
    dirs = torch.tensor([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])  # miss, tangent to a face, inside
    near, far, hit = intersect_aabb(origins, dirs, (-1, -1, -1), (1, 1, 1))
    assert hit.tolist() == [False, True, True]
    bg = torch.tensor([0.2, 0.4, 0.6])
    for settings in (RenderSettings(num_samples=64, perturb=False), RenderSettings(num_samples=16, num_importance=32)):
        out = render_rays(field, origins, dirs, near, far, settings, background=bg,
                          generator=torch.Generator().manual_seed(0))
        assert torch.equal(out["rgb"][0], bg) and out["opacity"][0] == 0  # the miss: background exactly
        assert torch.isfinite(out["rgb"]).all() and torch.isfinite(out["depth"]).all()
        assert out["opacity"][2] > 0.99  # starts inside the box, passes through the sphere
