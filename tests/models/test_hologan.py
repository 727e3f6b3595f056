"""HoloGAN: the rotation of the feature volume against closed forms, shapes, gradients, pose control."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import Intrinsics, look_at, make_pose_sampler, spherical_to_cartesian
from anerf.models.gan.hologan import AdaIN, HoloGenerator, HoloSynthesis, rotate_volume, rotation_from_angles

N = 8


def _indices():
    return torch.meshgrid(*(torch.arange(N),) * 3, indexing="ij")  # d, h, w of the rotated volume


def test_rotation_at_azimuth_zero_is_the_closed_form_permutation():
    """Camera on +x, z up: camera x = world y, camera y = -world z, camera z (depth) = -world x, so
    V_cam[d, h, w] = V_world[z = N-1-h, y = w, x = N-1-d] exactly (voxel centres land on voxel centres)."""
    vol = torch.randn(2, 3, N, N, N)
    rot = rotation_from_angles(torch.zeros(2), torch.zeros(2))
    d, h, w = _indices()
    torch.testing.assert_close(rotate_volume(vol, rot), vol[:, :, N - 1 - h, w, N - 1 - d], rtol=0, atol=1e-5)


def test_a_90_degree_azimuth_permutes_the_voxel_axes():
    """Camera on +y: camera x = -world x, camera y = -world z, depth = -world y, i.e.
    V_cam[d, h, w] = V_world[z = N-1-h, y = N-1-d, x = N-1-w]; and relative to the azimuth-0 view the
    depth and width axes swap (one flipped): a 90-degree turn about the up axis."""
    vol = torch.randn(1, 2, N, N, N)
    v0 = rotate_volume(vol, rotation_from_angles(torch.zeros(1), torch.zeros(1)))
    v90 = rotate_volume(vol, rotation_from_angles(torch.full((1,), math.pi / 2), torch.zeros(1)))
    d, h, w = _indices()
    torch.testing.assert_close(v90, vol[:, :, N - 1 - h, N - 1 - d, N - 1 - w], rtol=0, atol=1e-5)
    torch.testing.assert_close(v90, v0[:, :, w, h, N - 1 - d], rtol=0, atol=1e-5)


@pytest.mark.parametrize("az_deg, el_deg", [(30.0, 20.0), (-120.0, 45.0), (200.0, 10.0)])
def test_one_lit_voxel_moves_where_the_closed_form_says(az_deg, el_deg):
    """A feature at world point p appears at camera-frame point R^T p, R = the camera's axes (look-at)."""
    n = 16
    vol = torch.zeros(1, 1, n, n, n)
    iz, iy, ix = 3, 11, 5
    vol[0, 0, iz, iy, ix] = 1.0
    centre = lambda i: -1.0 + (i + 0.5) * 2.0 / n  # noqa: E731
    p_world = torch.tensor([centre(ix), centre(iy), centre(iz)])
    az, el = torch.tensor([math.radians(az_deg)]), torch.tensor([math.radians(el_deg)])
    R = look_at(spherical_to_cartesian(az, el, 1.0), torch.zeros(3))[0, :3, :3]  # columns: right, down, forward
    torch.testing.assert_close(rotation_from_angles(az, el)[0], R)
    p_cam = R.T @ p_world
    expected = [int(round(((c + 1.0) * n / 2.0 - 0.5).item())) for c in p_cam]  # (w, h, d)
    out = rotate_volume(vol, R[None])[0, 0]
    found = torch.nonzero(out == out.max())[0].tolist()  # (d, h, w)
    assert found == [expected[2], expected[1], expected[0]]
    assert 0.2 < float(out.max()) <= 1.0 + 1e-6  # trilinear spreads one voxel over at most its 8 neighbours
    assert float(out.sum()) == pytest.approx(1.0, abs=0.15)  # a rotation keeps the mass (up to resampling)


def _generator(res=16):
    synthesis = HoloSynthesis(6, resolution=res, base_channels=16, volume_resolution=8, volume_channels=8,
                              projection_channels=16, image_channels=8)
    intr = Intrinsics.from_fov(math.radians(40.0), res, res)
    return HoloGenerator(synthesis, intr, make_pose_sampler("sphere", radius=2.5),
                         torch.tensor([[-1.0] * 3, [1.0] * 3]), shape_dim=4, appearance_dim=2)


def test_shapes_range_no_depth_and_every_parameter_gets_a_gradient():
    G = _generator()
    g = torch.Generator().manual_seed(0)
    zs, za = G.sample_latents(3, g)
    out = G.render(zs, za, G.sample_poses(3, g))
    assert out["rgb"].shape == (3, 3, 16, 16) and out["depth"] is None and out["opacity"] is None
    assert float(out["rgb"].detach().min()) >= 0.0 and float(out["rgb"].detach().max()) <= 1.0
    assert G.synthesis.canonical(torch.cat([zs, za], -1)).shape == (3, 8, 8, 8, 8)
    out["rgb"].square().mean().backward()
    for name, p in G.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    patches = G.render(zs, za, G.sample_poses(3, g), torch.zeros(3, 4, 4, 2))
    assert patches["rgb"].shape == (3, 3, 4, 4)
    with pytest.raises(ValueError, match="resolution"):
        HoloSynthesis(6, resolution=12, volume_resolution=8)


def test_the_pose_turns_the_object_and_nothing_else_changes_the_image():
    G = _generator().eval()
    zs, za = G.sample_latents(1, torch.Generator().manual_seed(0))
    eye = lambda az: spherical_to_cartesian(torch.tensor([math.radians(az)]), torch.tensor([0.3]), 2.5)  # noqa: E731
    a = look_at(eye(10.0), torch.zeros(3))
    far = look_at(eye(10.0) * 1.6, torch.zeros(3))  # same angles, farther away: HoloGAN sees angles only
    b = look_at(eye(100.0), torch.zeros(3))
    with torch.no_grad():
        ia, ifar, ib = (G.render(zs, za, c)["rgb"] for c in (a, far, b))
        chunked = G.render(zs.expand(2, -1), za.expand(2, -1), torch.cat([a, b]), chunk=256)["rgb"]
    torch.testing.assert_close(ifar, ia, rtol=0, atol=1e-5)
    assert float((ib - ia).abs().mean()) > 1e-3
    torch.testing.assert_close(chunked, torch.cat([ia, ib]), rtol=1e-5, atol=1e-6)


def test_adain_normalises_then_applies_the_code_style():
    layer = AdaIN(3, 2)
    with torch.no_grad():
        layer.affine.weight.zero_()
        layer.affine.bias.copy_(torch.tensor([1.0, 0.0, -0.5, 0.2, 0.0, 3.0]))  # gamma, beta
    x = torch.randn(2, 3, 4, 4, 4) * 5 + 7
    y = layer(x, torch.randn(2, 2))
    mean, std = y.mean((2, 3, 4)), y.std((2, 3, 4), unbiased=False)
    torch.testing.assert_close(mean, torch.tensor([[0.2, 0.0, 3.0]] * 2), rtol=0, atol=1e-4)
    torch.testing.assert_close(std, torch.tensor([[2.0, 1.0, 0.5]] * 2), rtol=0, atol=1e-3)
