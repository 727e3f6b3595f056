"""Rays: pixel grids, subsets, GRAF patches (and matching image sampling), NDC, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.geometry import Cameras, Intrinsics, look_at
from anerf.geometry.rays import (
    ndc_rays, patch_grid_to_pixels, pixel_grid, random_pixels, rays_from_cameras, rays_from_intrinsics,
    sample_image_patches, sample_image_pixels, sample_patch_grid,
)

DT = torch.float64


def test_pixel_grid_is_row_major_pixel_centres():
    grid = pixel_grid(3, 4)
    assert grid.shape == (12, 2)
    assert grid[0].tolist() == [0.0, 0.0] and grid[1].tolist() == [1.0, 0.0] and grid[4].tolist() == [0.0, 1.0]
    assert grid[-1].tolist() == [3.0, 2.0]


def test_centre_ray_is_the_optical_axis_and_corners_span_the_fov():
    intr = Intrinsics.from_fov(torch.tensor(1.2, dtype=DT), 65, 33)
    c2w = look_at(torch.tensor([[2.0, -3.0, 1.0]], dtype=DT))
    rays = rays_from_intrinsics(intr, c2w)
    assert rays.shape == (1, 65 * 33)
    centre = rays.directions[0, 16 * 65 + 32]
    torch.testing.assert_close(centre, c2w[0, :3, 2])
    assert rays.z_scale[0, 16 * 65 + 32].item() == pytest.approx(1.0)
    # the outer edge of pixel 0 is at u = -0.5; the fov spans edge to edge
    edges = torch.tensor([[[-0.5, 16.0], [64.5, 16.0]]], dtype=DT)
    r = rays_from_intrinsics(intr, c2w, edges)
    angle = torch.arccos((r.directions[0, 0] * r.directions[0, 1]).sum())
    assert angle.item() == pytest.approx(1.2, rel=1e-9)


def test_random_pixels_are_distinct_and_deterministic():
    a = random_pixels(3, 50, 8, 10, generator=torch.Generator().manual_seed(0))
    b = random_pixels(3, 50, 8, 10, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b)
    for img in a:
        index = img[:, 1] * 10 + img[:, 0]
        assert index.unique().numel() == 50
    assert a[..., 0].max() <= 9 and a[..., 1].max() <= 7 and a.min() >= 0
    with pytest.raises(ValueError, match="distinct pixels"):
        random_pixels(1, 81, 8, 10)


def test_sample_image_pixels_gathers_the_right_colours():
    images = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(2, 3, 4, 5)
    pix = torch.tensor([[[0, 0], [4, 3], [2, 1]], [[1, 2], [0, 3], [4, 0]]], dtype=torch.float32)
    got = sample_image_pixels(images, pix)
    for b in range(2):
        for n in range(3):
            u, v = int(pix[b, n, 0]), int(pix[b, n, 1])
            torch.testing.assert_close(got[b, n], images[b, :, v, u])


def test_patch_grid_scale_shift_and_bounds():
    g = torch.Generator().manual_seed(1)
    grid = sample_patch_grid(256, 8, min_scale=0.25, max_scale=0.8, generator=g)
    assert grid.shape == (256, 8, 8, 2)
    assert grid.min() >= -1 - 1e-6 and grid.max() <= 1 + 1e-6  # the patch stays inside the image
    extent = (grid[:, 0, -1, 0] - grid[:, 0, 0, 0]) / 2  # the scale of each patch
    assert extent.min() >= 0.25 - 1e-6 and extent.max() <= 0.8 + 1e-6
    assert extent.std() > 0.1  # scales vary
    full = sample_patch_grid(4, 5, min_scale=1.0, max_scale=1.0)
    torch.testing.assert_close(full[0, 0, :, 0], torch.linspace(-1, 1, 5))
    with pytest.raises(ValueError, match="min_scale"):
        sample_patch_grid(1, 4, min_scale=0.0)


def test_patch_rays_and_image_samples_agree():
    """Patch rays land on exactly the pixels whose colours grid_sample returns."""
    w, h = 17, 11
    # an image whose colour encodes the pixel coordinate: bilinear sampling is exact on it
    v, u = torch.meshgrid(torch.arange(h, dtype=DT), torch.arange(w, dtype=DT), indexing="ij")
    images = torch.stack([u, v], 0)[None]
    grid = sample_patch_grid(1, 6, 0.3, 0.9, generator=torch.Generator().manual_seed(2), dtype=DT)
    pixels = patch_grid_to_pixels(grid, w, h)
    sampled = sample_image_patches(images, grid)  # (1, 2, K, K)
    torch.testing.assert_close(sampled[0].permute(1, 2, 0), pixels[0], atol=1e-9, rtol=0)
    # the rays through those pixels project back onto them
    cams = Cameras(Intrinsics.from_fov(torch.tensor(0.9, dtype=DT), w, h), look_at(torch.tensor([[0.0, -4, 1]], dtype=DT)))
    rays = rays_from_cameras(cams, pixels.reshape(1, -1, 2))
    points = rays.origins + 2.5 * rays.directions
    back, _ = cams.project(points)
    torch.testing.assert_close(back, pixels.reshape(1, -1, 2), atol=1e-9, rtol=0)


def test_ray_bundle_reshape_and_index():
    cams = Cameras(Intrinsics.from_fov(0.9, 4, 3, batch=2), look_at(torch.tensor([[0.0, -4, 1], [3.0, 0, 1]])))
    rays = rays_from_cameras(cams)
    flat = rays.flatten()
    assert flat.shape == (24,) and flat.z_scale.shape == (24,) and flat.pixels.shape == (24, 2)
    assert rays[1].shape == (12,)
    pts = flat.points_at(torch.linspace(0, 1, 5).expand(24, 5))
    assert pts.shape == (24, 5, 3)


def _nerf_ndc_opengl(h, w, focal, near, rays_o, rays_d):
    """NeRF's NDC ray mapping in OpenGL camera axes (camera looks along -z), as published."""
    t = -(near + rays_o[..., 2]) / rays_d[..., 2]
    rays_o = rays_o + t[..., None] * rays_d
    o0 = -1.0 / (w / (2.0 * focal)) * rays_o[..., 0] / rays_o[..., 2]
    o1 = -1.0 / (h / (2.0 * focal)) * rays_o[..., 1] / rays_o[..., 2]
    o2 = 1.0 + 2.0 * near / rays_o[..., 2]
    d0 = -1.0 / (w / (2.0 * focal)) * (rays_d[..., 0] / rays_d[..., 2] - rays_o[..., 0] / rays_o[..., 2])
    d1 = -1.0 / (h / (2.0 * focal)) * (rays_d[..., 1] / rays_d[..., 2] - rays_o[..., 1] / rays_o[..., 2])
    d2 = -2.0 * near / rays_o[..., 2]
    return torch.stack([o0, o1, o2], -1), torch.stack([d0, d1, d2], -1)


