"""Pose samplers (anerf.geometry.poses), spherical coordinates (anerf.geometry.spherical), video paths and the
LLFF spiral (anerf.geometry.camera_paths)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy import stats

from anerf.geometry.conventions import check_poses, opencv_to_opengl, opengl_to_opencv
from anerf.geometry.camera_paths import average_pose, llff_spiral_path, orbit_poses, spiral_poses
from anerf.geometry.poses import (
    GaussianSampler,
    GRAFPriorSampler,
    HemisphereSampler,
    PoseSampler,
    RangeSampler,
    SphereSampler,
    available_pose_samplers,
    canonical_view,
    make_pose_sampler,
    register_pose_sampler,
    sample_gaussian,
    sample_graf_prior,
    sample_hemisphere,
    sample_radius,
    sample_ranges,
    sample_sphere,
    unregister_pose_sampler,
)
from anerf.geometry.spherical import pose_angles, poses_looking_at, spherical_to_cartesian

N_BIG = 200_000


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def assert_valid_looking_at(c2w: torch.Tensor, target, tol: float = 1e-5) -> None:
    """Proper rotations, and each optical axis (c2w[:, :3, 2] through the centre) passes the target."""
    assert torch.isfinite(c2w).all()
    assert check_poses(c2w, atol=1e-5) == []
    target = torch.as_tensor(target, dtype=c2w.dtype).expand(c2w.shape[0], 3)
    to_target = target - c2w[:, :3, 3]
    axis = c2w[:, :3, 2]
    # Distance from the target to the optical axis, and the target is in front.
    miss = torch.linalg.cross(to_target, axis, dim=-1).norm(dim=-1)
    assert miss.max().item() < tol
    assert ((to_target * axis).sum(-1) > 0).all()


# ----------------------------------------------------------------------------- distributions
def test_uniform_sphere_moments():
    p = sample_sphere(N_BIG, generator=gen(1))
    assert p.shape == (N_BIG, 3) and p.dtype == torch.float32
    torch.testing.assert_close(p.norm(dim=-1), torch.ones(N_BIG), atol=1e-6, rtol=0)
    p64 = p.double()
    tol = 5.0 / math.sqrt(N_BIG)
    assert p64.mean(0).abs().max() < tol
    second = p64.T @ p64 / N_BIG  # E[x x^T] = I / 3 for a uniform direction
    assert (second - torch.eye(3, dtype=torch.float64) / 3).abs().max() < tol
    # z uniform on [-1, 1] (Archimedes) and azimuth uniform.
    assert stats.kstest(p64[:, 2].numpy(), stats.uniform(-1, 2).cdf).pvalue > 1e-3
    az, el, r = pose_angles(poses_looking_at(p[:20_000] * 3.0))
    assert stats.kstest(az.double().numpy(), stats.uniform(-math.pi, 2 * math.pi).cdf).pvalue > 1e-3


def test_hemisphere_above_horizon_and_uniform_in_area():
    p = sample_hemisphere(N_BIG, radius=2.0, generator=gen(2))
    assert (p[:, 2] >= 0).all()
    torch.testing.assert_close(p.norm(dim=-1), torch.full((N_BIG,), 2.0), atol=1e-5, rtol=0)
    z = (p[:, 2] / 2.0).double()
    assert abs(z.mean().item() - 0.5) < 5.0 * math.sqrt(1 / 12 / N_BIG)
    assert stats.kstest(z.numpy(), stats.uniform(0, 1).cdf).pvalue > 1e-3
    assert p[:, :2].double().mean(0).abs().max() < 5.0 * 2.0 / math.sqrt(N_BIG)


@pytest.mark.parametrize("uniform_area", [True, False])
def test_ranges_stay_in_range_and_follow_their_density(uniform_area):
    az_r, el_r = (-0.5, 1.2), (-0.3, 0.9)
    p = sample_ranges(50_000, az_r, el_r, radius=(1.0, 3.0), uniform_area=uniform_area, generator=gen(3))
    az, el, r = pose_angles(poses_looking_at(p))
    eps = 1e-5
    assert az.min() >= az_r[0] - eps and az.max() <= az_r[1] + eps
    assert el.min() >= el_r[0] - eps and el.max() <= el_r[1] + eps
    assert r.min() >= 1.0 - eps and r.max() <= 3.0 + eps
    assert stats.kstest(az.double().numpy(), stats.uniform(az_r[0], az_r[1] - az_r[0]).cdf).pvalue > 1e-3
    if uniform_area:
        lo, hi = math.sin(el_r[0]), math.sin(el_r[1])
        assert stats.kstest(torch.sin(el).double().numpy(), stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3
    else:
        assert stats.kstest(el.double().numpy(), stats.uniform(el_r[0], el_r[1] - el_r[0]).cdf).pvalue > 1e-3
        # ...which is *not* uniform in area.
        lo, hi = math.sin(el_r[0]), math.sin(el_r[1])
        assert stats.kstest(torch.sin(el).double().numpy(), stats.uniform(lo, hi - lo).cdf).pvalue < 1e-6
    # Radius uniform in r by default.
    assert stats.kstest(r.double().numpy(), stats.uniform(1.0, 2.0).cdf).pvalue > 1e-3


def test_radius_uniform_volume():
    r = sample_radius(50_000, (1.0, 2.0), radius_uniform_volume=True, generator=gen(4)).double()
    assert r.min() >= 1.0 and r.max() <= 2.0 + 1e-6
    cdf = lambda x: (np.clip(x, 1, 2) ** 3 - 1.0) / 7.0  # noqa: E731
    assert stats.kstest(r.numpy(), cdf).pvalue > 1e-3
    assert (sample_radius(5, 1.5) == 1.5).all()


def test_graf_prior_polar_angle():
    v_range = (0.1, 0.4)
    p = sample_graf_prior(N_BIG, (0.0, 1.0), v_range, generator=gen(5)).double()
    cos_phi = p[:, 2]  # unit radius: z = cos(polar angle)
    lo, hi = 1 - 2 * v_range[1], 1 - 2 * v_range[0]
    assert cos_phi.min() >= lo - 1e-6 and cos_phi.max() <= hi + 1e-6
    assert stats.kstest(cos_phi.numpy(), stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3
    # Default v in [0, 0.5] is the upper hemisphere, uniform in area like sample_hemisphere.
    q = sample_graf_prior(20_000, generator=gen(6))
    assert (q[:, 2] >= -1e-7).all()
    assert stats.kstest(q[:, 2].double().numpy(), stats.uniform(0, 1).cdf).pvalue > 1e-3
    # u in [0, 0.25] keeps theta = 2 pi u in the first quadrant.
    w = sample_graf_prior(1000, (0.0, 0.25), generator=gen(7))
    assert (w[:, 0] >= -1e-7).all() and (w[:, 1] >= -1e-7).all()


def test_gaussian_mean_std_clamp_truncate():
    mean_az, mean_el, s_az, s_el = 0.7, 0.2, 0.3, 0.1
    p = sample_gaussian(N_BIG, mean_az, mean_el, s_az, s_el, radius=2.5, generator=gen(8))
    az, el, r = pose_angles(poses_looking_at(p))
    torch.testing.assert_close(r, torch.full_like(r, 2.5), atol=1e-5, rtol=0)
    tol = 5.0 / math.sqrt(N_BIG)
    assert abs(az.double().mean() - mean_az) < tol * s_az and abs(az.double().std() - s_az) < tol * s_az
    assert abs(el.double().mean() - mean_el) < tol * s_el and abs(el.double().std() - s_el) < tol * s_el

    # Clamping piles mass on the bound; truncation does not, and stays inside.
    bounds = (0.0, 0.25)
    clamped = sample_gaussian(20_000, 0.0, mean_el, 0.3, s_el, elevation_range=bounds, generator=gen(9))
    _, el_c, _ = pose_angles(poses_looking_at(clamped))
    assert el_c.min() >= -1e-6 and el_c.max() <= 0.25 + 1e-6
    assert ((el_c - 0.25).abs() < 1e-5).double().mean() > 0.2  # P(el > 0.25) ~ 0.31
    trunc = sample_gaussian(20_000, 0.0, mean_el, 0.3, s_el, elevation_range=bounds, truncate=True,
                            generator=gen(9))
    _, el_t, _ = pose_angles(poses_looking_at(trunc))
    assert el_t.min() >= -1e-6 and el_t.max() <= 0.25 + 1e-6
    assert ((el_t - 0.25).abs() < 1e-5).double().mean() < 0.01
    ref = stats.truncnorm((0.0 - mean_el) / s_el, (0.25 - mean_el) / s_el, loc=mean_el, scale=s_el)
    assert stats.kstest(el_t.double().numpy(), ref.cdf).pvalue > 1e-3


# ----------------------------------------------------------------------------- determinism, devices
ALL_SAMPLERS = [
    SphereSampler(radius=2.0),
    HemisphereSampler(radius=(1.5, 2.5), radius_uniform_volume=True),
    RangeSampler(azimuth_range=(0.0, math.pi), elevation_range=(0.1, 0.8), uniform_area=False, radius=3.0),
    GaussianSampler(mean_azimuth=1.0, std_azimuth=0.2, elevation_range=(-0.2, 0.5), truncate=True,
                    radius=(2.0, 3.0), target=(0.1, -0.2, 0.3)),
    GRAFPriorSampler(u_range=(0.0, 0.5), v_range=(0.0, 0.45), radius=4.0, target=(1.0, 0.0, 0.5)),
]


@pytest.mark.parametrize("sampler", ALL_SAMPLERS, ids=lambda s: s.name)
def test_samplers_deterministic_valid_and_round_trip(sampler: PoseSampler):
    a = sampler.sample(500, generator=gen(10))
    b = sampler.sample(500, generator=gen(10))
    c = sampler.sample(500, generator=gen(11))
    assert a.shape == (500, 4, 4) and a.dtype == torch.float32
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    assert_valid_looking_at(a, sampler.target)
    # Radius about the target respected.
    _, _, r = pose_angles(a, sampler.target)
    r0, r1 = sampler.radius if isinstance(sampler.radius, tuple) else (sampler.radius, sampler.radius)
    assert r.min() >= r0 - 1e-5 and r.max() <= r1 + 1e-5
    # describe() is JSON and rebuilds an identical sampler.
    desc = json.loads(json.dumps(sampler.describe()))
    assert desc["name"] == sampler.name
    again = make_pose_sampler(desc["name"], **desc["options"])
    assert type(again) is type(sampler) and again.describe() == desc
    assert torch.equal(again.sample(500, generator=gen(10)), a)
    # dtype argument.
    d = sampler.sample(7, generator=gen(10), dtype=torch.float64)
    assert d.dtype == torch.float64
    assert_valid_looking_at(d, sampler.target, tol=1e-10)


def test_functions_deterministic_and_match_samplers():
    for fn in (sample_sphere, sample_hemisphere, sample_ranges, sample_gaussian, sample_graf_prior):
        x, y, z = fn(100, generator=gen(0)), fn(100, generator=gen(0)), fn(100, generator=gen(1))
        assert x.shape == (100, 3) and torch.equal(x, y) and not torch.equal(x, z)
    s = RangeSampler(azimuth_range=(0.0, 1.0), elevation_range=(0.0, 0.5), radius=2.0)
    torch.testing.assert_close(s.sample_positions(64, gen(3)),
                               sample_ranges(64, (0.0, 1.0), (0.0, 0.5), 2.0, generator=gen(3)))
    assert sample_sphere(0).shape == (0, 3) and SphereSampler().sample(0).shape == (0, 4, 4)


def test_poses_at_exact_poles_are_finite():
    pos = spherical_to_cartesian(torch.tensor([0.0, 1.0, 0.0]), torch.tensor([math.pi / 2, -math.pi / 2, 0.3]),
                                 2.0)
    c2w = poses_looking_at(pos)
    assert_valid_looking_at(c2w, (0.0, 0.0, 0.0))
    for el in (math.pi / 2, -math.pi / 2):
        orbit = orbit_poses(8, radius=3.0, elevation=el)
        assert_valid_looking_at(orbit, (0.0, 0.0, 0.0))
    s = RangeSampler(elevation_range=(math.pi / 2, math.pi / 2), radius=1.0)
    assert_valid_looking_at(s.sample(4, gen(0)), (0.0, 0.0, 0.0))


def test_up_vector_sets_roll():
    c2w = poses_looking_at(sample_ranges(100, elevation_range=(-1.0, 1.0), generator=gen(0)) * 3.0)
    # Image "up" (-y) has a non-negative world-z component; x is horizontal (z up world).
    assert (-c2w[:, 2, 1] >= -1e-6).all()
    assert c2w[:, 2, 0].abs().max() < 1e-6


# ----------------------------------------------------------------------------- paths
def test_orbit_radius_and_elevation_exact():
    target = (0.5, -1.0, 0.25)
    c2w = orbit_poses(36, radius=2.5, elevation=math.radians(20.0), azimuth_start=0.3, target=target)
    assert c2w.shape == (36, 4, 4)
    assert_valid_looking_at(c2w, target)
    az, el, r = pose_angles(c2w, target)
    torch.testing.assert_close(r, torch.full_like(r, 2.5), atol=1e-6, rtol=0)
    torch.testing.assert_close(el, torch.full_like(el, math.radians(20.0)), atol=1e-6, rtol=0)
    steps = torch.remainder(torch.diff(az.double()), 2 * math.pi)
    torch.testing.assert_close(steps, torch.full_like(steps, 2 * math.pi / 36), atol=1e-5, rtol=0)
    assert abs(az[0].item() - 0.3) < 1e-6
    closed = orbit_poses(5, radius=1.0, elevation=0.0, endpoint=True)
    torch.testing.assert_close(closed[0], closed[-1], atol=1e-6, rtol=0)


@pytest.mark.parametrize("mode", ["oscillate", "ramp"])
def test_spiral(mode):
    e0, e1 = 0.1, 0.9
    c2w = spiral_poses(100, radius=3.0, elevation_range=(e0, e1), turns=2, mode=mode, endpoint=True)
    assert_valid_looking_at(c2w, (0.0, 0.0, 0.0))
    az, el, r = pose_angles(c2w)
    torch.testing.assert_close(r, torch.full_like(r, 3.0), atol=1e-5, rtol=0)
    assert el.min() >= e0 - 1e-5 and el.max() <= e1 + 1e-5
    total = torch.remainder(torch.diff(az.double()), 2 * math.pi).sum()
    assert abs(total.item() - 4 * math.pi) < 1e-4
    if mode == "ramp":
        assert abs(el[0].item() - e0) < 1e-5 and abs(el[-1].item() - e1) < 1e-5
        assert (torch.diff(el) > 0).all()
    else:
        assert el.max() > e1 - 1e-3 and el.min() < e0 + 1e-3


# -- an independent NumPy transcription of NeRF's load_llff.py (OpenGL camera axes)
def _np_normalize(x):
    return x / np.linalg.norm(x)


def _np_viewmatrix(z, up, pos):
    vec2 = _np_normalize(z)
    vec0 = _np_normalize(np.cross(up, vec2))
    vec1 = _np_normalize(np.cross(vec2, vec0))
    return np.stack([vec0, vec1, vec2, pos], 1)


def _np_poses_avg(poses):
    center = poses[:, :3, 3].mean(0)
    vec2 = _np_normalize(poses[:, :3, 2].sum(0))
    up = poses[:, :3, 1].sum(0)
    return _np_viewmatrix(vec2, up, center)


def _np_render_path_spiral(c2w, up, rads, focal, zrate, rots, n):
    out = []
    rads = np.array(list(rads) + [1.0])
    for theta in np.linspace(0.0, 2.0 * np.pi * rots, n + 1)[:-1]:
        c = np.dot(c2w[:3, :4], np.array([np.cos(theta), -np.sin(theta), -np.sin(theta * zrate), 1.0]) * rads)
        z = _np_normalize(c - np.dot(c2w[:3, :4], np.array([0, 0, -focal, 1.0])))
        out.append(_np_viewmatrix(z, up, c))
    return np.stack(out), c2w[:3, :4] @ np.array([0, 0, -focal, 1.0])


def _np_llff_spiral(poses, bds, n_views=120, n_rots=2, zrate=0.5, path_zflat=False):
    c2w = _np_poses_avg(poses)
    up = _np_normalize(poses[:, :3, 1].sum(0))
    close_depth, inf_depth = bds.min() * 0.9, bds.max() * 5.0
    dt = 0.75
    focal = 1.0 / ((1.0 - dt) / close_depth + dt / inf_depth)
    rads = np.percentile(np.abs(poses[:, :3, 3]), 90, 0)
    c2w_path = c2w.copy()
    if path_zflat:
        zloc = -close_depth * 0.1
        c2w_path[:3, 3] = c2w_path[:3, 3] + zloc * c2w_path[:3, 2]
        rads[2] = 0.0
        n_rots = 1
        n_views //= 2
    return _np_render_path_spiral(c2w_path, up, rads, focal, zrate, n_rots, n_views)


def _np_recenter(poses):
    bottom = np.array([0, 0, 0, 1.0])
    avg = np.concatenate([_np_poses_avg(poses), bottom[None]], 0)
    return np.linalg.inv(avg) @ poses


def _forward_facing_gl(seed: int, n: int = 20) -> np.ndarray:
    """LLFF-like OpenGL camera-to-world poses: cameras spread on a plane, looking roughly along -z."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        axis = rng.normal(size=3)
        angle = rng.uniform(0.0, 0.15)
        poses[i, :3, :3] = _np_rot(axis, angle)
        poses[i, :3, 3] = rng.normal(size=3) * np.array([0.6, 0.4, 0.1])
    return poses


