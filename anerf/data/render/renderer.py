"""Offscreen mesh rendering with pyrender, in anerf's camera conventions.

The pyrender boundary is the only place OpenGL conventions appear:

* **Poses**: our OpenCV camera-to-world ``c2w`` becomes pyrender's OpenGL pose with
  :func:`~anerf.geometry.conventions.opencv_to_opengl`.
* **Principal point**: pyrender's ``IntrinsicsCamera.get_projection_matrix`` sets
  ``P[0, 2] = 1 - 2 cx / W`` and ``P[1, 2] = 2 cy / H - 1``. Following a camera-frame point
  through clip space, the GL window (origin bottom-left, pixel centres at ``+0.5``) and
  pyrender's row flip of the read-back image gives ``x_win = fx X + cx_gl`` and
  ``y_from_top = fy Y + cy_gl`` with ``(X, Y) = (x / z, y / z)`` in OpenCV axes. Pixel centres
  sit at ``+0.5`` in both, so ``cx_gl = cx + 0.5`` and ``cy_gl = cy + 0.5``: the row flip is
  already absorbed by the sign of ``P[1, 2]``, no ``H - cy`` appears. (Tested by projecting a
  small sphere with an off-centre principal point on a non-square image.)
* **Depth**: pyrender returns metric z-depth (distance along the optical axis), 0 where
  nothing was hit; we keep 0 for background and also return a boolean ``mask``.

pyrender traps handled here:

* **MSAA**: pyrender always renders into a 4x multisampled framebuffer. Colour is resolved
  as the average of the 4 samples (anti-aliased, centred on the pixel), but depth is blitted
  with ``GL_NEAREST``, which keeps *one* sample: on Mesa (llvmpipe, EGL and OSMesa) it lies at
  ``(du, dv) = (-0.125, +0.375)`` px from the pixel centre in our image axes (u right, v down),
  measured by :func:`measure_depth_sample_offset`. ``depth_mode`` picks how depth is made:

  - ``"raster"``: pyrender's depth as is (fast; sampled at the offset position, so sloped
    surfaces are off by ``grad(z) . (du, dv)`` and silhouettes shift by a fraction of a pixel).
  - ``"raster_centred"`` (default): a second, depth-only pass with the principal point
    shifted by ``(du, dv)`` so the kept sample lands exactly on the pixel centre; exact at
    pixel centres up to depth-buffer precision (~1e-6 relative), at GPU speed. The offset is
    measured once per process on the running driver.
  - ``"raycast"``: trimesh ray casting through the exact pixel centres (float64, exact, slow).

* **Colour read-back**: pyrender returns a flipped, read-only numpy view; it is copied before
  it becomes a torch tensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch
import trimesh

from anerf.data.render.gl_platform import APT_PACKAGES, ensure_gl_platform
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.conventions import opencv_to_opengl
from anerf.geometry.look_at import look_at

if TYPE_CHECKING:  # pyrender imports OpenGL, which must wait until the platform is chosen
    import pyrender

__all__ = [
    "MeshRenderer",
    "RenderOutput",
    "LightSetup",
    "render_depth_raycast",
    "measure_depth_sample_offset",
    "pixel_rays",
    "as_trimesh",
    "DEPTH_MODES",
    "BACKGROUNDS",
]

DEPTH_MODES = ("raster_centred", "raster", "raycast")
BACKGROUNDS = ("white", "black", "transparent")
LIGHTING_MODES = ("fixed", "camera", "flat")


# ---------------------------------------------------------------------------------------------
# results and lights
# ---------------------------------------------------------------------------------------------
@dataclass
class RenderOutput:
    """Renders of a batch of ``B`` cameras.

    Attributes:
        rgba: ``(B, H, W, 4)`` float32 in ``[0, 1]`` (or uint8 ``0..255``). ``rgb`` is the object
            composited over the renderer's background colour by the 4x MSAA resolve (black for
            ``"transparent"``, i.e. premultiplied alpha); ``alpha`` is the MSAA coverage
            (0, 1/4, ... 1 at silhouettes, 1 inside).
        depth: ``(B, H, W)`` float32 metric z-depth (along the optical axis) at the pixel
            centres (see ``depth_mode``); **0 where background**.
        mask: ``(B, H, W)`` bool, True where the depth sample hit the mesh (``depth > 0``).
        background: ``(3,)`` RGB in ``[0, 1]`` the colour was composited over (0 for transparent).
    """

    rgba: torch.Tensor
    depth: torch.Tensor
    mask: torch.Tensor
    background: tuple[float, float, float]

    @property
    def rgb(self) -> torch.Tensor:
        """``(B, H, W, 3)`` colour (same dtype as ``rgba``)."""
        return self.rgba[..., :3]

    @property
    def alpha(self) -> torch.Tensor:
        """``(B, H, W)`` float32 MSAA coverage in ``[0, 1]``."""
        a = self.rgba[..., 3]
        return a.float() / 255.0 if a.dtype == torch.uint8 else a

    def over(self, color: Sequence[float] | torch.Tensor) -> torch.Tensor:
        """``(B, H, W, 3)`` float32 colour re-composited over another background ``color (3,)``.

        Exact for the MSAA resolve: ``rgb = a c + (1 - a) b_old``, so
        ``rgb + (1 - a) (b_new - b_old)`` is the image over ``b_new``.
        """
        rgb = self.rgb.float() / 255.0 if self.rgba.dtype == torch.uint8 else self.rgb
        new = torch.as_tensor(color, dtype=rgb.dtype, device=rgb.device)
        old = torch.as_tensor(self.background, dtype=rgb.dtype, device=rgb.device)
        return (rgb + (1.0 - self.alpha[..., None]) * (new - old)).clamp(0.0, 1.0)

    def __len__(self) -> int:
        return self.rgba.shape[0]


@dataclass
class LightSetup:
    """World-fixed lighting: directional lights plus ambient.

    Attributes:
        directions: ``(N, 3)`` directions the light *travels* in world coordinates (unit).
        intensities: ``(N,)`` pyrender directional intensities.
        colors: ``(N, 3)`` RGB in ``[0, 1]``.
        ambient: ``(3,)`` ambient light (added as ``base_color * ambient``).
    """

    directions: np.ndarray
    intensities: np.ndarray
    colors: np.ndarray
    ambient: np.ndarray

    @classmethod
    def default(cls) -> "LightSetup":
        """Key, fill and rim lights for a z-up world, fixed so multi-view renders agree."""
        towards = np.array([[1.0, -0.8, 1.6], [-1.2, -0.4, 0.6], [0.2, 1.0, 0.8]])  # where light comes from
        return cls(
            directions=-towards / np.linalg.norm(towards, axis=1, keepdims=True),
            intensities=np.array([3.0, 1.5, 1.0]),
            colors=np.ones((3, 3)),
            ambient=np.full(3, 0.35),
        )

    @classmethod
    def random(cls, generator: torch.Generator | None = None, max_lights: int = 3) -> "LightSetup":
        """1..``max_lights`` lights from the upper hemisphere-ish (elevation > -15 deg) with random
        intensity and a slightly tinted white, plus random ambient; drawn from ``generator``."""
        u = lambda *shape: torch.rand(*shape, generator=generator, dtype=torch.float64).numpy()  # noqa: E731
        n = 1 + int(u(1)[0] * max_lights) if max_lights > 1 else 1
        azim = 2 * math.pi * u(n)
        elev = np.arcsin(np.clip(u(n) * (1 + math.sin(math.radians(15))) - math.sin(math.radians(15)), -1, 1))
        towards = np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], -1)
        return cls(
            directions=-towards,
            intensities=1.0 + 3.0 * u(n),
            colors=0.85 + 0.15 * u(n, 3),
            ambient=np.full(3, 0.1 + 0.4 * u(1)[0]),
        )


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def as_trimesh(mesh: trimesh.Trimesh | trimesh.Scene) -> trimesh.Trimesh:
    """One geometry-only ``Trimesh`` (world frame) from a mesh or a scene, for ray casting."""
    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, trimesh.Scene):
        parts = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not parts:
            raise ValueError("the scene holds no triangle meshes")
        verts, faces, offset = [], [], 0
        for p in parts:
            verts.append(p.vertices)
            faces.append(p.faces + offset)
            offset += len(p.vertices)
        return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    raise TypeError(f"expected a trimesh.Trimesh or trimesh.Scene, got {type(mesh).__name__}")


def _render_parts(mesh: trimesh.Trimesh | trimesh.Scene) -> list[trimesh.Trimesh]:
    """The meshes (with their visuals, world frame) that pyrender should draw."""
    if isinstance(mesh, trimesh.Trimesh):
        return [mesh]
    if isinstance(mesh, trimesh.Scene):
        parts = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not parts:
            raise ValueError("the scene holds no triangle meshes")
        return parts
    raise TypeError(f"expected a trimesh.Trimesh or trimesh.Scene, got {type(mesh).__name__}")


def pixel_rays(cameras: Cameras) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the exact pixel centres, in float64.

    Pixel ``(i, j)`` is at ``(u, v) = (i, j)``; its direction is ``R K^-1 [u, v, 1]``, *not*
    normalised, so its component along the optical axis is 1 and a hit at ``origin + t d`` has
    z-depth exactly ``t``.

    Returns:
        ``(origins (B, 3), directions (B, H, W, 3))`` in world coordinates.
    """
    intr = cameras.intrinsics
    c2w = cameras.c2w.detach().double().cpu().numpy()
    fx, fy = intr.fx.detach().double().cpu().numpy(), intr.fy.detach().double().cpu().numpy()
    cx, cy = intr.cx.detach().double().cpu().numpy(), intr.cy.detach().double().cpu().numpy()
    u = np.arange(cameras.width, dtype=np.float64)
    v = np.arange(cameras.height, dtype=np.float64)
    x = (u[None, None, :] - cx[:, None, None]) / fx[:, None, None]  # (B, 1, W)
    y = (v[None, :, None] - cy[:, None, None]) / fy[:, None, None]  # (B, H, 1)
    x, y = np.broadcast_arrays(x, y)
    d_cam = np.stack([x, y, np.ones_like(x)], -1)  # (B, H, W, 3)
    dirs = np.einsum("bij,bhwj->bhwi", c2w[:, :3, :3], d_cam)
    return c2w[:, :3, 3].copy(), dirs


