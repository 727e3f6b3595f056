"""Platonic GAN: voxel synthesis shapes and gradients, the three projections against closed forms."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import Intrinsics, intersect_aabb, look_at, make_pose_sampler, rays_from_intrinsics
from anerf.models.rendering.volume_renderer import RenderSettings
from anerf.models.gan.platonicgan import PlatonicGenerator, VoxelSynthesis, sample_volume

RES = 33  # odd: the centre pixel (16, 16) lies on the optical axis


def _generator(projection="emission_absorption", grid=8, samples=8, res=RES, density_bias=0.0, background=(1.0, 1.0, 1.0),
               latent=(4, 2)):
    synthesis = VoxelSynthesis(sum(latent), grid_resolution=grid, base_channels=16)
    intr = Intrinsics.from_fov(math.radians(30.0), res, res)
    sampler = make_pose_sampler("sphere", radius=4.0)
    aabb = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    return PlatonicGenerator(synthesis, intr, sampler, aabb, RenderSettings(num_samples=samples, perturb=False),
                             background=None if background is None else torch.tensor(background), shape_dim=latent[0],
                             appearance_dim=latent[1], projection=projection, density_bias=density_bias)


def _camera(eye):
    return look_at(torch.tensor([eye], dtype=torch.float32), torch.zeros(1, 3)).reshape(1, 4, 4)


def _uniform_grid(sigma: float, rgb=(0.2, 0.6, 0.9), n=8):
    """Raw grid whose density is ``sigma`` everywhere (density_bias 0: raw = softplus^-1(sigma))."""
    raw = torch.empty(1, 4, n, n, n)
    raw[:, 0] = math.log(math.expm1(sigma))
    for c, v in enumerate(rgb):
        raw[:, 1 + c] = math.log(v / (1 - v))
    return raw


def test_synthesis_shapes_and_every_parameter_gets_a_gradient():
    G = _generator(samples=6, res=9)
    zs, za = G.sample_latents(2, torch.Generator().manual_seed(0))
    assert G.volume(zs, za).shape == (2, 4, 8, 8, 8)
    out = G.render(zs, za, G.sample_poses(2, torch.Generator().manual_seed(1)))
    assert out["rgb"].shape == (2, 3, 9, 9) and out["opacity"].shape == (2, 9, 9) and out["depth"].shape == (2, 9, 9)
    assert float(out["rgb"].detach().min()) >= 0.0 and float(out["rgb"].detach().max()) <= 1.0
    (out["rgb"].mean() + out["opacity"].mean()).backward()
    for name, p in G.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match="grid_resolution"):
        VoxelSynthesis(4, grid_resolution=12)
    with pytest.raises(ValueError, match="projection"):
        _generator(projection="mip")


def test_chunked_rendering_equals_one_call():
    """Pixel norm, not batch norm: a sample does not depend on the others rendered with it."""
    G = _generator(samples=6, res=9)
    g = torch.Generator().manual_seed(0)
    zs, za = G.sample_latents(3, g)
    poses = G.sample_poses(3, g)
    with torch.no_grad():
        whole = G.render(zs, za, poses, training=False)
        parts = G.render(zs, za, poses, training=False, chunk=81)  # one image per call
    for key in ("rgb", "opacity", "depth"):
        torch.testing.assert_close(parts[key], whole[key], rtol=1e-5, atol=1e-6)


def test_grid_reads_are_trilinear_between_voxel_centres():
    vol = torch.zeros(1, 1, 2, 2, 2)
    vol[0, 0, 0, 0, 1] = 1.0  # voxel (z, y, x) = (0, 0, 1): centre (x, y, z) = (0.5, -0.5, -0.5)
    pts = torch.tensor([[[0.5, -0.5, -0.5], [0.0, -0.5, -0.5], [0.0, 0.0, 0.0], [0.9, -0.9, -0.9]]])
    got = sample_volume(vol, pts)[0, 0]
    torch.testing.assert_close(got, torch.tensor([1.0, 0.5, 0.125, 1.0]))  # border: constant beyond the centre


@pytest.mark.parametrize("eye", [(4.0, 0.0, 0.0), (0.0, 0.0, 4.0), (3.0, 3.0, 0.0)])
def test_emission_absorption_of_a_uniform_block_matches_the_closed_form(eye):
    """Density sigma over the whole box: the centre ray crosses it over L (2 on an axis, 2 sqrt 2 on a
    diagonal): opacity 1 - exp(-sigma L), colour c (1 - e) + bg e, expected depth near + 1/sigma - L e / (1 - e)."""
    sigma, rgb = 0.7, (0.2, 0.6, 0.9)
    G = _generator(samples=1024)
    c2w = _camera(eye)
    out = G.render_volume(_uniform_grid(sigma, rgb), c2w, training=False)
    o, d = out["opacity"][0, RES // 2, RES // 2], out["depth"][0, RES // 2, RES // 2]
    dist = math.sqrt(sum(e * e for e in eye))
    length = 2.0 * math.sqrt(2.0) if eye[0] and eye[1] else 2.0
    near = dist - length / 2
    e = math.exp(-sigma * length)
    assert float(o) == pytest.approx(1.0 - e, abs=1e-4)
    torch.testing.assert_close(out["rgb"][0, :, RES // 2, RES // 2], torch.tensor(rgb) * (1 - e) + e, rtol=0, atol=1e-4)
    expected_t = near + 1.0 / sigma - length * e / (1.0 - e)
    assert float(d) == pytest.approx(expected_t, abs=2e-3)  # the centre ray is the optical axis: z = t


def test_absorption_only_is_a_black_absorber_with_the_same_opacity():
    sigma = 0.9
    ea = _generator(samples=512).render_volume(_uniform_grid(sigma), _camera((4.0, 0.0, 0.0)), training=False)
    ao = _generator("absorption_only", samples=512).render_volume(_uniform_grid(sigma), _camera((4.0, 0.0, 0.0)),
                                                                    training=False)
    torch.testing.assert_close(ao["opacity"], ea["opacity"])
    torch.testing.assert_close(ao["rgb"], (1.0 - ao["opacity"])[:, None].expand(-1, 3, -1, -1))
    assert float(ao["opacity"][0, RES // 2, RES // 2]) == pytest.approx(1 - math.exp(-2 * sigma), abs=1e-4)


def test_visual_hull_of_a_known_occupancy_is_its_silhouette():
    """An occupied cube [-0.5, 0.5]^3 (voxels 2..5 of 8) in an empty box: the visual hull is opaque exactly
    where the pixel's ray meets the cube (away from its edges), and the depth is the cube's first face."""
    n = 8
    raw = torch.full((1, 4, n, n, n), -30.0)
    raw[:, 0, 2:6, 2:6, 2:6] = 30.0
    G = _generator("visual_hull", samples=512)
    c2w = _camera((4.0, 0.0, 0.0))
    out = G.render_volume(raw, c2w, training=False)
    rays = rays_from_intrinsics(G.intrinsics, c2w)
    o, dirs = rays.origins.reshape(-1, 3), rays.directions.reshape(-1, 3)

    def hits(half):
        near, far, _ = intersect_aabb(o, dirs, torch.full((3,), -half), torch.full((3,), half), min_near=0.0)
        return (far > near).reshape(RES, RES)

    inner, outer = hits(0.4), hits(0.6)
    assert inner.sum() > 20 and (~outer).sum() > 20
    assert float(out["opacity"][0][inner].min()) > 0.99
    assert float(out["opacity"][0][~outer].max()) < 0.01
    assert float(out["depth"][0, RES // 2, RES // 2]) == pytest.approx(3.5, abs=0.03)  # face x = 0.5, camera at 4
    bg = torch.ones(3)
    torch.testing.assert_close(out["rgb"][0], (1 - out["opacity"][0])[None] * bg[:, None, None])
