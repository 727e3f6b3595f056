"""The ANeRF generator G = R o F: gradients, latent split, 3D consistency of its renders."""

from __future__ import annotations

import math

import torch
from torch import nn

from anerf.geometry import Cameras, Intrinsics, look_at, make_pose_sampler, sample_patch_grid
from anerf.models.gan.discriminator import PatchDiscriminator
from anerf.models.fields.mlp_field import RadianceField
from anerf.models.gan.generator import RadianceGenerator, copy_for_ema, ema_update
from anerf.models.gan.losses import g_loss_nonsaturating
from anerf.models.rendering.volume_renderer import RenderSettings


def _generator(res=16, samples=16, shape_dim=4, app_dim=3, field=None, background=(1.0, 1.0, 1.0)):
    torch.manual_seed(0)
    field = field or RadianceField(pos_bands=3, dir_bands=2, width=32, depth=3, skips=(1,), color_width=16,
                                   shape_dim=shape_dim, appearance_dim=app_dim, view_dependent=True)
    intr = Intrinsics.from_fov(math.radians(50.0), res, res)
    sampler = make_pose_sampler("hemisphere", radius=2.5)
    return RadianceGenerator(field, intr, sampler, torch.tensor([[-1.0] * 3, [1.0] * 3]),
                             RenderSettings(num_samples=samples), background=torch.tensor(background))


def test_discriminator_gradients_reach_every_field_parameter():
    G = _generator()
    D = PatchDiscriminator(8, base_channels=8, max_channels=16)
    gen = torch.Generator().manual_seed(1)
    zs, za = G.sample_latents(3, gen)
    grid = sample_patch_grid(3, 8, 0.5, 1.0, generator=gen)
    fake = G(zs, za, G.sample_poses(3, gen), grid, raw_noise_std=0.5, generator=gen)
    assert fake.shape == (3, 3, 8, 8) and fake.min() >= -1 and fake.max() <= 1
    g_loss_nonsaturating(D(fake)).backward()
    for name, p in G.field.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"no gradient reached {name}"


def test_appearance_code_leaves_density_and_depth_bit_identical():
    G = _generator()
    gen = torch.Generator().manual_seed(2)
    zs, za = G.sample_latents(2, gen)
    poses = G.sample_poses(2, gen)
    a = G.render(zs, za, poses, None, training=False)
    b = G.render(zs, torch.randn(2, 3, generator=gen) * 3, poses, None, training=False)
    assert torch.equal(a["depth"], b["depth"]) and torch.equal(a["opacity"], b["opacity"])
    assert not torch.allclose(a["rgb"], b["rgb"])  # colours do change
    # the shape code does move the geometry
    c = G.render(torch.randn(2, 4, generator=gen) * 3, za, poses, None, training=False)
    assert not torch.equal(a["depth"], c["depth"])
    # and with jittered samples: same generator state, same samples -> same depth
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    d1 = G.render(zs, za, poses, None, training=True, raw_noise_std=1.0, generator=g1)["depth"]
    d2 = G.render(zs, za * -1, poses, None, training=True, raw_noise_std=1.0, generator=g2)["depth"]
    assert torch.equal(d1, d2)


class _TexturedSphere(nn.Module):
    """Analytic field: an opaque sphere whose radius is set by z_shape and colour by position and z_app."""

    shape_dim, appearance_dim = 1, 1

    def forward(self, x, d=None, z_shape=None, z_app=None, **_):
        radius = 0.6 + 0.1 * torch.tanh(z_shape[..., 0])
        sigma = 200.0 * torch.sigmoid((radius - x.norm(dim=-1)) * 80.0)
        rgb = torch.sigmoid(torch.stack([3 * x[..., 0], 3 * x[..., 1] + z_app[..., 0], 3 * x[..., 2]], -1))
        return sigma, rgb


def test_renders_from_two_poses_agree_after_depth_warping():
    from anerf.eval.generator_consistency import warp_consistency

    res = 48
    G = _generator(res=res, samples=192, field=_TexturedSphere())
    zs, za = torch.zeros(1, 1), torch.zeros(1, 1)
    eyes = torch.tensor([[2.5, 0.0, 0.8], [2.2, 1.1, 1.0]])
    c2w = look_at(eyes, torch.zeros(2, 3))
    out = G.render(zs.expand(2, 1), za.expand(2, 1), c2w, None, training=False)
    rgb = out["rgb"].permute(0, 2, 3, 1)
    cams = Cameras(G.intrinsics, c2w)
    rep = warp_consistency(rgb[:1], out["depth"][:1], cams[torch.tensor([0])], rgb[1:], out["depth"][1:],
                           cams[torch.tensor([1])], opacity_a=out["opacity"][:1])
    assert rep["valid_fraction"] > 0.15
    assert rep["psnr"] > 30.0, rep
    # the check has teeth: the same shape repainted (another z_app) does not agree
    other = G.render(zs, torch.full((1, 1), 2.0), c2w[1:], None, training=False)
    bad = warp_consistency(rgb[:1], out["depth"][:1], cams[torch.tensor([0])], other["rgb"].permute(0, 2, 3, 1),
                           other["depth"], cams[torch.tensor([1])], opacity_a=out["opacity"][:1])
    assert bad["psnr"] < rep["psnr"] - 10


def test_patch_render_matches_full_image_at_pixel_centres():
    G = _generator(res=16)
    gen = torch.Generator().manual_seed(3)
    zs, za = G.sample_latents(2, gen)
    poses = G.sample_poses(2, gen)
    full = G.render(zs, za, poses, None, training=False)["rgb"]
    grid = sample_patch_grid(2, 16, 1.0, 1.0, random_shift=False)  # scale 1, K = W: exactly the pixel centres
    patch = G.render(zs, za, poses, grid, training=False)["rgb"]
    torch.testing.assert_close(patch, full, atol=1e-5, rtol=0)


def test_ema_update_closed_form():
    G = _generator()
    ema = copy_for_ema(G)
    p0 = [p.detach().clone() for p in ema.parameters()]
    with torch.no_grad():
        for p in G.parameters():
            p.add_(1.0)
    ema_update(ema, G, 0.9)
    for e, a, m in zip(ema.parameters(), p0, G.parameters()):
        torch.testing.assert_close(e, 0.9 * a + 0.1 * m)
        assert not e.requires_grad


def test_misses_see_background_only():
    G = _generator(res=8, background=(0.2, 0.4, 0.6))
    c2w = look_at(torch.tensor([[0.0, 30.0, 30.0]]), torch.tensor([[0.0, 60.0, 60.0]]))  # looking away from the box
    out = G.render(torch.zeros(1, 4), torch.zeros(1, 3), c2w, None, training=False)
    torch.testing.assert_close(out["rgb"], torch.tensor([0.2, 0.4, 0.6]).reshape(1, 3, 1, 1).expand(1, 3, 8, 8))
    assert torch.all(out["depth"] == 0) and torch.all(out["opacity"] == 0)
