"""Offscreen mesh rendering: conventions, depth exactness, MSAA traps, colours, lifetime."""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest
import torch
import trimesh

import anerf.data.render.gl_platform as glp
from anerf.data.render import (
    LightSetup,
    MeshRenderer,
    ensure_gl_platform,
    measure_depth_sample_offset,
    pixel_rays,
    probe_gl_platform,
    render_depth_raycast,
)
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.look_at import look_at

F64 = torch.float64


# ------------------------------------------------------------------------------- helpers
def _cams(eyes, intr: Intrinsics, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> Cameras:
    eyes = torch.as_tensor(eyes, dtype=F64).reshape(-1, 3)
    return Cameras(intr.to(F64), look_at(eyes, torch.as_tensor(target, dtype=F64), torch.as_tensor(up, dtype=F64)))


def _plane(point, normal, half_size: float) -> trimesh.Trimesh:
    """A square of side ``2 half_size`` centred on ``point`` with unit ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    corners = [np.asarray(point) + half_size * (s * a + t * b) for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return trimesh.Trimesh(np.stack(corners), [[0, 1, 2], [0, 2, 3]], process=False)


def _plane_depth(cams: Cameras, point, normal) -> np.ndarray:
    """Exact z-depth of the infinite plane at the pixel centres, ``(B, H, W)`` float64."""
    origins, dirs = pixel_rays(cams)  # directions have unit optical-axis component: t = z
    n = np.asarray(normal, float)
    t = ((np.asarray(point) - origins) @ n)[:, None, None] / (dirs @ n)
    return t


def _band(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3 x 3 neighbourhood is not uniformly inside or outside ``mask (B, H, W)``."""
    p = np.pad(mask, ((0, 0), (1, 1), (1, 1)), mode="edge")
    h, w = mask.shape[1:]
    shifts = [p[:, 1 + dy: 1 + dy + h, 1 + dx: 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    return np.any(shifts, axis=0) & ~np.all(shifts, axis=0)


@pytest.fixture(scope="module")
def renderer():
    """A shared 64 x 64 flat-shaded renderer with exact (centred) raster depth."""
    with MeshRenderer(64, 64, lighting="flat", background="transparent") as r:
        yield r


# ------------------------------------------------------------------------------- platform
def test_platform_is_headless_and_probe_works():
    platform = ensure_gl_platform()
    assert platform in ("egl", "osmesa")
    assert os.environ["PYOPENGL_PLATFORM"] == platform
    assert probe_gl_platform(platform) == (True, "")
    ok, why = probe_gl_platform("no-such-platform")
    assert not ok and why


def test_platform_error_names_what_was_tried(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr(glp, "_cached", None)
    monkeypatch.delitem(sys.modules, "OpenGL", raising=False)
    monkeypatch.setattr(glp, "probe_gl_platform", lambda p: (False, f"{p} is broken"))
    with pytest.raises(RuntimeError) as err:
        glp.ensure_gl_platform()
    msg = str(err.value)
    for word in ("egl", "osmesa", "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"):
        assert word in msg


def test_platform_refuses_after_opengl_was_imported(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr(glp, "_cached", None)
    monkeypatch.setitem(sys.modules, "OpenGL", object())
    with pytest.raises(RuntimeError, match="before PYOPENGL_PLATFORM"):
        glp.ensure_gl_platform()


# ------------------------------------------------------------------------------- cameras
def _sphere_silhouette_centroid(cams: Cameras, center: np.ndarray, radius: float, sub: int = 8) -> np.ndarray:
    """``(B, 2)`` area centroid of the exact sphere's image, by ``sub x sub`` supersampling.

    Off the optical axis the image of a sphere is an ellipse whose centre lies farther out than
    the projected sphere centre (by about ``(r / d)^2`` of its distance from the principal
    point), so the projected centre alone is not the expected centroid.
    """
    fine = Intrinsics(cams.intrinsics.fx * sub, cams.intrinsics.fy * sub,
                      sub * (cams.intrinsics.cx + 0.5) - 0.5, sub * (cams.intrinsics.cy + 0.5) - 0.5,
                      cams.width * sub, cams.height * sub)
    origins, dirs = pixel_rays(Cameras(fine, cams.c2w))
    oc = origins[:, None, None, :] - center
    a, bh = (dirs * dirs).sum(-1), (dirs * oc).sum(-1)
    hit = bh**2 - a * ((oc * oc).sum(-1) - radius**2) > 0
    v, u = np.mgrid[: cams.height * sub, : cams.width * sub]
    u, v = (u + 0.5) / sub - 0.5, (v + 0.5) / sub - 0.5  # back to coarse pixel coordinates
    return np.stack([[u[m].mean(), v[m].mean()] for m in hit])


def test_sphere_projects_where_cameras_say():
    """Off-centre principal point, fx != fy, non-square image: pins the cx/cy conversion."""
    w, h = 96, 64
    intr = Intrinsics(torch.tensor([70.0, 55.0]), torch.tensor([60.0, 58.0]),
                      torch.tensor([30.3, 60.1]), torch.tensor([40.7, 22.4]), w, h)
    cams = _cams([[0.5, -3.0, 1.0], [-2.5, -2.0, -0.5]], intr)
    center, radius = np.array([0.3, 0.2, -0.25]), 0.3
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius).apply_translation(center)
    with MeshRenderer(w, h, lighting="flat", background="transparent") as r:
        r.set_mesh(sphere)
        out = r.render(cams)
    expected = _sphere_silhouette_centroid(cams, center, radius)
    projected, _ = cams.project(torch.as_tensor(center).expand(2, 1, 3))
    assert np.abs(expected - projected[:, 0].numpy()).max() < 0.5  # the ellipse shift is small
    _, cast = render_depth_raycast(sphere, cams)  # pixel-centre hits from our own K^-1 rays
    v, u = np.mgrid[:h, :w]
    centroid = lambda a: np.array([(a * u).sum() / a.sum(), (a * v).sum() / a.sum()])  # noqa: E731
    for k in range(2):
        # the depth mask samples the pixel centres, like the ray caster (a cx, cy error of
        # half a pixel would move it by 0.5 px)
        assert out.mask[k].sum() > 60
        np.testing.assert_allclose(centroid(out.mask[k].numpy()), centroid(cast[k].numpy()), atol=0.02)
        if ensure_gl_platform() == "egl":  # MSAA coverage: a sub-pixel estimate of the area
            np.testing.assert_allclose(centroid(out.alpha[k].numpy().astype(np.float64)), expected[k], atol=0.1)
        else:  # OSMesa has no MSAA; a lattice-sampled disc centroid is good to ~0.2 px
            np.testing.assert_allclose(centroid(out.mask[k].numpy()), expected[k], atol=0.2)


def test_principal_point_shift_moves_image_by_whole_pixels(renderer):
    """Shifting cx, cy by (3, -2) px shifts the rendered image by exactly (3, -2) px."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    renderer.set_mesh(sphere)
    base = Intrinsics(60.0, 60.0, 31.5, 31.5, 64, 64)
    shifted = Intrinsics(60.0, 60.0, 34.5, 29.5, 64, 64)
    a = renderer.render(_cams([[0.3, -3.0, 0.4]], base)).rgba[0]
    b = renderer.render(_cams([[0.3, -3.0, 0.4]], shifted)).rgba[0]
    assert torch.equal(a[2 + 2:-2, 2:-5], b[2:-4, 5:-2])


# ------------------------------------------------------------------------------- depth
def test_fronto_parallel_plane_depth(renderer):
    dist = 2.5
    cams = Cameras(Intrinsics.from_fov(math.radians(50), 64, 64).to(F64),
                   look_at(torch.tensor([[0.0, -dist, 0.0]], dtype=F64)))
    renderer.set_mesh(_plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 2.0))
    exact = torch.full((1, 64, 64), dist)
    raycast, hit = render_depth_raycast(_plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 2.0), cams)
    assert hit.all()
    torch.testing.assert_close(raycast, exact.float(), rtol=1e-6, atol=0)
    for mode in ("raster", "raster_centred"):
        renderer.depth_mode = mode
        out = renderer.render(cams)
        assert out.mask.all()
        torch.testing.assert_close(out.depth, exact.float(), rtol=1e-4, atol=0)
    renderer.depth_mode = "raster_centred"


def test_msaa_depth_sample_offset_on_tilted_plane():
    """Fit where pyrender's raster depth is sampled; raycast and centred raster are exact."""
    point, normal = np.array([0.1, 0.0, -0.2]), np.array([0.25, 1.0, 0.15])
    plane = _plane(point, normal, 20.0)
    intr = Intrinsics(64.0, 64.0, 31.5, 31.5, 64, 64)
    # a second camera rolled by 90 deg turns the depth gradient in the image: both du, dv fit
    cams = Cameras.cat([_cams([[0.6, -2.4, 0.7]], intr), _cams([[0.6, -2.4, 0.7]], intr, up=(1.0, 0.0, 0.0))])
    exact = _plane_depth(cams, point, normal)
    # explicit planes: the auto ones bracket the whole (huge) plane and cost depth precision
    with MeshRenderer(64, 64, lighting="flat", depth_mode="raster", znear=1.0, zfar=8.0) as r:
        r.set_mesh(plane)
        raster = r.render(cams).depth.numpy().astype(np.float64)
        r.depth_mode = "raster_centred"
        centred = r.render(cams).depth.numpy().astype(np.float64)
    inner = (slice(None), slice(2, -2), slice(2, -2))
    inv = 1.0 / exact  # affine in (u, v): its finite differences are its exact gradient
    g_u = np.gradient(inv, axis=2)[inner].ravel()
    g_v = np.gradient(inv, axis=1)[inner].ravel()
    resid = (1.0 / raster - inv)[inner].ravel()
    (du, dv), *_ = np.linalg.lstsq(np.stack([g_u, g_v], 1), resid, rcond=None)
    expected = (-0.125, 0.375) if ensure_gl_platform() == "egl" else (0.0, 0.0)  # OSMesa: no MSAA
    assert abs(du - expected[0]) < 0.05 and abs(dv - expected[1]) < 0.05, (du, dv)
    np.testing.assert_allclose(measure_depth_sample_offset(), expected, atol=0.01)
    assert np.abs(raster / exact - 1).max() > 1e-3 or expected == (0.0, 0.0)  # the offset matters
    np.testing.assert_allclose(centred[inner], exact[inner], rtol=1e-4)
    raycast, _ = render_depth_raycast(plane, cams)
    np.testing.assert_allclose(raycast.numpy(), exact, rtol=1e-4)


def test_sphere_depth_matches_ray_sphere_intersection():
    radius, center = 0.6, np.array([0.1, -0.05, 0.2])
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius).apply_translation(center)
    intr = Intrinsics(80.0, 80.0, 33.2, 30.9, 64, 64)
    cams = _cams([[1.5, -2.5, 1.0], [-2.0, 1.0, -1.5]], intr)
    origins, dirs = pixel_rays(cams)  # unnormalised: ray o + t d has z-depth t
    oc = origins[:, None, None, :] - center
    a = (dirs * dirs).sum(-1)
    bh = (dirs * oc).sum(-1)
    disc = bh**2 - a * ((oc * oc).sum(-1) - radius**2)
    hit = disc > 0
    t = (-bh - np.sqrt(np.where(hit, disc, 0.0))) / a
    # facing pixels only: a polyhedron differs from its sphere most at grazing incidence
    normal = (origins[:, None, None, :] + t[..., None] * dirs - center) / radius
    facing = hit & (-(normal * dirs).sum(-1) / np.sqrt(a) > 0.5)
    # the facets lie inside the sphere, at most `sag` from it (along a ray: sag / cos <= 2 sag)
    sag = radius - np.abs(np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles[:, 0] - center)).min()
    raycast, rc_hit = render_depth_raycast(sphere, cams)
    raycast = raycast.numpy()
    assert np.array_equal(rc_hit.numpy()[facing], np.ones(facing.sum(), bool))
    err = raycast[facing] - t[facing]
    assert (err > -1e-6).all() and (err < 2.0 * sag + 1e-6).all()
    assert np.median(err) < sag
    with MeshRenderer(64, 64, lighting="flat") as r:
        r.set_mesh(sphere)
        out = r.render(cams)
    np.testing.assert_allclose(out.depth.numpy()[facing], raycast[facing], rtol=1e-4)


def test_raster_and_raycast_masks_agree_off_the_silhouette(renderer):
    box = trimesh.creation.box((0.8, 1.0, 0.6))
    cams = _cams([[1.5, -2.0, 1.2], [-1.0, -2.5, -0.8]], Intrinsics(70.0, 66.0, 30.0, 33.0, 64, 64))
    rc_depth, rc_mask = render_depth_raycast(box, cams)
    band = _band(rc_mask.numpy())
    renderer.set_mesh(box)
    for mode in ("raster", "raster_centred"):
        renderer.depth_mode = mode
        out = renderer.render(cams)
        differ = out.mask.numpy() != rc_mask.numpy()
        assert not (differ & ~band).any(), mode
        if mode == "raster" and ensure_gl_platform() == "egl":
            assert differ.any()  # the offset sample really moves the silhouette
        else:
            assert differ.sum() <= 4  # same sample points: only ties exactly on an edge
            both = out.mask.numpy() & rc_mask.numpy() & ~band
            np.testing.assert_allclose(out.depth.numpy()[both], rc_depth.numpy()[both], rtol=1e-4)
    renderer.depth_mode = "raster_centred"


def test_raycast_backends_agree_with_near_plane_clipping():
    """The vectorised pinhole caster equals trimesh's ray casting, also from inside a box."""
    mesh = trimesh.util.concatenate([trimesh.creation.icosphere(subdivisions=2, radius=0.5),
                                     trimesh.creation.box((3.0, 3.0, 3.0))])
    intr = Intrinsics(30.0, 26.0, 13.4, 8.8, 28, 20)
    # the second camera sits inside the box, so box faces cross its camera plane (clipping)
    cams = _cams([[0.4, -1.1, 0.3], [1.2, -0.9, 0.5]], intr)
    d_pin, m_pin, f_pin = render_depth_raycast(mesh, cams, return_faces=True)
    d_tri, m_tri, f_tri = render_depth_raycast(mesh, cams, backend="trimesh", return_faces=True)
    assert m_pin.all() and torch.equal(m_pin, m_tri)
    torch.testing.assert_close(d_pin, d_tri, rtol=1e-6, atol=0)
    # a pixel centre on an edge shared by two faces may be given to either of them
    f = np.pad(f_tri.numpy(), ((0, 0), (1, 1), (1, 1)), mode="edge")
    same = np.all([f[:, 1 + dy: 21 + dy, 1 + dx: 29 + dx] == f_tri.numpy()
                   for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    assert (f_pin == f_tri).numpy()[same].all()


def test_raycast_accepts_scenes(shared_data):
    scene = trimesh.load(shared_data / "meshes" / "trimesh" / "chair_model.obj")
    assert isinstance(scene, trimesh.Scene)
    lo, hi = scene.bounds
    centre, size = (lo + hi) / 2, float((hi - lo).max())
    intr = Intrinsics.from_fov(math.radians(45), 48, 40)
    cams = _cams(centre + size * np.array([[1.2, -1.5, 0.8]]), intr, target=centre)
    depth, mask = render_depth_raycast(scene, cams)
    assert depth.shape == (1, 40, 48) and mask.any() and (~mask).any()
    assert (depth[~mask] == 0).all() and (depth[mask] > 0).all()


# ------------------------------------------------------------------------------- colour
@pytest.mark.parametrize("background,rgb", [("white", (1.0, 1.0, 1.0)), ("black", (0.0, 0.0, 0.0)),
                                            ("transparent", (0.0, 0.0, 0.0)), ((0.2, 0.4, 0.6), (0.2, 0.4, 0.6))])
def test_background_options(background, rgb):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    cams = _cams([[0.0, -3.0, 0.0]], Intrinsics.from_fov(0.6, 32, 24))
    with MeshRenderer(32, 24, background=background) as r:
        r.set_mesh(sphere)
        out = r.render(cams)
    assert out.rgba.shape == (1, 24, 32, 4) and out.rgba.dtype == torch.float32
    outside = ~out.mask[0] & (out.alpha[0] == 0)
    assert outside.sum() > 100
    torch.testing.assert_close(out.rgb[0][outside], torch.tensor(rgb).expand(int(outside.sum()), 3),
                               atol=1 / 255, rtol=0)
    assert (out.alpha[0][out.mask[0] & ~torch.from_numpy(_band(out.mask.numpy())[0])] == 1).all()
    assert (out.depth[0][~out.mask[0]] == 0).all()


def test_over_recomposites_between_backgrounds():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    cams = _cams([[0.4, -2.8, 0.9]], Intrinsics.from_fov(0.7, 48, 48))
    with MeshRenderer(48, 48, background="transparent") as r:
        r.set_mesh(sphere)
        clear = r.render(cams)
    with MeshRenderer(48, 48, background="white") as r:
        r.set_mesh(sphere)
        white = r.render(cams)
    if ensure_gl_platform() == "egl":  # OSMesa renders without MSAA: alpha is 0 or 1
        assert ((clear.alpha > 0) & (clear.alpha < 1)).any()
    torch.testing.assert_close(clear.over((1.0, 1.0, 1.0)), white.rgb, atol=2 / 255, rtol=0)
    torch.testing.assert_close(white.over((0.0, 0.0, 0.0)), clear.rgb, atol=2 / 255, rtol=0)


def test_vertex_colours_are_rendered(renderer):
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.unmerge_vertices()  # one vertex per face corner, so each face gets one flat colour
    palette = np.array([[230, 25, 25], [25, 200, 40], [30, 60, 220], [240, 200, 20], [200, 30, 200], [20, 210, 210]])
    face_group = np.argmax(np.abs(box.face_normals) * [1, 2, 3], 1) * 2 + (box.face_normals.sum(1) > 0)
    colours = np.repeat(palette[face_group], 3, axis=0)
    box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=np.c_[colours, np.full(len(colours), 255)])
    assert box.visual.kind == "vertex"
    cams = _cams([[1.8, -2.2, 1.5]], Intrinsics.from_fov(0.8, 64, 64))
    renderer.set_mesh(box)
    out = renderer.render(cams)
    _, hit, tri = render_depth_raycast(box, cams, return_faces=True)
    group = np.where(hit.numpy(), face_group[tri.numpy().clip(0)], -1)
    interior = np.ones_like(group[0], bool)
    for g in np.unique(group):  # away from every face boundary
        interior &= ~_band(group == g)[0]
    interior &= group[0] >= 0
    assert len(np.unique(group[0][interior])) == 3  # three faces in view
    got = out.rgb[0].numpy()[interior] * 255
    np.testing.assert_allclose(got, palette[group[0][interior]], atol=1.0)


def test_textured_fuze_renders_texture_colours(shared_data):
    fuze = trimesh.load(shared_data / "meshes" / "trimesh" / "fuze.obj")
    assert fuze.visual.kind == "texture"
    lo, hi = fuze.bounds
    centre, size = (lo + hi) / 2, float((hi - lo).max())
    cams = _cams(centre + size * np.array([[0.0, 0.4, 1.6]]), Intrinsics.from_fov(0.8, 64, 64), target=centre,
                 up=(0.0, 1.0, 0.0))
    with MeshRenderer(64, 64) as r:
        r.set_mesh(fuze)
        out = r.render(cams)
    rgb = out.rgb[0][out.mask[0]]
    assert len(rgb) > 150
    saturation = rgb.max(-1).values - rgb.min(-1).values
    assert (saturation > 0.2).float().mean() > 0.3  # pyrender's default material would be grey


# ------------------------------------------------------------------------------- lifetime
def test_renderer_reused_many_times_without_leaks(renderer):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    box = trimesh.creation.box((0.7, 0.7, 0.7))
    cams = _cams([[0.5, -2.5, 0.8]], Intrinsics.from_fov(0.8, 64, 64))
    fd_dir = "/proc/self/fd"
    n_fds = len(os.listdir(fd_dir)) if os.path.isdir(fd_dir) else None
    renderer.set_mesh(sphere)
    first = renderer.render(cams)
    for i in range(50):
        if i % 10 == 5:  # swapping meshes frees the previous GL buffers
            renderer.set_mesh(box)
            renderer.render(cams)
            renderer.set_mesh(sphere)
        out = renderer.render(cams)
        assert torch.equal(out.rgba, first.rgba) and torch.equal(out.depth, first.depth)
    # renderers opened and closed beside a live one must not tear it down (pyrender's
    # EGL delete_context terminates the display that every context shares)
    for _ in range(3):
        with MeshRenderer(16, 16) as other:
            other.set_mesh(box)
            other.render(Cameras(Intrinsics.from_fov(0.8, 16, 16), cams.c2w))
    assert torch.equal(renderer.render(cams).rgba, first.rgba)
    if n_fds is not None:
        assert len(os.listdir(fd_dir)) <= n_fds + 2


def test_renders_are_deterministic_and_random_lighting_is_seeded():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    cams = _cams([[0.5, -2.5, 0.8], [-2.0, -1.0, 1.0]], Intrinsics.from_fov(0.8, 40, 32))
    outs = []
    for _ in range(2):
        with MeshRenderer(40, 32) as r:
            r.set_mesh(sphere)
            outs.append(r.render(cams))
            outs.append(r.render(cams))
            seeded = [r.render(cams, generator=torch.Generator().manual_seed(s)).rgba for s in (1, 1, 2)]
    assert all(torch.equal(o.rgba, outs[0].rgba) and torch.equal(o.depth, outs[0].depth) for o in outs)
    assert torch.equal(seeded[0], seeded[1]) and not torch.equal(seeded[0], seeded[2])
    lights = LightSetup.random(torch.Generator().manual_seed(0))
    np.testing.assert_allclose(np.linalg.norm(lights.directions, axis=1), 1.0)


def test_uint8_output_and_errors():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    cams = _cams([[1.5, -2.0, 1.0]], Intrinsics.from_fov(0.8, 24, 20))
    with MeshRenderer(24, 20, uint8=True) as r:
        with pytest.raises(RuntimeError, match="set_mesh"):
            r.render(cams)
        r.set_mesh(box)
        out = r.render(cams)
        assert out.rgba.dtype == torch.uint8 and out.depth.dtype == torch.float32 and out.mask.dtype == torch.bool
        with pytest.raises(ValueError, match="20"):
            r.render(Cameras(Intrinsics.from_fov(0.8, 20, 20), cams.c2w))
    with pytest.raises(RuntimeError, match="closed"):
        r.render(cams)
    with pytest.raises(ValueError):
        MeshRenderer(8, 8, depth_mode="exact")