def render_depth_raycast(
    mesh: trimesh.Trimesh | trimesh.Scene, cameras: Cameras
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact z-depth at pixel centres by ray casting (trimesh: rtree, or embree when installed).

    Every triangle hit along each ray is found (``multiple_hits=True``) and the nearest kept, so
    the result does not depend on the backend's first-hit rule; back faces count as hits, as
    in the renderer (which does not cull).

    Args:
        mesh: a ``Trimesh`` or a ``Scene`` (flattened to world coordinates).
        cameras: ``B`` cameras of one image size ``H x W``.

    Returns:
        ``(depth (B, H, W) float32, mask (B, H, W) bool)``; depth is 0 where nothing is hit.
    """
    tm = as_trimesh(mesh)
    origins, dirs = pixel_rays(cameras)
    b, h, w, _ = dirs.shape
    depth = np.zeros((b, h * w), dtype=np.float64)
    normals = tm.face_normals
    p0 = tm.triangles[:, 0]
    for k in range(b):
        d = dirs[k].reshape(-1, 3)
        o = np.broadcast_to(origins[k], d.shape)
        tri, ray = tm.ray.intersects_id(o, d, multiple_hits=True, return_locations=False)
        if len(tri) == 0:
            continue
        # t from the triangle's plane in float64 (d . axis = 1, so t is the z-depth)
        n = normals[tri]
        denom = np.einsum("ij,ij->i", n, d[ray])
        ok = np.abs(denom) > 1e-12
        t = np.einsum("ij,ij->i", n[ok], p0[tri[ok]] - origins[k]) / denom[ok]
        ray, t = ray[ok], t[ok]
        keep = t > 0
        best = np.full(h * w, np.inf)
        np.minimum.at(best, ray[keep], t[keep])
        hit = np.isfinite(best)
        depth[k, hit] = best[hit]
    depth_t = torch.from_numpy(depth.reshape(b, h, w).astype(np.float32))
    return depth_t, depth_t > 0


def _near_far(center: np.ndarray, radius: float, c2w: np.ndarray) -> tuple[float, float]:
    """Near and far planes that bracket a bounding sphere seen from ``c2w`` (OpenCV)."""
    z = float((center - c2w[:3, 3]) @ c2w[:3, 2])
    far = max(z + radius, 2.0 * radius) * 1.05
    near = max(z - radius, 0.0) * 0.95
    return max(near, far * 1e-4), far


# ---------------------------------------------------------------------------------------------
# the renderer
# ---------------------------------------------------------------------------------------------
_OFFSET_CACHE: dict[str, tuple[float, float]] = {}


class MeshRenderer:
    """Reusable offscreen renderer of one mesh from many cameras.

    One pyrender ``OffscreenRenderer`` (one GL context and framebuffer) lives as long as this
    object; :meth:`set_mesh` builds the pyrender mesh and ``Scene`` once per mesh, and
    :meth:`render` only moves the camera. Use as a context manager or call :meth:`close`.

    Args:
        width, height: image size; every ``Cameras`` passed to :meth:`render` must match.
        background: ``"white"``, ``"black"``, ``"transparent"`` (colour premultiplied, alpha 0
            outside) or an RGB triple in ``[0, 1]``.
        depth_mode: ``"raster_centred"`` (default), ``"raster"`` or ``"raycast"``; see the module
            docstring. All return z-depth with 0 for background.
        lighting: ``"fixed"`` (world-fixed key/fill/rim directional lights + ambient,
            :meth:`LightSetup.default`, multi-view consistent), ``"camera"`` (a headlight that
            follows each camera + ambient) or ``"flat"`` (unlit albedo: vertex colours or
            texture exactly, no gamma).
        lights: a :class:`LightSetup` replacing the default world lights (``"fixed"`` only).
        znear, zfar: clipping planes; ``None`` fits them per camera to the mesh's bounding
            sphere (tight planes keep the 24-bit depth buffer precise).
        smooth: interpolate vertex normals (False keeps CAD edges sharp and allows face colours).
        cull_faces: cull back faces (False renders both sides, matching ray casting; scanned
            and CAD meshes often have inconsistent winding).
        uint8: return ``rgba`` as uint8 instead of float32 in ``[0, 1]``.
    """

    def __init__(
        self,
        width: int,
        height: int,
        *,
        background: str | Sequence[float] = "white",
        depth_mode: str = "raster_centred",
        lighting: str = "fixed",
        lights: LightSetup | None = None,
        znear: float | None = None,
        zfar: float | None = None,
        smooth: bool = False,
        cull_faces: bool = False,
        uint8: bool = False,
    ) -> None:
        if depth_mode not in DEPTH_MODES:
            raise ValueError(f"depth_mode must be one of {DEPTH_MODES}, got {depth_mode!r}")
        if lighting not in LIGHTING_MODES:
            raise ValueError(f"lighting must be one of {LIGHTING_MODES}, got {lighting!r}")
        self.width, self.height = int(width), int(height)
        self.depth_mode = depth_mode
        self.lighting = lighting
        self.lights = lights if lights is not None else LightSetup.default()
        self.znear, self.zfar = znear, zfar
        self.smooth, self.cull_faces, self.uint8 = smooth, cull_faces, uint8
        self.background = self._parse_background(background)
        self._transparent = isinstance(background, str) and background == "transparent"

        self.platform = ensure_gl_platform()
        import pyrender  # after ensure_gl_platform: PYOPENGL_PLATFORM is read on first import

        self._pyrender = pyrender
        try:
            self._renderer: pyrender.OffscreenRenderer | None = pyrender.OffscreenRenderer(self.width, self.height)
        except Exception as exc:  # noqa: BLE001 - re-raised with the fix
            raise RuntimeError(
                f"could not create a pyrender OffscreenRenderer with PYOPENGL_PLATFORM={self.platform!r} "
                f"({type(exc).__name__}: {exc}); install apt packages {APT_PACKAGES}, or try "
                "PYOPENGL_PLATFORM=osmesa") from exc
        self._scene: pyrender.Scene | None = None
        self._camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.5, 0.5, znear=0.01, zfar=100.0)
        self._cam_node = None
        self._light_nodes: list = []
        self._mesh: trimesh.Trimesh | None = None  # geometry for ray casting and near/far
        self._bsphere: tuple[np.ndarray, float] | None = None
        self._offset: tuple[float, float] | None = None

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _parse_background(background: str | Sequence[float]) -> tuple[float, float, float]:
        if isinstance(background, str):
            table = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0), "transparent": (0.0, 0.0, 0.0)}
            if background not in table:
                raise ValueError(f"background must be one of {BACKGROUNDS} or an RGB triple, got {background!r}")
            return table[background]
        rgb = tuple(float(c) for c in background)
        if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
            raise ValueError(f"background colour must be 3 values in [0, 1], got {background!r}")
        return rgb  # type: ignore[return-value]

    def set_mesh(self, mesh: trimesh.Trimesh | trimesh.Scene, material: "pyrender.Material | None" = None) -> None:
        """Build the pyrender mesh and scene for ``mesh`` (done once; renders reuse them).

        Vertex colours, face colours and textures of the trimesh visuals are kept; ``material``
        overrides them. Scenes are flattened to world coordinates.
        """
        pyrender = self._pyrender
        parts = _render_parts(mesh)
        pm = pyrender.Mesh.from_trimesh(parts, material=material, smooth=self.smooth)
        # The clear alpha is 0 even for opaque backgrounds so that alpha = MSAA coverage.
        scene = pyrender.Scene(bg_color=[*self.background, 0.0], ambient_light=self.lights.ambient
                               if self.lighting == "fixed" else np.full(3, 0.3))
        scene.add(pm)
        self._cam_node = scene.add(self._camera, pose=np.eye(4))
        self._light_nodes = []
        if self.lighting == "fixed":
            for d, i, c in zip(self.lights.directions, self.lights.intensities, self.lights.colors):
                light = pyrender.DirectionalLight(color=c, intensity=float(i))
                self._light_nodes.append(scene.add(light, pose=self._light_pose(d)))
        elif self.lighting == "camera":
            self._light_nodes.append(scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=3.0),
                                               pose=np.eye(4)))
        self._scene = scene
        self._mesh = as_trimesh(mesh)
        lo, hi = self._mesh.bounds
        self._bsphere = ((lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0))

    @staticmethod
    def _light_pose(direction: np.ndarray) -> np.ndarray:
        """OpenGL pose whose -z axis is ``direction`` (pyrender lights shine along -z)."""
        d = torch.as_tensor(direction, dtype=torch.float64)
        return look_at(-d, torch.zeros(3, dtype=torch.float64), convention="opengl").numpy()

    def set_lights(self, lights: LightSetup) -> None:
        """Replace the world-fixed lights (switches ``lighting`` to ``"fixed"``); the mesh is kept."""
        self.lights, self.lighting = lights, "fixed"
        if self._scene is not None:
            pyrender = self._pyrender
            for node in self._light_nodes:
                self._scene.remove_node(node)
            self._light_nodes = [
                self._scene.add(pyrender.DirectionalLight(color=c, intensity=float(i)), pose=self._light_pose(d))
                for d, i, c in zip(lights.directions, lights.intensities, lights.colors)]
            self._scene.ambient_light = lights.ambient

    def randomize_lighting(self, generator: torch.Generator | None = None, max_lights: int = 3) -> LightSetup:
        """Draw a random :class:`LightSetup` from ``generator``, install it and return it."""
        lights = LightSetup.random(generator, max_lights)
        self.set_lights(lights)
        return lights

    # ------------------------------------------------------------------ rendering
    def _set_camera(self, intr: Intrinsics, k: int, c2w_cv: np.ndarray, shift: tuple[float, float] = (0.0, 0.0)) -> None:
        cam = self._camera
        cam.fx, cam.fy = float(intr.fx[k]), float(intr.fy[k])
        # ours -> pyrender: pixel centres move from integers to +0.5 (no y flip, see module doc)
        cam.cx = float(intr.cx[k]) + 0.5 + shift[0]
        cam.cy = float(intr.cy[k]) + 0.5 + shift[1]
        near, far = _near_far(*self._bsphere, c2w_cv)  # type: ignore[misc]
        cam.znear = self.znear if self.znear is not None else near
        cam.zfar = self.zfar if self.zfar is not None else far

    def render(self, cameras: Cameras, generator: torch.Generator | None = None) -> RenderOutput:
        """Render the current mesh from each camera.

        Args:
            cameras: ``B`` cameras (OpenCV c2w, our pixel convention) of size ``width x height``.
            generator: when given, a new random :class:`LightSetup` is drawn from it first and
                shared by all ``B`` views (multi-view consistent within the call).

        Returns:
            :class:`RenderOutput` with ``rgba (B, H, W, 4)``, ``depth (B, H, W)``, ``mask (B, H, W)``.
        """
        if self._scene is None or self._renderer is None:
            raise RuntimeError("call set_mesh() before render()" if self._renderer else "renderer is closed")
        if (cameras.width, cameras.height) != (self.width, self.height):
            raise ValueError(f"cameras are {cameras.width} x {cameras.height}, renderer is {self.width} x {self.height}")
        if generator is not None:
            self.randomize_lighting(generator)
        RF = self._pyrender.RenderFlags
        flags = RF.RGBA
        if self.lighting == "flat":
            flags |= RF.FLAT
        if not self.cull_faces:
            flags |= RF.SKIP_CULL_FACES
        if self.depth_mode == "raster_centred" and self._offset is None:
            self._offset = measure_depth_sample_offset()
        c2w_cv = cameras.c2w.detach().double().cpu().numpy()
        c2w_gl = opencv_to_opengl(cameras.c2w.detach().double().cpu()).numpy()
        intr = cameras.intrinsics
        b = len(cameras)
        rgba = np.empty((b, self.height, self.width, 4), dtype=np.uint8)
        depth = np.empty((b, self.height, self.width), dtype=np.float32)
        for k in range(b):
            self._set_camera(intr, k, c2w_cv[k])
            self._scene.set_pose(self._cam_node, c2w_gl[k])
            if self.lighting == "camera":
                self._scene.set_pose(self._light_nodes[0], c2w_gl[k])
            color, z = self._renderer.render(self._scene, flags=flags)
            rgba[k] = color  # copies pyrender's flipped read-only view
            if self.depth_mode == "raster_centred":
                # shift the image by the sample offset so the kept MSAA sample is the pixel centre
                self._set_camera(intr, k, c2w_cv[k], shift=self._offset)  # type: ignore[arg-type]
                z = self._renderer.render(self._scene, flags=flags | RF.DEPTH_ONLY)
            depth[k] = z
        if self.depth_mode == "raycast":
            depth_t, mask_t = render_depth_raycast(self._mesh, cameras)  # type: ignore[arg-type]
        else:
            depth_t = torch.from_numpy(depth)
            mask_t = depth_t > 0
        rgba_t = torch.from_numpy(rgba)
        if not self.uint8:
            rgba_t = rgba_t.float() / 255.0
        return RenderOutput(rgba=rgba_t, depth=depth_t, mask=mask_t, background=self.background)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Free the GL context and buffers (idempotent)."""
        if self._renderer is not None:
            try:
                self._renderer.delete()
            finally:
                self._renderer = None
                self._scene = None

    def __enter__(self) -> "MeshRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


# ---------------------------------------------------------------------------------------------
# the MSAA depth-sample offset
# ---------------------------------------------------------------------------------------------
def _tilted_plane_depth(
    renderer: MeshRenderer, axis: str, size: int, tilt_deg: float = 40.0, distance: float = 2.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Raster depth of a plane whose inverse depth is affine in ``u`` (or ``v``) alone.

    Camera at the origin looking down +z (OpenCV); the plane passes through ``(0, 0, distance)``
    with normal ``n`` tilted about the camera's y (or x) axis. Along the ray ``z (X, Y, 1)``,
    ``1 / z = n . (X, Y, 1) / (n . p0)``.

    Returns:
        ``(raster_depth (H, W), exact_depth (H, W), d(1/z)/d(pixel))`` with the derivative taken
        along ``u`` for ``axis="u"`` and ``v`` for ``axis="v"``.
    """
    t = math.radians(tilt_deg)
    n = np.array([math.sin(t), 0.0, -math.cos(t)]) if axis == "u" else np.array([0.0, math.sin(t), -math.cos(t)])
    p0 = np.array([0.0, 0.0, distance])
    # a big square in the plane, spanned by two unit vectors orthogonal to n
    e1 = np.cross(n, [0.0, 1.0, 0.0] if axis == "u" else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    s = 10.0 * distance
    verts = np.stack([p0 + s * (a * e1 + c * e2) for a, c in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    plane = trimesh.Trimesh(verts, [[0, 1, 2], [0, 2, 3]], process=False)
    renderer.set_mesh(plane)
    f = size * 1.0
    c = (size - 1) / 2.0
    intr = Intrinsics(f, f, c, c, size, size)
    cams = Cameras(intr, torch.eye(4, dtype=torch.float64)[None])
    out = renderer.render(cams)
    x = (np.arange(size) - c) / f
    X, Y = np.meshgrid(x, x)
    inv_z = (n[0] * X + n[1] * Y + n[2]) / float(n @ p0)
    slope = (n[0] if axis == "u" else n[1]) / (f * float(n @ p0))
    return out.depth.numpy().astype(np.float64), 1.0 / inv_z, slope


def measure_depth_sample_offset(size: int = 64) -> tuple[float, float]:
    """Measure where, inside each pixel, pyrender's depth sample lies on this GL driver.

    Renders two tilted planes whose inverse depth is affine in ``u`` (resp. ``v``), so a sample
    displaced by ``(du, dv)`` reads ``1/z(u + du, v + dv) = 1/z(u, v) + slope * du``; the mean
    difference over interior pixels divided by the slope is the offset. Cached per platform.

    Returns:
        ``(du, dv)`` in pixels, our image axes (u right, v down); Mesa gives ``(-0.125, 0.375)``.
    """
    platform = ensure_gl_platform()
    if platform in _OFFSET_CACHE:
        return _OFFSET_CACHE[platform]
    offset = []
    with MeshRenderer(size, size, depth_mode="raster", lighting="flat", znear=0.5, zfar=20.0) as r:
        for axis in ("u", "v"):
            raster, exact, slope = _tilted_plane_depth(r, axis, size)
            inner = (slice(2, -2), slice(2, -2))
            diff = 1.0 / raster[inner] - 1.0 / exact[inner]
            offset.append(float(np.median(diff) / slope))
    result = (offset[0], offset[1])
    _OFFSET_CACHE[platform] = result
    return result
