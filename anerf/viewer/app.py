"""The browser viewer of ``anerf view``: a viser server showing a :mod:`~anerf.viewer.sources` source.

viser serves one page (its prebuilt client, shipped in the wheel: nothing is downloaded) and a
websocket on the same port. The browser sends its camera whenever the user drags it; for the
sources that render (fitted scenes, generators) each connected browser gets its own render thread:

* for every new camera, a **preview**: a frame whose height is chosen so that it takes about
  ``frame_time`` seconds at the measured rendering speed (never below ``min_height`` rows nor above
  the still frame), sent as the page's background image;
* once the camera has been still for ``settle`` seconds, **refinements** of twice the rows of the
  last frame each, up to the **still frame** of ``height`` rows (straight to it from a third of its
  rows on); a frame in progress is dropped between two chunks of rays when the camera moves again.

One lock serialises all renders (a CPU has no room for two at once). Datasets are drawn once as
camera frustums (coloured by split, with the images on them); clicking a frustum moves the camera
there.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from anerf.viewer.sources import SPLIT_COLORS, DatasetSource, ViewCamera, matrix_to_wxyz

__all__ = ["Viewer", "ViewerSettings", "FrameRecord"]


@dataclass
class ViewerSettings:
    """How the viewer renders; see the module docstring."""

    height: int | None = None  # still frame rows (None: the source's default, see Viewer.still_height)
    frame_time: float = 0.15  # seconds a preview frame may take
    min_height: int = 16
    settle: float = 0.3  # seconds without camera motion before the still frame
    jpeg_quality: int = 85
    max_images: int = 300  # dataset views that show their image on the frustum
    thumbnail: int = 64  # their height in pixels
    show_cameras: bool = False  # fitted scenes: draw the training cameras too
    seed: int | None = None  # of the seeds the "new shape / appearance" buttons draw (None: fresh each run)


@dataclass
class FrameRecord:
    """One frame sent to a browser: ``kind`` ``"preview"``, ``"refine"`` or ``"still"``, size and render seconds."""

    client: int
    kind: str
    width: int
    height: int
    seconds: float
    at: float = field(default_factory=time.monotonic)


class Viewer:
    """Serve ``source`` on ``http://host:port`` (``port=0``: a free port; see :attr:`port`).

    The server runs in background threads from construction on; :meth:`stop` ends it.
    """

    def __init__(self, source: Any, host: str = "127.0.0.1", port: int = 8080,
                 settings: ViewerSettings | None = None, verbose: bool = False) -> None:
        import viser

        self.source = source
        self.settings = settings or ViewerSettings()
        self.frames: list[FrameRecord] = []
        self._frames_lock = threading.Lock()
        self._render_lock = threading.Lock()
        self._seconds_per_pixel: float | None = None
        self._sessions: dict[int, _ClientSession] = {}
        self._sessions_lock = threading.Lock()
        from anerf.viewer.origins import origin_checked

        with origin_checked(host):  # the websocket answers the viewer's own page only
            self.server = viser.ViserServer(host=host, port=port, label="anerf view", verbose=verbose)
        self.host = host
        self.server.gui.configure_theme(control_width="medium")
        setup = source.setup
        self.server.scene.set_up_direction(tuple(float(x) for x in setup.up))
        cam = self.server.initial_camera
        cam.position = tuple(float(x) for x in setup.position)
        cam.look_at = tuple(float(x) for x in setup.look_at)
        cam.up = tuple(float(x) for x in setup.up)
        cam.fov = float(setup.fov_y)
        self._gui: dict[str, Any] = {}
        self.server.gui.add_markdown(f"**anerf view** · {source.title}")
        if isinstance(source, DatasetSource):
            self._build_dataset()
        else:
            self._build_renderer_gui()
            if source.kind == "fit" and self.settings.show_cameras:
                self._add_frustums(_cameras_as_views(source.cameras), images=False)
            self._probe()
            self.server.on_client_connect(self._connect)
            self.server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------------ facts
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{host}:{self.port}"

    @property
    def still_height(self) -> int:
        """Rows of the still frame: ``settings.height``, else the source's image height (fitted scenes)
        or 4x the generator's (at least 128, at most 256: radiance fields render at any size)."""
        if self.settings.height is not None:
            return int(self.settings.height)
        height = int(self.source.size[1])
        if getattr(self.source, "kind", None) == "gan" and getattr(self.source, "free_camera", False):
            return int(min(256, max(128, 4 * height)))
        return height

    def preview_height(self, aspect: float) -> int:
        """Rows of a preview frame that should take ``frame_time`` at the measured speed."""
        still = self.still_height
        if self._seconds_per_pixel is None:
            return min(still, max(self.settings.min_height, 32))
        rows = math.sqrt(self.settings.frame_time / (self._seconds_per_pixel * max(aspect, 1e-3)))
        return int(min(still, max(self.settings.min_height, math.floor(rows))))

    def _probe(self) -> None:
        """One small frame from the start camera before serving: warms the renderer up and measures
        its speed, so the first preview is sized right."""
        from anerf.geometry import look_at

        setup = self.source.setup
        c2w = look_at(*(torch_tensor(x) for x in (setup.position, setup.look_at)), up=torch_tensor(setup.up))
        camera = ViewCamera(c2w.numpy(), setup.fov_y, 4 / 3)
        self.render(camera, self.settings.min_height)
        self.render(camera, min(self.still_height, 2 * self.settings.min_height))

    def stop(self) -> None:
        with self._sessions_lock:
            sessions = list(self._sessions.values())
            self._sessions.clear()
        for s in sessions:
            s.close()
        self.server.stop()

    def sleep_forever(self) -> None:
        """Serve until Ctrl-C / SIGTERM (then the caller stops the server)."""
        while True:
            time.sleep(3600)

    # ------------------------------------------------------------------ rendering
    def render(self, camera: ViewCamera, height: int, abort=None) -> tuple[np.ndarray | None, float]:
        """One frame (``None`` when aborted) and the seconds it took, under the viewer-wide lock;
        updates the measured speed."""
        with self._render_lock:
            if abort is not None and abort():
                return None, 0.0
            t0 = time.perf_counter()
            image = self.source.render(camera, height, abort=abort)
            seconds = time.perf_counter() - t0
        if image is not None:
            spp = seconds / max(1, image.shape[0] * image.shape[1])
            self._seconds_per_pixel = spp if self._seconds_per_pixel is None else 0.5 * (self._seconds_per_pixel + spp)
        return image, seconds

    def record(self, frame: FrameRecord) -> None:
        with self._frames_lock:
            self.frames.append(frame)
            del self.frames[:-1000]
        self.status(f"last {frame.kind} frame: {frame.width} x {frame.height} px in {frame.seconds * 1000:.0f} ms")

    def status(self, text: str) -> None:
        """The line under the rendering controls."""
        if "status" in self._gui:
            self._gui["status"].content = text

    def refresh(self) -> None:
        """Render again for every browser (the codes changed)."""
        with self._sessions_lock:
            sessions = list(self._sessions.values())
        for s in sessions:
            s.poke()

    def _connect(self, client) -> None:
        session = _ClientSession(self, client)
        with self._sessions_lock:
            self._sessions[client.client_id] = session
        session.start()

    def _disconnect(self, client) -> None:
        with self._sessions_lock:
            session = self._sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    # ------------------------------------------------------------------ GUI
    def _build_renderer_gui(self) -> None:
        gui, src = self.server.gui, self.source
        with gui.add_folder("Rendering"):
            self._gui["still"] = gui.add_number("still rows", initial_value=self.still_height, min=min(8, self.still_height),
                                                max=max(4096, self.still_height),
                                                step=1, hint="height of the frame rendered once the camera stops")
            self._gui["frame_time"] = gui.add_slider("preview s", min=min(0.01, self.settings.frame_time),
                                                     max=max(2.0, self.settings.frame_time), step=0.01,
                                                     initial_value=self.settings.frame_time,
                                                     hint="seconds a frame may take while the camera moves")
            self._gui["status"] = gui.add_markdown("waiting for a browser camera")

        @self._gui["still"].on_update
        def _(_event) -> None:
            self.settings.height = int(self._gui["still"].value)
            self.refresh()

        @self._gui["frame_time"].on_update
        def _(_event) -> None:
            self.settings.frame_time = float(self._gui["frame_time"].value)

        if src.kind != "gan":
            return
        with gui.add_folder("Latent code"):
            gui.add_markdown(f"shape code: {src.shape_dim} dims (density and colour); appearance code: "
                             f"{src.appearance_dim} dims (colour only)"
                             + ("" if src.free_camera else
                                ("; renders its own size from the camera's angles" if src.posed
                                 else "; a 2D GAN: the camera does not change the image")))
            shape = gui.add_number("shape seed", initial_value=int(src.shape_seed), step=1, min=0, max=2**31 - 1)
            app = gui.add_number("appearance seed", initial_value=int(src.appearance_seed), step=1, min=0,
                                 max=2**31 - 1)
            new_shape = gui.add_button("new shape")
            new_app = gui.add_button("new appearance")
            new_both = gui.add_button("new object")
        self._gui.update({"shape_seed": shape, "appearance_seed": app, "new_shape": new_shape,
                          "new_appearance": new_app, "new_object": new_both})
        rng = np.random.default_rng(self.settings.seed)

        def set_seeds(shape_seed: int | None = None, appearance_seed: int | None = None) -> None:
            if shape_seed is not None:
                src.shape_seed = int(shape_seed)
                if int(shape.value) != src.shape_seed:
                    shape.value = src.shape_seed
            if appearance_seed is not None:
                src.appearance_seed = int(appearance_seed)
                if int(app.value) != src.appearance_seed:
                    app.value = src.appearance_seed
            self.refresh()

        shape.on_update(lambda _e: set_seeds(shape_seed=int(shape.value)))
        app.on_update(lambda _e: set_seeds(appearance_seed=int(app.value)))
        new_shape.on_click(lambda _e: set_seeds(shape_seed=int(rng.integers(2**31 - 1))))
        new_app.on_click(lambda _e: set_seeds(appearance_seed=int(rng.integers(2**31 - 1))))
        new_both.on_click(lambda _e: set_seeds(int(rng.integers(2**31 - 1)), int(rng.integers(2**31 - 1))))

    def _build_dataset(self) -> None:
        src: DatasetSource = self.source
        counts = ", ".join(f"{n} {s}" for s, n in src.splits.items())
        legend = " · ".join(f"<span style='color:rgb{SPLIT_COLORS[s]}'>■</span> {s}" for s in src.splits)
        w, h = src.size
        self.server.gui.add_markdown(f"{len(src.views)} cameras ({counts}), images {w} x {h} px  \n{legend}  \n"
                                     "click a frustum to look through it")
        self._add_frustums(src.views, images=True)
        if src.aabb is not None:
            self.server.scene.add_line_segments("/scene_box", _box_segments(src.aabb), colors=(120, 120, 120),
                                                thickness=2.0, thickness_units="screen")

    def _add_frustums(self, views, images: bool) -> None:
        src = self.source
        scale = 0.1 * float(getattr(src, "scale", None) or np.linalg.norm(src.setup.position - src.setup.look_at))
        self.frustums = []
        shown = 0
        for i, v in enumerate(views):
            image = None
            if images and shown < self.settings.max_images:
                image = src.thumbnail(i, self.settings.thumbnail)
                shown += image is not None
            handle = self.server.scene.add_camera_frustum(
                f"/cameras/{v.split}/{i:05d}", fov=float(v.fov_y), aspect=float(v.aspect), scale=scale,
                thickness=1.5, thickness_units="screen", color=SPLIT_COLORS.get(v.split, SPLIT_COLORS["all"]),
                image=image, format="jpeg", jpeg_quality=80, wxyz=tuple(matrix_to_wxyz(v.c2w[:3, :3])),
                position=tuple(float(x) for x in v.c2w[:3, 3]))
            handle.on_click(_look_through(v))
            self.frustums.append(handle)


