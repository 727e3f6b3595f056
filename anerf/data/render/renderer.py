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
  - ``"raycast"``: one ray per exact pixel centre, float64
    (:func:`~anerf.data.render.raycast.render_depth_raycast`; CPU, exact, slower).

* **Colour read-back**: pyrender returns a flipped, read-only numpy view; it is copied before
  it becomes a torch tensor.
* **DEPTH_ONLY culls**: pyrender's ``RenderFlags.DEPTH_ONLY`` pass always culls back faces,
  ignoring ``SKIP_CULL_FACES``; the centred depth pass therefore uses an unlit ``FLAT`` pass
  unless ``cull_faces=True``.
* **eglTerminate**: pyrender's ``OffscreenRenderer.delete`` terminates the EGL display that every
  context of the process shares, breaking all other live renderers; :meth:`MeshRenderer.close`
  destroys only its own context.
* **OSMesa** has no framebuffer objects in pyrender: it draws into the default framebuffer
  without MSAA, so colour is aliased, there is no alpha channel (``alpha`` is then the hit mask)
  and the depth sample sits at the pixel centre (offset ``(0, 0)``).

Shading: ``lighting="fixed"`` / ``"camera"`` use pyrender's PBR shader (sRGB textures are
linearised, the output gamma-encoded with 1/2.2); ``"flat"`` outputs the albedo (vertex colour
times texture times base colour) unchanged. A renderer holds a GL context: it cannot be pickled;
create one per process (DataLoader worker).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch
import trimesh

from anerf.data.render.gl_platform import APT_PACKAGES, ensure_gl_platform
from anerf.data.render.raycast import as_trimesh, render_depth_raycast
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.conventions import opencv_to_opengl
from anerf.geometry.look_at import look_at

if TYPE_CHECKING:  # pyrender imports OpenGL, which must wait until the platform is chosen
    import pyrender

