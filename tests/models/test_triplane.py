"""Tri-plane generator: plane reads against hand-made planes, shapes and gradients, the appearance
code leaving density untouched, the opaque initial blob, and the model registry."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.config import GanConfig, TriplaneConfig
from anerf.geometry import Intrinsics, look_at, make_pose_sampler
from anerf.models.gan import registry
from anerf.models.rendering.volume_renderer import RenderSettings
from anerf.models.gan.triplane import TriplaneDecoder, TriplaneGenerator, TriplaneSynthesis, sample_triplanes
from tiny_configs import sphere_settings


def _generator(solid_start=True, res=16, samples=32, seed=0, features=4, app=3):
    torch.manual_seed(seed)
    syn = TriplaneSynthesis(5, features=features, plane_resolution=16, base_channels=16, mapping_width=16)
    dec = TriplaneDecoder(features, app, hidden=8, solid_start=solid_start)
    intr = Intrinsics.from_fov(math.radians(40.0), res, res)
    sampler = make_pose_sampler("sphere", radius=3.0)
    return TriplaneGenerator(syn, dec, intr, sampler, torch.tensor([[-1.0] * 3, [1.0] * 3]),
                             RenderSettings(num_samples=samples, perturb=False), background=torch.ones(3),
                             shape_dim=5, appearance_dim=app)


def _front_pose(distance=3.0):
    return look_at(torch.tensor([[0.0, -distance, 0.0]]), torch.zeros(1, 3), up=torch.tensor([0.0, 0.0, 1.0]))


def test_plane_reads_are_bilinear_and_summed():
    # plane values linear in their two coordinates: bilinear interpolation reproduces them exactly
    # inside the outermost texel centres (align_corners=False: centres at -1 + (2i + 1) / P)
    p = 8
    c = (torch.arange(p, dtype=torch.float64) * 2 + 1) / p - 1  # texel centres
    u = c[None, :].expand(p, p)  # varies along width (first coordinate)
    v = c[:, None].expand(p, p)  # along height (second coordinate)
    planes = torch.stack([u + 2 * v, 3 * u, -v]).reshape(1, 3, 1, p, p)  # xy: x + 2y, xz: 3x, yz: -z
    pts = (torch.rand(1, 50, 3, dtype=torch.float64) * 2 - 1) * (1 - 1 / p)
    got = sample_triplanes(planes, pts)
    x, y, z = pts[0].unbind(-1)
    assert got.shape == (1, 1, 50)
    torch.testing.assert_close(got[0, 0], x + 2 * y + 3 * x - z)


def test_render_shapes_and_gradients_reach_every_part():
    G = _generator()
    zs, za = G.sample_latents(2, torch.Generator().manual_seed(0))
    c2w = G.sample_poses(2, torch.Generator().manual_seed(1))
    out = G.render(zs, za, c2w)
    assert out["rgb"].shape == (2, 3, 16, 16) and out["opacity"].shape == (2, 16, 16)
    assert out["depth"].shape == (2, 16, 16)
    assert float(out["samples_evaluated"]) == 2 * 256 * 32
    out["rgb"].mean().backward()
    for name, p in G.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    # patches through the same path, chunked inference equals one call
    grid = torch.rand(2, 4, 4, 2) * 2 - 1
    assert G(zs, za, c2w, grid).shape == (2, 3, 4, 4)
    with torch.no_grad():
        a = G.render(zs, za, c2w, training=False)
        b = G.render(zs, za, c2w, training=False, chunk=256)
    torch.testing.assert_close(a["rgb"], b["rgb"])


def test_appearance_code_leaves_density_bit_identical():
    G = _generator()
    gen = torch.Generator().manual_seed(3)
    zs, za = G.sample_latents(2, gen)
    za2 = torch.randn(za.shape, generator=gen) * 3
    c2w = G.sample_poses(2, gen)
    with torch.no_grad():
        a = G.render(zs, za, c2w, training=False)
        b = G.render(zs, za2, c2w, training=False)
    assert torch.equal(a["opacity"], b["opacity"]) and torch.equal(a["depth"], b["depth"])
    assert not torch.allclose(a["rgb"], b["rgb"])
    # and the shape code does move density
    with torch.no_grad():
        c = G.render(zs.flip(0) * 2, za, c2w, training=False)
    assert not torch.equal(a["opacity"], c["opacity"])


def test_initial_blob_is_opaque_at_the_centre_and_empty_at_the_corners():
    G = _generator(solid_start=True, res=32, samples=64)
    zs, za = G.sample_latents(3, torch.Generator().manual_seed(0))
    pts_centre = torch.zeros(3, 1, 3)
    pts_corner = torch.tensor([[[1.0, 1.0, 1.0]], [[-1.0, 1.0, -1.0]], [[1.0, -1.0, 1.0]]]).expand(3, 3, 3)
    with torch.no_grad():
        sig_c = G.density(zs, pts_centre)
        sig_k = G.density(zs, pts_corner.contiguous())
        out = G.render(zs, za, _front_pose().expand(3, 4, 4), training=False)
    assert (sig_c > 2.0).all() and (sig_k < 0.05).all()
    # the central pixel sees through the blob's diameter: opaque; the image corner ray misses it
    assert (out["opacity"][:, 15:17, 15:17] > 0.9).all()
    assert (out["opacity"][:, 0, 0] < 0.1).all()
    # without the solid start the same field is semi-transparent fog at the centre
    G0 = _generator(solid_start=False, res=32, samples=64)
    with torch.no_grad():
        fog = G0.render(zs, za, _front_pose().expand(3, 4, 4), training=False)["opacity"]
    assert (fog[:, 15:17, 15:17] < 0.9).all() and (fog[:, 15:17, 15:17] > 0.3).all()


def test_pose_bank_draws_real_poses():
    G = _generator()
    bank = G.sample_poses(5, torch.Generator().manual_seed(0))
    G.set_pose_bank(bank)
    drawn = G.sample_poses(20, torch.Generator().manual_seed(1))
    assert all(any(torch.equal(d, b) for b in bank) for d in drawn)
    # the bank travels with the state dict
    G2 = TriplaneGenerator(G.synthesis, G.decoder, G.intrinsics, G.pose_sampler, G.aabb, G.settings,
                           background=G.background, shape_dim=5, appearance_dim=3, pose_bank_size=5)
    G2.load_state_dict(G.state_dict())
    assert torch.equal(G2.pose_bank, bank)



def test_registry_builds_every_model_and_names_unknown_ones():
    assert {"mlp", "triplane", "gan2d"} <= set(registry.available_models())  # mlp: once "anerf" (a loader alias)
    cfg = GanConfig(model="triplane", resolution=16, patch_size=16, full_frames=True, shape_dim=4, appearance_dim=2,
                    num_samples=8, triplane=TriplaneConfig(features=4, base_channels=16, mapping_width=16, hidden=8),
                    disc_channels=8, disc_max_channels=16)
    G, D = registry.build_models(cfg, sphere_settings())
    assert isinstance(G, TriplaneGenerator) and D.resolution == 16
    with pytest.raises(ValueError, match="unknown model 'nope'"):
        registry.build_models(GanConfig(model="nope"), sphere_settings())


def test_pose_conditioned_discriminator_sees_the_pose():
    from anerf.models.gan.discriminator import PatchDiscriminator

    torch.manual_seed(0)
    D = PatchDiscriminator(16, base_channels=8, max_channels=16, norm="none", pose_conditioned=True)
    x = torch.randn(2, 3, 16, 16)
    p1 = _front_pose().expand(2, 4, 4)
    p2 = make_pose_sampler("sphere", radius=3.0).sample(2, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(D(x, p1), D(x, p2))
    with pytest.raises(ValueError, match="needs c2w"):
        D(x)


def test_blob_fades_out_with_the_run():
    G = _generator(solid_start=True, res=32, samples=64)
    G.blob_fade = 0.2
    zs, _ = G.sample_latents(2, torch.Generator().manual_seed(0))
    centre = torch.zeros(2, 1, 3)
    with torch.no_grad():
        full = G.density(zs, centre)
        G.set_progress(0.1)
        half = G.density(zs, centre)
        G.set_progress(0.5)
        gone = G.density(zs, centre)
    assert G.decoder.blob_scale == 0.0
    assert (full > half).all() and (half > gone).all() and (gone < 0.1).all()  # back to the empty bias


def test_minibatch_std_lets_the_discriminator_see_a_batch_without_variety():
    from anerf.models.gan.discriminator import PatchDiscriminator

    torch.manual_seed(0)
    D = PatchDiscriminator(16, base_channels=8, max_channels=16, norm="none", minibatch_std=4)
    one = torch.randn(1, 3, 16, 16)
    same = one.expand(4, 3, 16, 16).contiguous()
    varied = torch.cat([one, torch.randn(3, 3, 16, 16)])
    # the first image's logit depends on the others in its group only through the std channel
    assert not torch.allclose(D(same)[0], D(varied)[0])
    assert D(torch.randn(6, 3, 16, 16)).shape == (6,)  # group size falls back to a divisor (3)
    D0 = PatchDiscriminator(16, base_channels=8, max_channels=16, norm="none")
    assert torch.allclose(D0(same)[0], D0(varied)[0])


def test_synthesis_init_gives_each_code_its_own_planes():
    # He init + a scaled output layer: summed features of unit order that differ between codes
    # (PyTorch's default init gave std 0.04 and a between-code std of 0.001 at the demo's size)
    torch.manual_seed(0)
    syn = TriplaneSynthesis(64, features=16, plane_resolution=32, base_channels=128, mapping_width=128)
    with torch.no_grad():
        summed = syn(torch.randn(16, 64)).sum(1)  # (B, F, P, P)
    assert 0.2 < summed.std().item() < 2.0
    assert summed.std(0).mean().item() > 0.2


def test_plane_total_variation_closed_form_and_regularizer():
    from anerf.models.gan.triplane import plane_total_variation

    flat = torch.ones(2, 3, 4, 8, 8)
    assert plane_total_variation(flat).item() == 0.0
    # a checkerboard of +-1: every neighbour differs by 2 along both axes -> 4 + 4
    i = torch.arange(8)
    board = ((i[:, None] + i[None, :]) % 2 * 2 - 1).float().expand(1, 3, 1, 8, 8)
    assert plane_total_variation(board).item() == pytest.approx(8.0)
    G = _generator()
    G.plane_tv = 0.5
    zs, za = G.sample_latents(3, torch.Generator().manual_seed(0))
    c2w = G.sample_poses(3, torch.Generator().manual_seed(1))
    out = G.render(zs, za, c2w, chunk=256)  # one image per chunk: the regularizer is the batch mean
    expected = 0.5 * plane_total_variation(G.synthesis(zs))
    torch.testing.assert_close(out["regularizer"], expected)
    out["regularizer"].backward()
    assert G.synthesis.out.weight.grad.abs().sum() > 0
    assert "regularizer" not in G.render(zs, za, c2w, training=False)