def torch_tensor(x):
    import torch

    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _look_through(view):
    def click(event) -> None:
        cam = event.client.camera
        forward = view.c2w[:3, 2]
        distance = float(np.linalg.norm(cam.look_at - cam.position)) or 1.0
        cam.position = tuple(float(x) for x in view.c2w[:3, 3])
        cam.look_at = tuple(float(x) for x in view.c2w[:3, 3] + forward * distance)
        cam.fov = float(view.fov_y)

    return click


@dataclass
class _CameraView:
    c2w: np.ndarray
    fov_y: float
    aspect: float
    split: str = "train"


def _cameras_as_views(cams) -> list[_CameraView]:
    c2w = cams.c2w.double().numpy()
    fov = 2.0 * np.arctan((cams.height / 2.0) / cams.intrinsics.fy.double().numpy())
    return [_CameraView(c2w[i], float(fov[i]), cams.width / cams.height) for i in range(len(c2w))]


def _box_segments(aabb: np.ndarray) -> np.ndarray:
    """The 12 edges of a box ``(2, 3)`` as segments ``(12, 2, 3)``."""
    lo, hi = aabb
    corners = np.array([[(hi if (k >> d) & 1 else lo)[d] for d in range(3)] for k in range(8)])
    edges = [(a, a | (1 << d)) for a in range(8) for d in range(3) if not (a >> d) & 1]
    return np.stack([corners[[a, b]] for a, b in edges]).astype(np.float32)