def _np_rot(axis, angle):
    k = _np_normalize(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


@pytest.mark.parametrize("path_zflat", [False, True])
def test_llff_spiral_matches_opengl_reference(path_zflat):
    gl = _np_recenter(_forward_facing_gl(0))
    bds = np.random.default_rng(1).uniform(2.0, 10.0, size=(gl.shape[0], 2))
    bds.sort(axis=1)
    ref, ref_focus = _np_llff_spiral(gl, bds, path_zflat=path_zflat)

    cv = opengl_to_opencv(torch.from_numpy(gl))
    path = llff_spiral_path(cv, torch.from_numpy(bds), path_zflat=path_zflat)
    n_expected = 60 if path_zflat else 120
    assert path.shape == (n_expected, 4, 4) and path.dtype == torch.float64
    path_gl = opencv_to_opengl(path).numpy()
    np.testing.assert_allclose(path_gl[:, :3, 3], ref[:, :3, 3], atol=1e-10)  # camera centres
    np.testing.assert_allclose(-path_gl[:, :3, 2], -ref[:, :3, 2], atol=1e-10)  # viewing directions
    np.testing.assert_allclose(path_gl[:, :3, :3], ref[:, :3, :3], atol=1e-10)  # roll too
    assert_valid_looking_at(path, torch.from_numpy(ref_focus), tol=1e-9)


def test_llff_spiral_is_rigidly_equivariant_and_float32():
    cv = opengl_to_opencv(torch.from_numpy(_forward_facing_gl(2)))  # not recentred
    bds = torch.tensor([[2.0, 8.0]]).double().expand(cv.shape[0], 2)
    rot = torch.from_numpy(_np_rot(np.array([0.3, -1.0, 0.5]), 1.1))
    world = torch.eye(4, dtype=torch.float64)
    world[:3, :3], world[:3, 3] = rot, torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    a = llff_spiral_path(cv, bds, n_frames=30, n_rots=1.5)
    b = llff_spiral_path(world @ cv, bds, n_frames=30, n_rots=1.5)
    torch.testing.assert_close(b, world @ a, atol=1e-10, rtol=0)
    # Every camera looks at the focus point ahead of the average camera.
    avg = average_pose(cv)
    focal = 1.0 / (0.25 / (0.9 * 2.0) + 0.75 / (5.0 * 8.0))
    assert_valid_looking_at(a, avg[:3, 3] + focal * avg[:3, 2], tol=1e-9)
    f32 = llff_spiral_path(cv.float(), bds.float(), n_frames=30, n_rots=1.5)
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), a, atol=1e-4, rtol=0)


