"""Cameras and rays against OpenCV: projection to < 1e-4 px, rays through the points to < 1e-5; pixel footprints."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from kornia.geometry.camera import PinholeCamera

from anerf.geometry import Cameras, Intrinsics, look_at, pixel_footprint
from anerf.geometry.rays import rays_from_cameras

DT = torch.float64


def _random_scene(seed: int, n_points: int = 64):
    """A random camera pose and random points in front of it (float64)."""
    g = torch.Generator().manual_seed(seed)
    eye = torch.randn(1, 3, generator=g, dtype=DT) * 3.0
    target = torch.randn(1, 3, generator=g, dtype=DT) * 0.3
    c2w = look_at(eye, target, up=torch.tensor([0.1, -0.2, 1.0], dtype=DT))
    cam = torch.cat([torch.rand(n_points, 2, generator=g, dtype=DT) * 2 - 1,
                     torch.rand(n_points, 1, generator=g, dtype=DT) * 5 + 0.5], -1)
    cam[:, :2] *= cam[:, 2:]  # keep the points within a ~90 degree cone
    world = (c2w[0, :3, :3] @ cam.T).T + c2w[0, :3, 3]
    return c2w, cam, world


def _cv2_project(world: torch.Tensor, c2w: torch.Tensor, intr: Intrinsics) -> np.ndarray:
    w2c = torch.linalg.inv(c2w[0]).numpy()
    rvec, _ = cv2.Rodrigues(w2c[:3, :3])
    K = intr.K[0].numpy()
    pix, _ = cv2.projectPoints(world.numpy(), rvec, w2c[:3, 3], K, np.zeros(5))
    return pix[:, 0, :]


@pytest.mark.parametrize(
    "fx, fy, width, height",
    [
        (500.0, 500.0, 640, 480),
        (1e-2, 1e-2, 64, 64),  # extreme wide angle: 1/100 px focal length
        (1e5, 1e5, 640, 480),  # extreme telephoto
        (3.0, 7.0, 1, 1),  # a 1 x 1 image
        (1200.0, 900.0, 37, 211),  # non-square pixels and image
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_matches_opencv_and_rays_hit_points(fx, fy, width, height, seed):
    c2w, cam_pts, world = _random_scene(seed)
    g = torch.Generator().manual_seed(100 + seed)
    cx = (width - 1) / 2 + float(torch.randn(1, generator=g)) * width * 0.1
    cy = (height - 1) / 2 + float(torch.randn(1, generator=g)) * height * 0.1
    intr = Intrinsics(torch.tensor([fx], dtype=DT), torch.tensor([fy], dtype=DT), torch.tensor([cx], dtype=DT),
                      torch.tensor([cy], dtype=DT), width, height)
    cams = Cameras(intr, c2w)

    pixels, depth = cams.project(world[None])
    ref = _cv2_project(world, c2w, intr)
    # absolute tolerance 1e-4 px, relative for focal lengths where coordinates reach 1e5 px
    err = (pixels[0].numpy() - ref)
    assert np.all(np.abs(err) <= 1e-4 + 1e-9 * np.abs(ref)), np.abs(err).max()
    torch.testing.assert_close(depth[0], cam_pts[:, 2], rtol=1e-10, atol=1e-10)

    rays = rays_from_cameras(cams, pixels)
    t = ((world[None] - rays.origins) * rays.directions).sum(-1)
    closest = rays.origins + t[..., None] * rays.directions
    miss = (closest - world[None]).norm(dim=-1)
    assert miss.max() < 1e-5, miss.max()
    # z_scale converts distance along the ray to camera z-depth
    torch.testing.assert_close(t * rays.z_scale, depth, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(rays.directions.norm(dim=-1), torch.ones_like(t, dtype=DT))


def test_from_fov_blender_rule():
    intr = Intrinsics.from_fov(0.6911112070083618, 800, 800)
    assert intr.fx.item() == pytest.approx(400 / np.tan(0.6911112070083618 / 2))
    assert intr.fx.item() == pytest.approx(1111.1110311937682, rel=1e-6)
    assert intr.cx.item() == 399.5 and intr.cy.item() == 399.5
    assert intr.fov_x.item() == pytest.approx(0.6911112070083618, rel=1e-6)


def test_resize_keeps_pixel_edges():
    """Downscaling by 2 maps pixel edges to edges: cx 399.5 at 800 px -> 199.5 at 400 px."""
    intr = Intrinsics(torch.tensor([1000.0]), torch.tensor([800.0]), torch.tensor([399.5]),
                      torch.tensor([299.5]), 800, 600)
    half = intr.resize(400, 300)
    assert half.cx.item() == pytest.approx(199.5) and half.cy.item() == pytest.approx(149.5)
    assert half.fx.item() == pytest.approx(500.0) and half.fy.item() == pytest.approx(400.0)
    # a point's pixel position scales as s (u + 0.5) - 0.5 under the resized camera
    pt = torch.tensor([[[0.3, -0.2, 2.0]]])
    u_full = intr.project(pt)
    u_half = half.project(pt)
    torch.testing.assert_close(u_half, 0.5 * (u_full + 0.5) - 0.5)
    # kornia's PinholeCamera.scale uses c -> s c (kornia #4263); ours differs by (s - 1) / 2 px
    kcam = PinholeCamera(intr.K4, torch.eye(4)[None], torch.tensor([600.0]), torch.tensor([800.0]))
    assert kcam.scale(torch.tensor([0.5])).cx.item() == pytest.approx(199.75)


def test_crop_shifts_principal_point():
    intr = Intrinsics.from_fov(1.0, 64, 48)
    crop = intr.crop(10, 5, 20, 30)
    pt = torch.tensor([[[0.1, 0.05, 3.0]]])
    torch.testing.assert_close(crop.project(pt), intr.project(pt) - torch.tensor([10.0, 5.0]))
    assert (crop.width, crop.height) == (20, 30)


def test_kornia_round_trip():
    c2w = look_at(torch.tensor([[2.0, 1.0, 1.5], [-1.0, 3.0, 0.5]]))
    cams = Cameras(Intrinsics.from_fov(0.8, 32, 24, batch=2), c2w)
    kcam = cams.to_kornia()
    back = Cameras.from_kornia(kcam)
    torch.testing.assert_close(back.c2w, cams.c2w, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(back.intrinsics.K, cams.intrinsics.K)
    # kornia projects the same pixels as we do
    pts = torch.randn(2, 5, 3) * 0.3
    ours, _ = cams.project(pts)
    theirs = kcam.project(pts)
    torch.testing.assert_close(ours, theirs, atol=1e-4, rtol=1e-5)


def test_cameras_indexing_and_cat():
    c2w = look_at(torch.randn(4, 3) + 3.0)
    cams = Cameras(Intrinsics.from_fov(0.8, 16, 16), c2w)
    assert len(cams) == 4 and len(cams.intrinsics) == 4
    assert len(cams[1]) == 1 and len(cams[1:3]) == 2
    both = Cameras.cat([cams[:1], cams[2:]])
    torch.testing.assert_close(both.c2w, c2w[[0, 2, 3]])
    with pytest.raises(ValueError, match="image sizes"):
        Cameras.cat([cams[:1], cams[1:].resize(8, 8)])


def test_bad_intrinsics_raise():
    with pytest.raises(ValueError, match="at least 1 x 1"):
        Intrinsics.from_fov(1.0, 0, 10)
    with pytest.raises(ValueError, match="c2w"):
        Cameras(Intrinsics.from_fov(1.0, 4, 4), torch.eye(3))


def _cameras_at(distances, fov_deg=50.0, size=64):
    """Cameras at the given distances from the origin (different azimuths), looking at it."""
    eyes = torch.tensor([[d * math.cos(i), d * math.sin(i), 0.0] for i, d in enumerate(distances)])
    return Cameras(Intrinsics.from_fov(math.radians(fov_deg), size, size), look_at(eyes))


def test_pixel_footprint_median_and_clamp():
    cams = _cameras_at([2.5, 4.0, 11.0])
    fx = 32.0 / math.tan(math.radians(25.0))
    assert pixel_footprint(cams, torch.zeros(3), 1.0) == pytest.approx(3.0 / fx, rel=1e-5)
    # A camera inside the sphere: depth clamped to a tiny positive value (the bands it gives saturate:
    # tests/models/test_encoding.py).
    inside = _cameras_at([0.5])
    f = pixel_footprint(inside, (0, 0, 0), 1.0)
    assert 0 < f < 1e-6
