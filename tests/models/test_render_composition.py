"""The modular renderer (samplers -> rgb_sigma_fn -> compositor, :mod:`anerf.models.rendering.samplers` /
:mod:`anerf.models.rendering.volume_renderer`) renders what the flag-switched ``render_rays`` rendered before it
(frozen in ``tests/models/legacy_render.py``): same images, depths, opacities, sample counts and
gradients on fixed fields, bit for bit, in every mode -- stratified, hierarchical with a separate
fine field, unbounded (NDC), occupancy marching padded and packed, training and early-terminated
inference, chunked, per-ray backgrounds and latent codes -- and through the composers that use it
(:class:`~anerf.models.nerf_model.NeRFModel`, :class:`~anerf.models.gan.generator.RadianceGenerator`)."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import Intrinsics, intersect_aabb, make_pose_sampler
from anerf.geometry.rays import RayBundle
from anerf.models.fields.mlp_field import RadianceField
from anerf.models.gan.generator import RadianceGenerator
from anerf.models.fields.grid_field import GridField
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.volume_renderer import RenderSettings, VolumeRenderer, conditional_field, render_rays, render_rays_chunked
from anerf.models.rendering.samplers import (OccupancySampler, PackedOccupancySampler, PDFSampler, RaySamples,
                                   StratifiedSampler)
from legacy_render import legacy_render_rays, legacy_render_rays_chunked  # tests/models/legacy_render.py

KEYS = ("rgb", "depth", "depth_median", "opacity", "samples_evaluated")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class Blobs(torch.nn.Module):
    """Two Gaussian blobs; the shape code scales the density, the appearance code shifts the colour."""

    def density(self, x, z_shape=None):
        s = 300.0 * torch.exp(-((x - torch.tensor([0.2, 0.0, -0.1])) ** 2).sum(-1) / (2 * 0.2**2))
        s = s + 60.0 * torch.exp(-((x + torch.tensor([0.3, 0.2, 0.0])) ** 2).sum(-1) / (2 * 0.3**2))
        return s if z_shape is None else s * (1.0 + 0.2 * torch.tanh(z_shape.sum(-1)))

    def forward(self, x, d=None, z_shape=None, z_app=None):
        rgb = torch.sigmoid(3 * x + (0 if d is None else d) + (0 if z_app is None else z_app[..., :3]))
        return self.density(x, z_shape), rgb


def _rays(n: int = 96, seed: int = 0):
    g = _gen(seed)
    target = (torch.rand(n, 3, generator=g) - 0.5) * 1.6
    origins = torch.tensor([0.3, -3.0, 0.8]).expand(n, 3).clone()
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    dirs[:4] = torch.tensor([0.0, -1.0, 0.0])  # these miss the box
    near, far, _ = intersect_aabb(origins, dirs, (-1, -1, -1), (1, 1, 1), min_near=0.0)
    return origins, dirs, near, far


def _grid(field, step):
    grid = OccupancyGrid(resolution=24, warmup_steps=10)
    for s in range(0, 64, 16):
        grid.update(lambda x: field.density(x) * step, s, generator=_gen(s))
    assert 0.02 < grid.fraction_occupied() < 0.6
    return grid


def _same(new: dict, old: dict, keys=KEYS) -> None:
    for k in keys:
        assert new[k].shape == old[k].shape, k
        assert torch.equal(new[k], old[k]), (k, float((new[k].double() - old[k].double()).abs().max()))


def _codes(r: int):
    g = _gen(5)
    return torch.randn(r, 4, generator=g), torch.randn(r, 3, generator=g), torch.rand(r, 3, generator=g)


MODES = {
    "stratified": RenderSettings(num_samples=24, perturb=True),
    "stratified-midpoints": RenderSettings(num_samples=24, perturb=False),
    "hierarchical": RenderSettings(num_samples=16, num_importance=24, perturb=True),
    "hierarchical-deterministic": RenderSettings(num_samples=16, num_importance=24, perturb=False),
    "unbounded": RenderSettings(num_samples=20, perturb=True, unbounded=True, last_delta=1e10),
    "occupancy": RenderSettings(occupancy=True, step_size=0.03, perturb=True),
    "occupancy-packed": RenderSettings(occupancy=True, step_size=0.03, perturb=True, packed=True),
}


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("training", [True, False])
@pytest.mark.parametrize("chunk", [None, 7])
def test_same_images_as_the_flag_switched_renderer(mode, training, chunk):
    settings = MODES[mode]
    o, d, n, f = _rays()
    field, fine = Blobs(), Blobs()
    zs, za, bg = _codes(o.shape[0])
    grid = _grid(field, 0.03) if settings.occupancy else None
    kw = dict(occupancy=grid, background=bg, z_shape=zs, z_app=za, training=training,
              fine_field=fine if settings.num_importance else None)
    if chunk is None:
        old = legacy_render_rays(field, o, d, n, f, settings, generator=_gen(3), **kw)
        new = render_rays(field, o, d, n, f, settings, generator=_gen(3), **kw)
        extra = ("weights", "rgb_coarse", "opacity_coarse") if settings.num_importance else ("weights",)
        if settings.packed:
            extra = ("weights", "ray_indices", "t")
        _same(new, old, KEYS + extra)
    else:
        old = legacy_render_rays_chunked(field, o, d, n, f, settings, chunk=chunk, generator=_gen(3), **kw)
        new = render_rays_chunked(field, o, d, n, f, settings, chunk=chunk, generator=_gen(3), **kw)
        _same(new, old)
    if not training and settings.occupancy:
        # early termination at inference evaluated fewer samples than training would
        full = render_rays(field, o, d, n, f, settings, generator=_gen(3), **{**kw, "training": True})
        assert float(new["samples_evaluated"]) < float(full["samples_evaluated"])


@pytest.mark.parametrize("mode", ["stratified", "hierarchical", "occupancy", "occupancy-packed"])
def test_same_gradients_through_a_learned_field(mode):
    settings = MODES[mode]
    o, d, n, f = _rays(48)
    grads = []
    for render in (legacy_render_rays, render_rays):
        torch.manual_seed(0)
        if settings.packed:
            field = GridField(num_levels=2, base_resolution=4, finest_resolution=8, log2_table_size=10,
                              hidden_width=8, color_width=8)
        else:
            field = RadianceField(pos_bands=3, dir_bands=1, width=16, depth=2, skips=(), color_width=8,
                                  shape_dim=4, appearance_dim=3)
        zs, za, bg = _codes(o.shape[0])
        codes = {} if settings.packed else dict(z_shape=zs, z_app=za)
        grid = _grid(Blobs(), 0.03) if settings.occupancy else None
        out = render(field, o, d, n, f, settings, occupancy=grid, background=bg, generator=_gen(1), **codes)
        (out["rgb"].square().sum() + out["depth"].sum()).backward()
        grads.append([p.grad.clone() for p in field.parameters()])
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        assert torch.equal(a, b)


def test_samplers_compose_by_hand():
    """The pieces on their own: a sampler's samples, the callback's ray indices, the compositor."""
    o, d, n, f = _rays(32)
    rays = RayBundle(o, d, near=n, far=f)
    s = StratifiedSampler(8, perturb=False).sample(rays)
    assert isinstance(s, RaySamples) and s.t.shape == (32, 8) and s.skip is None
    # bin midpoints: t_i = near + (i + 1/2) (far - near) / 8, each standing for one bin (the last ends at far)
    i = torch.arange(8, dtype=torch.float32)
    torch.testing.assert_close(s.t, n[:, None] + (i + 0.5) * (f - n)[:, None] / 8)
    torch.testing.assert_close(s.deltas[:, :-1].sum(-1) + s.deltas[:, -1], f - n - (f - n) / 16, rtol=1e-5, atol=1e-6)
    seen = []

    def rgb_sigma_fn(points, dirs, ray_indices):
        seen.append(ray_indices)
        return torch.ones(points.shape[:-1]), torch.full((*points.shape[:-1], 3), 0.5)

    out = VolumeRenderer(StratifiedSampler(8, perturb=False)).render(rays, rgb_sigma_fn, background=torch.zeros(3))
    assert seen[0].shape == (32, 1) and torch.equal(seen[0][:, 0], torch.arange(32))
    # constant density 1: opacity 1 - exp(-sum of deltas) (the last interval ends at far)
    expected = -torch.expm1(-s.deltas.sum(-1))
    torch.testing.assert_close(out["opacity"], expected)
    torch.testing.assert_close(out["rgb"], 0.5 * expected[:, None].expand(32, 3))
    # a chunked render shows the callback the indices of the whole batch
    seen.clear()
    VolumeRenderer(StratifiedSampler(8, perturb=False)).render_chunked(rays, rgb_sigma_fn, 10)
    assert torch.equal(torch.cat([x[:, 0] for x in seen]), torch.arange(32))
    grid = _grid(Blobs(), 0.03)
    padded = OccupancySampler(grid, 0.03, perturb=False).sample(rays)
    packed = PackedOccupancySampler(grid, 0.03, perturb=False).sample(rays)
    assert PackedOccupancySampler.packed and not OccupancySampler.packed
    assert torch.equal(packed.t, padded.t[~padded.skip])  # the same samples, packed
    with pytest.raises(ValueError, match="importance pass refines stratified samples only"):
        VolumeRenderer(OccupancySampler(grid, 0.03), PDFSampler(8))


def test_nerf_model_and_generator_render_as_before():
    from anerf.config import fit_preset
    from anerf.models.nerf_model import FitSettings, NeRFModel

    o, d, n, f = _rays(40)
    zs, za, bg = _codes(40)
    for name in ("vanilla", "fast"):
        cfg = fit_preset(name)
        cfg.field.width, cfg.field.depth, cfg.field.skips, cfg.num_samples, cfg.num_importance = 16, 2, (), 12, 12
        torch.manual_seed(0)
        model = NeRFModel(cfg, FitSettings(pos_bands=3, view_dependent=True, coord_scale=1.0, step_size=0.03),
                          aabb=torch.tensor([[-1.0] * 3, [1.0] * 3]), unbounded=False)
        if model.occupancy is not None:
            model.occupancy.update(lambda x: Blobs().density(x) * 0.03, 0, generator=_gen(0))
            model.occupancy.update(lambda x: Blobs().density(x) * 0.03, 16, generator=_gen(1))
        for training in (True, False):
            new = model.render(o, d, n, f, bg, generator=_gen(2), training=training)
            settings = model.settings if training else RenderSettings(**{**model.settings.__dict__, "perturb": False})
            old = legacy_render_rays(model.field, o, d, n, f, settings, fine_field=model.fine_field,
                                     occupancy=model.occupancy, background=bg, generator=_gen(2), training=training)
            _same(new, old)
    torch.manual_seed(0)
    field = RadianceField(pos_bands=3, dir_bands=1, width=16, depth=2, skips=(), color_width=8, shape_dim=4,
                          appearance_dim=3)
    G = RadianceGenerator(field, Intrinsics.from_fov(0.8, 8, 8), make_pose_sampler("sphere", radius=3.0),
                          torch.tensor([[-1.0] * 3, [1.0] * 3]), RenderSettings(num_samples=10, num_importance=6),
                          background=torch.ones(3))
    c2w = G.sample_poses(2, _gen(4))
    zs, za = G.sample_latents(2, _gen(5))
    for training, chunk in ((True, None), (False, 50)):
        new = G.render(zs, za, c2w, generator=_gen(6), training=training, chunk=chunk)
        origins, directions, near, far, rays, size = G.box_rays(c2w)
        per = rays.origins.shape[1]
        kw = dict(background=G.background, z_shape=zs.repeat_interleave(per, 0), z_app=za.repeat_interleave(per, 0),
                  generator=_gen(6), training=training)
        settings = G.settings if training else RenderSettings(**{**G.settings.__dict__, "perturb": False})
        old = (legacy_render_rays(field, origins, directions, near, far, settings, **kw) if chunk is None else
               legacy_render_rays_chunked(field, origins, directions, near, far, settings, chunk=chunk, **kw))
        _same(new, G.images(old, rays, size), ("rgb", "depth", "opacity", "samples_evaluated"))


@pytest.mark.parametrize("region", ["box", "prior"])
def test_sparsity_term_inside_the_prior_estimates_the_box_term(region):
    """The sparsity term drawn in the prior's cells only has the expectation of the term drawn in the whole
    box when the field is empty outside the prior: weight * opacity * (sphere volume / box volume)."""
    from anerf.config import fit_preset
    from anerf.models.nerf_model import FitSettings, NeRFModel

    cfg = fit_preset("grid")
    cfg.grid.sparsity_weight, cfg.grid.sparsity_points, cfg.grid.sparsity_region = 0.5, 200_000, region
    model = NeRFModel(cfg, FitSettings(pos_bands=3, view_dependent=False, coord_scale=1.0, step_size=0.01,
                                       grid_resolution=16, occupancy_resolution=16),
                      aabb=torch.tensor([[-1.0] * 3, [1.0] * 3]), unbounded=False)
    prior = torch.zeros(16, 16, 16, dtype=torch.bool)
    prior[4:12, 4:12, 4:12] = True  # the cube [-0.5, 0.5]^3, 1/8 of the box
    model.occupancy.restrict(prior)
    radius, sigma = 0.4, 300.0
    model.field.density = lambda x, **_: torch.where(x.norm(dim=-1) < radius, sigma, 0.0)
    expected = 0.5 * (1 - math.exp(-sigma * 0.01)) * (4 / 3 * math.pi * radius**3) / 8.0
    term = float(model.regularization(cfg, _gen(0)))
    # 200k box points (or their 1/8 share in the prior): a binomial estimate, ~1 % (box) and ~1.5 % (prior)
    assert term == pytest.approx(expected, rel=0.05)
    # the weight derived from the data (a run's derived "sparsity_weight") takes the place of the config's
    model.sparsity_weight = 0.25
    assert float(model.regularization(cfg, _gen(0))) == pytest.approx(term / 2, rel=1e-6)
    model.sparsity_weight, cfg.grid.sparsity_weight = None, "auto"
    with pytest.raises(ValueError, match="sparsity_weight 'auto'"):  # "auto" needs the data
        model.regularization(cfg, _gen(0))


def test_sparsity_gradients_alone_are_densified_for_the_optimizer():
    """The sparsity term's lookup gives the tables sparse gradients (numba path); alone, without a render's dense
    ones, densify_sparse_gradients makes them the dense gradients of the PyTorch path."""
    pytest.importorskip("numba", reason="numba is not installed: the PyTorch path gives dense gradients")
    from anerf.config import fit_preset
    from anerf.models.nerf_model import FitSettings, NeRFModel

    cfg = fit_preset("grid")
    cfg.grid.encoding = "hash"  # the VM factors' gradients are dense
    cfg.grid.sparsity_weight, cfg.grid.sparsity_points = 1e-3, 500
    torch.manual_seed(0)
    model = NeRFModel(cfg, FitSettings(pos_bands=3, view_dependent=False, coord_scale=1.0, step_size=0.01,
                                       grid_resolution=64, occupancy_resolution=16),
                      aabb=torch.tensor([[-1.0] * 3, [1.0] * 3]), unbounded=False)
    with torch.no_grad():
        for t in model.field.grid_parameters():
            t.normal_(0.0, 0.5, generator=_gen(1))
    grads = {}
    for backend in ("auto", "torch"):
        model.field.encoding.backend = backend
        model.zero_grad(set_to_none=True)
        model.regularization(cfg, _gen(2)).backward()
        if backend == "auto":
            assert any(t.grad is not None and t.grad.is_sparse for t in model.field.grid_parameters())
        model.densify_sparse_gradients()
        grads[backend] = [t.grad for t in model.field.grid_parameters()]
    for a, b in zip(*grads.values()):
        assert a.layout == torch.strided
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