def test_average_pose_matches_llff_poses_avg():
    gl = _forward_facing_gl(3)
    avg_cv = average_pose(opengl_to_opencv(torch.from_numpy(gl)))
    np.testing.assert_allclose(opencv_to_opengl(avg_cv).numpy()[:3], _np_poses_avg(gl), atol=1e-12)
    assert check_poses(avg_cv[None]) == []


# ----------------------------------------------------------------------------- registry, options
def test_registry_names_and_hook():
    assert {"sphere", "hemisphere", "ranges", "gaussian", "grafprior"} <= set(available_pose_samplers())

    class RingSampler(PoseSampler):
        def _offsets(self, n, generator, dtype, device):
            az = 2 * math.pi * torch.rand(n, generator=generator, dtype=dtype, device=device)
            return self._scaled(spherical_to_cartesian(az, torch.zeros_like(az)), generator, dtype, device)

    register_pose_sampler("test-ring", RingSampler)
    try:
        s = make_pose_sampler("test-ring", radius=2.0)
        assert s.describe()["name"] == "test-ring"
        assert_valid_looking_at(s.sample(10, gen(0)), (0.0, 0.0, 0.0))
        with pytest.raises(ValueError, match="already registered"):
            register_pose_sampler("test-ring", SphereSampler)
    finally:
        unregister_pose_sampler("test-ring")
        assert "test-ring" not in available_pose_samplers()