def test_ndc_matches_nerf_formula_in_opengl_axes():
    w, h, focal = 40, 30, 35.0
    intr = Intrinsics(torch.tensor([focal], dtype=DT), torch.tensor([focal], dtype=DT),
                      torch.tensor([(w - 1) / 2], dtype=DT), torch.tensor([(h - 1) / 2], dtype=DT), w, h)
    g = torch.Generator().manual_seed(3)
    # forward-facing cameras near the identity (OpenCV: looking along +z)
    eye = torch.randn(3, 3, generator=g, dtype=DT) * 0.2
    c2w = look_at(eye, eye + torch.tensor([0.05, -0.03, 1.0], dtype=DT), up=(0.0, -1.0, 0.0))
    rays = rays_from_intrinsics(intr, c2w)
    ndc = ndc_rays(rays, intr, near=1.0)
    flip = torch.tensor([1.0, -1.0, -1.0], dtype=DT)  # OpenCV world == OpenGL world with y, z flipped
    ref_o, ref_d = _nerf_ndc_opengl(h, w, focal, 1.0, rays.origins * flip, rays.directions * flip)
    # NDC coordinates: x agrees; y and z are the flipped ones
    torch.testing.assert_close(ndc.origins[..., 0], ref_o[..., 0])
    torch.testing.assert_close(ndc.directions[..., 0], ref_d[..., 0])
    torch.testing.assert_close(ndc.origins[..., 1], -ref_o[..., 1])
    torch.testing.assert_close(ndc.origins[..., 2], ref_o[..., 2])
    torch.testing.assert_close(ndc.directions[..., 2], ref_d[..., 2])
    # a world point on a ray maps to a point on the NDC ray, with NDC z = 1 - 2 near / z
    t = torch.tensor(7.0, dtype=DT)
    p = rays.origins + t * rays.directions
    p_ndc_z = 1.0 - 2.0 / p[..., 2]
    t_ndc = (p_ndc_z - ndc.origins[..., 2]) / ndc.directions[..., 2]
    q = ndc.origins + t_ndc[..., None] * ndc.directions
    torch.testing.assert_close(q[..., 0], 2 * focal / w * p[..., 0] / p[..., 2])
    assert (t_ndc > 0).all() and (t_ndc < 1).all()