class _ClientSession:
    """The render loop of one browser: preview frames while its camera moves, a still frame after."""

    def __init__(self, viewer: Viewer, client) -> None:
        self.viewer, self.client = viewer, client
        self._cond = threading.Condition()
        self._camera: ViewCamera | None = None
        self._version = 0
        self._moved_at = 0.0
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=f"anerf-view-client-{client.client_id}", daemon=True)
        client.camera.on_update(self._camera_update)
        try:  # the browser's first camera message arrived before this session listened
            self._camera_update(client.camera)
        except AssertionError:  # no camera message yet (viser asserts on reading it)
            pass

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def poke(self) -> None:
        """Render again from the same camera (preview first, as after a move)."""
        with self._cond:
            self._version += 1
            self._moved_at = time.monotonic()
            self._cond.notify_all()

    def _camera_update(self, camera) -> None:
        view = ViewCamera.from_wxyz(camera.wxyz, camera.position, camera.fov,
                                    camera.image_width / max(1, camera.image_height))
        with self._cond:
            if self._camera is not None and np.array_equal(view.c2w, self._camera.c2w) \
                    and view.fov_y == self._camera.fov_y and view.aspect == self._camera.aspect:
                return  # the same camera again (the first message is seen twice; pages repeat themselves)
            self._camera = view
            self._version += 1
            self._moved_at = time.monotonic()
            self._cond.notify_all()

    def _next(self, done: tuple[int, int] | None) -> tuple[ViewCamera, int, int, str] | None:
        """Wait for work: ``(camera, version, rows, kind)`` with ``kind`` ``"preview"`` (a new camera),
        ``"refine"`` (twice the rows of the last frame, once the camera is still) or ``"still"`` (the
        still frame's rows); ``None`` once closed. ``done`` is ``(version, rows)`` of the last frame sent."""
        settle = self.viewer.settings.settle
        with self._cond:
            while not self._closed:
                if self._camera is not None:
                    v, still = self._version, self.viewer.still_height
                    if done is None or done[0] != v:
                        rows = self.viewer.preview_height(self._camera.aspect)
                        return self._camera, v, rows, ("still" if rows >= still else "preview")
                    if done[1] < still:
                        still_for = time.monotonic() - self._moved_at
                        if still_for >= settle:
                            rows = 2 * done[1] if 3 * done[1] < still else still  # no refinement at 2/3 of it
                            return self._camera, v, rows, ("still" if rows >= still else "refine")
                        self._cond.wait(timeout=settle - still_for)
                        continue
                self._cond.wait()
        return None

    def _loop(self) -> None:
        done: tuple[int, int] | None = None
        while True:
            job = self._next(done)
            if job is None:
                return
            camera, version, rows, kind = job
            try:
                image, seconds = self.viewer.render(camera, rows, abort=lambda v=version: self._version != v
                                                    or self._closed)
            except Exception as exc:  # noqa: BLE001 - show it in the page and the log, keep serving
                import traceback

                traceback.print_exc()
                self.viewer.status(f"render failed: {type(exc).__name__}: {exc}")
                done = (version, 1 << 30)
                continue
            if image is None:  # the camera moved on
                continue
            if self._closed:
                return
            self.client.scene.set_background_image(image, format="jpeg", jpeg_quality=self.viewer.settings.jpeg_quality)
            self.viewer.record(FrameRecord(self.client.client_id, kind, image.shape[1], image.shape[0], seconds))
            done = (version, rows)