@pytest.mark.parametrize(
    "name, options, option",
    [
        ("sphere", {"radius": -1.0}, "radius"),
        ("sphere", {"radius": 0.0}, "radius"),
        ("hemisphere", {"radius": (3.0, 2.0)}, "radius"),
        ("hemisphere", {"radius": (-1.0, 2.0)}, "radius"),
        ("ranges", {"azimuth_range": (1.0, 0.0)}, "azimuth_range"),
        ("ranges", {"azimuth_range": (0.0, 7.0)}, "azimuth_range"),
        ("ranges", {"elevation_range": (0.5, 0.2)}, "elevation_range"),
        ("ranges", {"elevation_range": (0.0, 2.0)}, "elevation_range"),
        ("gaussian", {"std_azimuth": -0.1}, "std_azimuth"),
        ("gaussian", {"mean_elevation": 2.0}, "mean_elevation"),
        ("gaussian", {"elevation_range": (0.3, 0.1)}, "elevation_range"),
        ("grafprior", {"v_range": (0.6, 0.2)}, "v_range"),
        ("grafprior", {"u_range": (0.0, 1.5)}, "u_range"),
        ("sphere", {"target": (0.0, 1.0)}, "target"),
        ("sphere", {"up": (0.0, 0.0, 0.0)}, "up"),
        ("sphere", {"azimuth_range": (0.0, 1.0)}, "azimuth_range"),  # not an option of 'sphere'
    ],
)
def test_bad_options_raise_naming_the_option(name, options, option):
    with pytest.raises(ValueError, match=option):
        make_pose_sampler(name, **options)