def test_gradients_flow_through_ray_construction():
    """gradcheck (float64) with respect to intrinsics, pose and pixel positions."""
    eye = torch.tensor([[1.5, -2.0, 0.7]], dtype=DT, requires_grad=True)
    fx = torch.tensor([30.0], dtype=DT, requires_grad=True)
    cx = torch.tensor([4.2], dtype=DT, requires_grad=True)
    pix = torch.rand(1, 5, 2, dtype=DT, generator=torch.Generator().manual_seed(4)).mul(8).requires_grad_()

    def fn(eye, fx, cx, pix):
        intr = Intrinsics(fx, fx * 1.1, cx, torch.tensor([3.0], dtype=DT), 9, 7)
        rays = rays_from_intrinsics(intr, look_at(eye), pix)
        return rays.origins, rays.directions, rays.z_scale

    assert torch.autograd.gradcheck(fn, (eye, fx, cx, pix))
    # and through NDC
    def fn_ndc(eye, fx, pix):
        intr = Intrinsics(fx, fx, torch.tensor([4.0], dtype=DT), torch.tensor([3.0], dtype=DT), 9, 7)
        c2w = look_at(eye, eye + torch.tensor([0.0, 0.1, 1.0], dtype=DT), up=(0.0, -1.0, 0.0))
        out = ndc_rays(rays_from_intrinsics(intr, c2w, pix), intr)
        return out.origins, out.directions

    assert torch.autograd.gradcheck(fn_ndc, (eye, fx, pix))


def test_patch_grid_for_size_names_the_same_image_points():
    from anerf.geometry import patch_grid_for_size

    torch.manual_seed(0)
    small = torch.rand(2, 4, 8, 6)  # (B, C, H, W): 6 x 8 px
    big = small.repeat_interleave(4, 2).repeat_interleave(4, 3)  # 24 x 32 px, every pixel a 4 x 4 block
    grid = sample_patch_grid(2, 5, 0.3, 1.0, generator=torch.Generator().manual_seed(1))
    # at the small image's pixel centres a block's centre; elsewhere bilinear weights over the blocks differ,
    # so compare at the pixel centres (exact) and the grid's round trip (anywhere)
    cx = torch.linspace(-1.0, 1.0, 6)
    cy = torch.linspace(-1.0, 1.0, 8)
    gy, gx = torch.meshgrid(cy, cx, indexing="ij")
    centres = torch.stack([gx, gy], -1)[None].expand(2, -1, -1, -1)
    on_big = patch_grid_for_size(centres, (6, 8), (24, 32))
    torch.testing.assert_close(sample_image_patches(big, on_big), small, atol=1e-6, rtol=0)
    back = patch_grid_for_size(patch_grid_for_size(grid, (6, 8), (24, 32)), (24, 32), (6, 8))
    torch.testing.assert_close(back, grid, atol=1e-6, rtol=0)
    # the camera agrees: the ray through a point is the same in both images' intrinsics
    K = Intrinsics.from_fov(math.radians(50.0), 6, 8)
    p_small = patch_grid_to_pixels(grid, 6, 8).reshape(2, -1, 2)
    p_big = patch_grid_to_pixels(patch_grid_for_size(grid, (6, 8), (24, 32)), 24, 32).reshape(2, -1, 2)
    c2w = torch.eye(4).expand(2, 4, 4)
    a = rays_from_intrinsics(K, c2w, p_small).directions
    b = rays_from_intrinsics(K.resize(24, 32), c2w, p_big).directions
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="at least 2 x 2"):
        patch_grid_for_size(grid, (1, 8), (4, 32))
