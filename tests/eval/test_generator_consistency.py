"""warp_consistency on an analytic scene: a textured ground plane seen by two cameras.

Colour and z-depth of each view are ray-cast here in closed form (ray / plane intersection,
procedural texture), independently of the module under test.
"""

from __future__ import annotations

import math

import pytest
import torch

from anerf.eval.generator_consistency import warp_consistency
from anerf.geometry import Cameras, Intrinsics, poses_looking_at

W, H = 48, 40


def _texture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Smooth RGB texture of the plane z = 0, values in [0.2, 0.8]."""
    return torch.stack([0.5 + 0.3 * torch.sin(2.0 * x + 0.3) * torch.cos(1.5 * y),
                        0.5 + 0.3 * torch.sin(1.7 * y - 0.5),
                        0.5 + 0.3 * torch.cos(1.3 * x + 1.1 * y)], -1)


def _cameras(eyes, targets) -> Cameras:
    eyes = torch.tensor(eyes, dtype=torch.float64)
    c2w = poses_looking_at(eyes, torch.tensor(targets, dtype=torch.float64), up=(0.0, 1.0, 0.0))
    return Cameras(Intrinsics.from_fov(math.radians(50.0), W, H, dtype=torch.float64), c2w)


def _render_plane(cams: Cameras) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(rgb (B, H, W, 3), depth (B, H, W), world hits (B, H, W, 3))`` of the plane z = 0."""
    K = cams.intrinsics.K
    j, i = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    pix = torch.stack([i, j, torch.ones_like(i)], -1)  # (H, W, 3)
    d_cam = torch.einsum("bij,hwj->bhwi", torch.linalg.inv(K), pix)  # camera-frame rays with z = 1
    R, c = cams.c2w[:, :3, :3], cams.c2w[:, :3, 3]
    d_world = torch.einsum("bij,bhwj->bhwi", R, d_cam)
    t = -c[:, None, None, 2] / d_world[..., 2]  # ray parameter at z = 0; equals the z-depth
    hits = c[:, None, None, :] + t[..., None] * d_world
    return _texture(hits[..., 0], hits[..., 1]), t, hits


def _project(cams: Cameras, pts: torch.Tensor) -> torch.Tensor:
    """World points ``(B, H, W, 3)`` -> pixels ``(B, H, W, 2)``, by hand."""
    w2c = torch.linalg.inv(cams.c2w)
    p = torch.einsum("bij,bhwj->bhwi", w2c[:, :3, :3], pts) + w2c[:, None, None, :3, 3]
    uvw = torch.einsum("bij,bhwj->bhwi", cams.intrinsics.K, p)
    return uvw[..., :2] / uvw[..., 2:]