def test_unknown_sampler_lists_valid_names():
    with pytest.raises(ValueError, match="unknown pose sampler 'nope'.*'grafprior'.*'sphere'"):
        make_pose_sampler("nope")


def test_bad_function_arguments():
    with pytest.raises(ValueError, match="radius"):
        sample_sphere(4, radius=-2.0)
    with pytest.raises(ValueError, match="elevation_range"):
        sample_ranges(4, elevation_range=(1.0, 0.0))
    with pytest.raises(ValueError, match="elevation"):
        orbit_poses(4, radius=1.0, elevation=2.0)
    with pytest.raises(ValueError, match="mode"):
        spiral_poses(4, mode="zigzag")
    with pytest.raises(ValueError, match="n"):
        sample_sphere(-1)


def test_optical_axes_focus_recovers_the_target():
    from anerf.geometry import look_at, optical_axes_focus

    g = torch.Generator().manual_seed(0)
    target = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    c2w = look_at(torch.randn(20, 3, generator=g, dtype=torch.float64) * 3, target)
    torch.testing.assert_close(optical_axes_focus(c2w), target)
    # parallel axes (no convergence): the mean centre
    eyes = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]], dtype=torch.float64)
    parallel = look_at(eyes, eyes + torch.tensor([0.0, 0, 1.0], dtype=torch.float64), up=(0.0, -1.0, 0.0))
    torch.testing.assert_close(optical_axes_focus(parallel), eyes.mean(0))


def test_canonical_view_is_the_priors_median_view_across_the_azimuth_seam():
    # azimuths 3.0 .. 3.6 rad straddle +-pi, where pose_angles wraps: the median is taken on the circle
    s = RangeSampler(azimuth_range=(3.0, 3.6), elevation_range=(0.2, 0.4), radius=2.0, target=(0.0, 0.0, 0.5))
    az, el, radius, tz = canonical_view(s)
    assert abs(math.remainder(az - 3.3, 2 * math.pi)) < 0.03
    assert 0.25 < el < 0.35 and radius == pytest.approx(2.0) and tz == 0.5
    assert canonical_view(s) == (az, el, radius, tz)  # drawn from seed 0: the same view every time