__all__ = [
    "MeshRenderer",
    "RenderOutput",
    "LightSetup",
    "measure_depth_sample_offset",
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


def _near_far(vertices: np.ndarray, c2w: np.ndarray) -> tuple[float, float]:
    """Tight clipping planes for a mesh seen from ``c2w`` (OpenCV).

    z-depth is linear in position, so its extremes over the mesh are at vertices: the planes
    bracket every visible point, and tight planes keep the 24-bit depth buffer precise. Geometry
    closer than ``far * 1e-4`` (a camera inside the mesh) is clipped.
    """
    z = (vertices - c2w[:3, 3]) @ c2w[:3, 2]
    z_min, z_max = float(z.min()), float(z.max())
    if z_max <= 0.0:  # everything behind the camera: any valid planes will do
        return 0.01, 1.0
    far = z_max * 1.02
    return max(z_min * 0.98, far * 1e-4), far


# ---------------------------------------------------------------------------------------------
# the renderer
# ---------------------------------------------------------------------------------------------
_OFFSET_CACHE: dict[str, tuple[float, float]] = {}
_LIVE_EGL_CONTEXTS = 0  # eglTerminate must wait for the last one


def _delete_offscreen(offscreen: "pyrender.OffscreenRenderer") -> None:
    """Free a pyrender OffscreenRenderer without killing the other ones in this process.

    pyrender's ``EGLPlatform.delete_context`` calls ``eglTerminate`` on the display, which all
    contexts of the process share: closing one renderer would break every other live one
    (``EGL_BAD_DISPLAY``). Here the context alone is destroyed and the display terminated with
    the last context. Touches pyrender internals (``_platform``, ``_renderer``) on purpose.
    """
    global _LIVE_EGL_CONTEXTS
    platform = getattr(offscreen, "_platform", None)
    if platform is None:
        return
    try:
        platform.make_current()
        offscreen._renderer.delete()
        if hasattr(platform, "_egl_context"):
            from OpenGL.EGL import eglDestroyContext, eglTerminate

            if platform._egl_context is not None:
                eglDestroyContext(platform._egl_display, platform._egl_context)
                platform._egl_context = None
            _LIVE_EGL_CONTEXTS = max(0, _LIVE_EGL_CONTEXTS - 1)
            if _LIVE_EGL_CONTEXTS == 0 and platform._egl_display is not None:
                eglTerminate(platform._egl_display)
            platform._egl_display = None
        else:
            platform.delete_context()
    finally:
        # pyrender's own __del__ -> delete() now finds nothing to free
        offscreen._renderer = None
        offscreen._platform = None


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
        znear, zfar: clipping planes; ``None`` fits them per camera to the mesh's depth range
            (tight planes keep the 24-bit depth buffer precise).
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

        self.platform = ensure_gl_platform()
        import pyrender  # after ensure_gl_platform: PYOPENGL_PLATFORM is read on first import

        self._pyrender = pyrender
        global _LIVE_EGL_CONTEXTS
        try:
            self._renderer: pyrender.OffscreenRenderer | None = pyrender.OffscreenRenderer(self.width, self.height)
            if hasattr(self._renderer._platform, "_egl_context"):
                _LIVE_EGL_CONTEXTS += 1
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
        self._vertices: np.ndarray | None = None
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
        self._vertices = np.asarray(self._mesh.vertices, dtype=np.float64)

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
        near, far = _near_far(self._vertices, c2w_cv)  # type: ignore[arg-type]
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
        # pyrender's DEPTH_ONLY pass always culls back faces (it ignores SKIP_CULL_FACES), so
        # without culling the depth pass is an unlit FLAT colour pass whose colour is dropped.
        depth_flags = RF.DEPTH_ONLY if self.cull_faces else (RF.FLAT | RF.SKIP_CULL_FACES)
        if self.depth_mode == "raster_centred" and self._offset is None:
            self._offset = measure_depth_sample_offset(self)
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
            if color.shape[-1] == 4:
                rgba[k] = color  # copies pyrender's flipped read-only view
            else:  # OSMesa draws to its default framebuffer: RGB only, no MSAA; alpha = hit mask
                rgba[k, ..., :3] = color
                rgba[k, ..., 3] = np.where(z > 0, 255, 0)
            if self.depth_mode == "raster_centred":
                # shift the image by the sample offset so the kept MSAA sample is the pixel centre
                self._set_camera(intr, k, c2w_cv[k], shift=self._offset)  # type: ignore[arg-type]
                z = self._renderer.render(self._scene, flags=depth_flags)
                if isinstance(z, tuple):
                    z = z[1]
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
        """Free the GL context and buffers (idempotent; other live renderers keep working)."""
        if self._renderer is not None:
            try:
                _delete_offscreen(self._renderer)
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
    offscreen: "pyrender.OffscreenRenderer", width: int, height: int, axis: str,
    tilt_deg: float = 40.0, distance: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Raster depth of a plane whose inverse depth is affine in ``u`` (or ``v``) alone.

    Camera at the origin looking down +z (OpenCV), ``f = max(W, H)``, centred principal point;
    the plane passes through ``(0, 0, distance)`` with its normal ``n`` tilted about the
    camera's y (or x) axis. Along the ray ``z (X, Y, 1)``, ``1 / z = n . (X, Y, 1) / (n . p0)``.
    Renders with ``offscreen`` in a throw-away scene, so it needs no second GL context.

    Returns:
        ``(raster_depth (H, W), exact_depth (H, W), d(1/z)/d(pixel))``, the derivative along
        ``u`` for ``axis="u"`` and along ``v`` for ``axis="v"``.
    """
    import pyrender

    t = math.radians(tilt_deg)
    n = np.array([math.sin(t), 0.0, -math.cos(t)]) if axis == "u" else np.array([0.0, math.sin(t), -math.cos(t)])
    p0 = np.array([0.0, 0.0, distance])
    e1 = np.cross(n, [0.0, 1.0, 0.0] if axis == "u" else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    s = 10.0 * distance  # a square much larger than the view
    verts = np.stack([p0 + s * (a * e1 + c * e2) for a, c in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    plane = trimesh.Trimesh(verts, [[0, 1, 2], [0, 2, 3]], process=False)
    f = float(max(width, height))
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    scene = pyrender.Scene()
    scene.add(pyrender.Mesh.from_trimesh(plane, smooth=False))
    camera = pyrender.IntrinsicsCamera(f, f, cx + 0.5, cy + 0.5, znear=0.5, zfar=20.0)
    scene.add(camera, pose=opencv_to_opengl(torch.eye(4, dtype=torch.float64)).numpy())
    RF = pyrender.RenderFlags
    _, raster = offscreen.render(scene, flags=RF.FLAT | RF.SKIP_CULL_FACES)  # DEPTH_ONLY would cull
    X, Y = np.meshgrid((np.arange(width) - cx) / f, (np.arange(height) - cy) / f)
    inv_z = (n[0] * X + n[1] * Y + n[2]) / float(n @ p0)
    slope = (n[0] if axis == "u" else n[1]) / (f * float(n @ p0))
    return np.asarray(raster, dtype=np.float64), 1.0 / inv_z, slope


def measure_depth_sample_offset(renderer: MeshRenderer | None = None) -> tuple[float, float]:
    """Measure where, inside each pixel, pyrender's depth sample lies on this GL driver.

    Renders two tilted planes whose inverse depth is affine in ``u`` (resp. ``v``): a sample
    displaced by ``(du, dv)`` reads ``1/z(u + du, v + dv) = 1/z(u, v) + slope * du``, so the median
    difference over interior pixels divided by the slope is the offset. Cached per platform.

    Args:
        renderer: a live renderer whose GL context is borrowed; ``None`` opens a 64 x 64 one.

    Returns:
        ``(du, dv)`` in pixels, our image axes (u right, v down). Measured here: EGL (Mesa
        llvmpipe, 4x MSAA framebuffer) ``(-0.125, +0.375)``; OSMesa ``(0, 0)`` (pyrender draws
        to OSMesa's default framebuffer, without MSAA).
    """
    platform = ensure_gl_platform()
    if platform in _OFFSET_CACHE:
        return _OFFSET_CACHE[platform]
    own = renderer is None
    r = MeshRenderer(64, 64, depth_mode="raster") if own else renderer
    try:
        offset = []
        for axis in ("u", "v"):
            raster, exact, slope = _tilted_plane_depth(r._renderer, r.width, r.height, axis)
            inner = (slice(2, -2), slice(2, -2))  # keep clear of the image border
            diff = 1.0 / raster[inner] - 1.0 / exact[inner]
            offset.append(float(np.median(diff) / slope))
    finally:
        if own:
            r.close()
    result = (offset[0], offset[1])
    _OFFSET_CACHE[platform] = result
    return result