@pytest.fixture(scope="module")
def scene():
    cams_a = _cameras([[0.3, -0.2, 3.0], [0.0, 0.5, 2.5]], [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    cams_b = _cameras([[-0.6, 0.4, 2.7], [0.7, 0.2, 2.8]], [[0.1, 0.1, 0.0], [0.0, -0.1, 0.0]])
    rgb_a, depth_a, hits_a = _render_plane(cams_a)
    rgb_b, depth_b, _ = _render_plane(cams_b)
    uv = _project(cams_b, hits_a)
    in_b = (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
    return dict(cams_a=cams_a, cams_b=cams_b, rgb_a=rgb_a, depth_a=depth_a, rgb_b=rgb_b, depth_b=depth_b,
                uv=uv, in_b=in_b)


def _run(s, **kw):
    args = dict(rgb_a=s["rgb_a"], depth_a=s["depth_a"], cams_a=s["cams_a"], rgb_b=s["rgb_b"],
                depth_b=s["depth_b"], cams_b=s["cams_b"])
    args.update(kw)
    return warp_consistency(args.pop("rgb_a"), args.pop("depth_a"), args.pop("cams_a"),
                            args.pop("rgb_b"), args.pop("depth_b"), args.pop("cams_b"), **args)


def test_consistent_scene_has_no_error_and_the_expected_overlap(scene):
    out = _run(scene)
    # only bilinear interpolation of B's texture remains: measured L1 1.8e-4, PSNR 73 dB
    assert out["l1"] < 1e-3
    assert out["psnr"] > 55.0
    assert out["median_depth_rel"] < 1e-9  # 1/z is affine on a plane: exact
    # the plane fills both views: a pixel is kept exactly when it lands inside B
    assert torch.equal(out["valid_mask"], scene["in_b"])
    expected = scene["in_b"].double().mean(dim=(1, 2))
    torch.testing.assert_close(out["valid_fraction_per_pair"], expected)
    assert 0.3 < out["valid_fraction"] < 0.95
    assert out["num_foreground"] == 2 * H * W
    assert out["num_valid"] == int(scene["in_b"].sum())
    # float32 inputs give the same answer (computed in float64)
    out32 = _run(scene, rgb_a=scene["rgb_a"].float(), depth_a=scene["depth_a"].float(),
                 rgb_b=scene["rgb_b"].float(), depth_b=scene["depth_b"].float())
    assert out32["l1"] < 1e-3 and out32["valid_fraction"] == pytest.approx(out["valid_fraction"], abs=2e-3)


def test_colour_shift_gives_the_expected_error(scene):
    out = _run(scene, rgb_b=scene["rgb_b"] + 0.1)
    assert out["l1"] == pytest.approx(0.1, abs=1e-3)
    assert out["mse"] == pytest.approx(0.01, rel=2e-2)
    assert out["psnr"] == pytest.approx(20.0, abs=0.1)
    torch.testing.assert_close(out["psnr_per_pair"], torch.full((2,), 20.0, dtype=torch.float64), atol=0.1, rtol=0)
    # one channel shifted by 0.3: L1 is its mean over channels, MSE 0.09 / 3
    shifted = scene["rgb_b"].clone()
    shifted[..., 1] += 0.3
    out = _run(scene, rgb_b=shifted)
    assert out["l1"] == pytest.approx(0.1, abs=1e-3)
    assert out["mse"] == pytest.approx(0.03, rel=2e-2)


def test_wrong_depth_is_caught(scene):
    wrong = scene["depth_a"] * 1.3
    # with the occlusion test, nearly nothing agrees in depth
    out = _run(scene, depth_a=wrong)
    assert out["valid_fraction"] < 0.02
    # without it (huge tolerance) the colours of the misplaced points disagree strongly
    loose = _run(scene, depth_a=wrong, depth_tolerance=10.0)
    assert loose["valid_fraction"] > 0.3
    # (measured: L1 0.035, PSNR 27 dB against 1.8e-4, 73 dB for the right depth)
    assert loose["l1"] > 0.02 and loose["psnr"] < 35.0
    assert loose["l1"] > 50 * _run(scene)["l1"]
    # a small depth error (1%, within the tolerance) already costs measurable colour error
    # (measured L1 1.5e-3, 8x the consistent value)
    slight = _run(scene, depth_a=scene["depth_a"] * 1.01)
    assert slight["valid_fraction"] > 0.3
    assert slight["l1"] > 3 * _run(scene)["l1"]


def test_occluded_pixels_are_skipped_not_counted(scene):
    # an occluder in B: a square at half the plane's depth, painted white
    depth_b, rgb_b = scene["depth_b"].clone(), scene["rgb_b"].clone()
    box = (slice(None), slice(12, 24), slice(18, 32))
    depth_b[box] *= 0.5
    rgb_b[box] = 1.0
    out = _run(scene, depth_b=depth_b, rgb_b=rgb_b)
    assert out["l1"] < 1e-3  # the white occluder never enters the error
    u, v = scene["uv"][..., 0], scene["uv"][..., 1]
    inside = (u > 17) & (u < 32) & (v > 11) & (v < 24)  # the box plus the 1-px interpolation band
    core = (u >= 18) & (u <= 31) & (v >= 12) & (v <= 23)
    assert not (out["valid_mask"] & core).any()
    # every A pixel landing outside the box and its band is still kept
    assert torch.equal(out["valid_mask"] | (inside & scene["in_b"]), scene["in_b"])
    assert out["valid_fraction"] < _run(scene)["valid_fraction"] - 0.05


def test_opacity_masks_and_batching(scene):
    opacity = torch.ones(2, H, W)
    opacity[:, :, : W // 2] = 0.1  # left half of A is background
    out = _run(scene, opacity_a=opacity)
    assert out["num_foreground"] == 2 * H * (W // 2)
    assert not out["valid_mask"][:, :, : W // 2].any()
    assert torch.equal(out["valid_mask"][:, :, W // 2:], scene["in_b"][:, :, W // 2:])
    # B's background: nothing can be compared
    none = _run(scene, opacity_b=torch.zeros(2, H, W, 1))
    assert none["num_valid"] == 0 and math.isnan(none["l1"]) and none["valid_fraction"] == 0.0
    # the batch is a set of independent pairs
    full = _run(scene, rgb_b=scene["rgb_b"] + 0.05)
    for k in range(2):
        one = warp_consistency(scene["rgb_a"][k], scene["depth_a"][k], scene["cams_a"][k],
                               scene["rgb_b"][k] + 0.05, scene["depth_b"][k], scene["cams_b"][k])
        assert one["l1"] == pytest.approx(float(full["l1_per_pair"][k]), rel=1e-12)
        assert one["valid_fraction"] == pytest.approx(float(full["valid_fraction_per_pair"][k]), rel=1e-12)


def test_errors(scene):
    with pytest.raises(ValueError, match="rgb_a has 2 images but rgb_b has 1"):
        _run(scene, rgb_b=scene["rgb_b"][:1])
    with pytest.raises(ValueError, match=r"depth_a has shape \(2, 40, 47\)"):
        _run(scene, depth_a=scene["depth_a"][..., :-1])
    with pytest.raises(ValueError, match=r"rgb_a must be \(B, H, W, 3\)"):
        _run(scene, rgb_a=scene["rgb_a"].permute(0, 3, 1, 2))
    with pytest.raises(ValueError, match="depth_tolerance must be positive"):
        _run(scene, depth_tolerance=0.0)
    with pytest.raises(ValueError, match="opacity_b has shape"):
        _run(scene, opacity_b=torch.ones(2, 5, 5))


def test_real_render_consistency_is_exact_without_motion_and_lower_with_it(tiny_chairs):
    from anerf.eval.generator_consistency import real_render_consistency

    # (thin parts: a kept pixel needs B's whole 2 x 2 block on the object, so 32 px, not the stored 16)
    still = real_render_consistency(tiny_chairs, 32, n=2, delta_deg=0.0)
    assert still["objects"] == 2 and still["supersample"] == 1  # never below one render per pixel
    assert still["l1"] < 1e-6 and still["psnr"] > 60.0  # the same render warped onto itself
    assert still["valid_fraction"] > 0.2
    turned = real_render_consistency(tiny_chairs, 32, n=2, delta_deg=15.0, supersample=2)
    assert turned["supersample"] == 2
    assert 15.0 < turned["psnr"] < 45.0 and 0.0 < turned["valid_fraction"] <= 1.0
