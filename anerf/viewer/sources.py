"""What ``anerf view PATH`` shows, loaded and rendered without any viewer library.

:func:`open_source` tells the three kinds of path apart:

* a run folder whose ``config.json`` says ``"kind": "fit"`` (``anerf fit``) -> :class:`FittedSceneSource`;
* a run folder whose ``config.json`` says ``"kind": "gan"`` (``anerf train``) -> :class:`GeneratorSource`;
* a dataset -> :class:`DatasetSource`: a Blender / nerfstudio folder or transforms file, an LLFF folder
  (``poses_bounds.npy``), a prepared collection (``index.json``: one object at a time) or a 3D Chairs
  tree (one model at a time);

and raises :class:`ViewerError` naming the path for anything else.

Cameras come from the browser as a :class:`ViewCamera`: an OpenCV camera-to-world pose (the browser
viewer's convention as well: x right, y down, z forward), a vertical field of view and the
canvas' aspect ratio. The renderers draw it at any height with a centred principal point, under
``torch.no_grad`` and in chunks of rays; :meth:`FittedSceneSource.render` can stop between chunks
when the camera moved on (``abort``).
"""

from __future__ import annotations

import json
import math
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from anerf.geometry import Cameras, Intrinsics

__all__ = ["ViewerError", "ViewCamera", "CameraSetup", "DatasetView", "DatasetSource", "FittedSceneSource",
           "GeneratorSource", "open_source", "wxyz_to_matrix", "matrix_to_wxyz"]

SPLIT_COLORS = {"train": (40, 110, 220), "val": (230, 140, 20), "test": (30, 160, 70), "all": (90, 90, 90)}


class ViewerError(ValueError):
    """A path the viewer cannot show, with the reason (the message names the path)."""


# ----------------------------------------------------------------------------- cameras
def wxyz_to_matrix(wxyz) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a unit quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_wxyz(rotation) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix ``(3, 3)`` (Shepperd's method, ``w >= 0``)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


@dataclass
class ViewCamera:
    """A browser camera: OpenCV camera-to-world ``c2w (4, 4)``, vertical field of view (radians) and
    the canvas' width / height."""

    c2w: np.ndarray
    fov_y: float
    aspect: float

    @classmethod
    def from_wxyz(cls, wxyz, position, fov_y: float, aspect: float) -> "ViewCamera":
        c2w = np.eye(4)
        c2w[:3, :3] = wxyz_to_matrix(wxyz)
        c2w[:3, 3] = np.asarray(position, dtype=np.float64)
        return cls(c2w, float(fov_y), float(aspect))

    def size(self, height: int, max_aspect: float = 3.0) -> tuple[int, int]:
        """``(width, height)`` of a render ``height`` pixels tall at this aspect (clamped to ``max_aspect``)."""
        aspect = min(max(self.aspect, 1.0 / max_aspect), max_aspect)
        return max(1, round(height * aspect)), max(1, int(height))

    def cameras(self, height: int) -> Cameras:
        """One pinhole camera ``height`` pixels tall, square pixels, centred principal point."""
        width, height = self.size(height)
        fy = (height / 2.0) / math.tan(self.fov_y / 2.0)
        fov_x = 2.0 * math.atan((width / 2.0) / fy)
        intr = Intrinsics.from_fov(fov_x, width, height, fov_y=self.fov_y, dtype=torch.float32)
        return Cameras(intr, torch.as_tensor(self.c2w, dtype=torch.float32).reshape(1, 4, 4))


@dataclass
class CameraSetup:
    """Where the browser camera starts and how it orbits: ``position``, ``look_at``, world ``up``
    (3-vectors) and the vertical field of view (radians)."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    fov_y: float


def _fov_y(cams: Cameras, index: int = 0) -> float:
    return float(2.0 * torch.atan((cams.height / 2.0) / cams.intrinsics.fy[index]))


def _world_up(c2w: torch.Tensor) -> np.ndarray:
    """Mean image-up direction of the cameras (``-y`` of OpenCV axes), normalised; ``+z`` if they disagree."""
    up = (-c2w[:, :3, 1].double()).mean(0).numpy()
    n = np.linalg.norm(up)
    return up / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


def _focus(c2w: torch.Tensor) -> tuple[np.ndarray, bool]:
    """The point closest to all optical axes and whether it lies in front of most cameras (an
    inward-facing capture); else the centroid of the camera centres one mean distance ahead."""
    from anerf.geometry import optical_axes_focus

    c2w = c2w.double()
    centres, axes = c2w[:, :3, 3], c2w[:, :3, 2]
    if len(c2w) >= 2:
        focus = optical_axes_focus(c2w)
        ahead = ((focus - centres) * axes).sum(-1)
        if bool((ahead > 0).float().mean() > 0.8):
            return focus.numpy(), True
    spread = float((centres - centres.mean(0)).norm(dim=-1).mean()) if len(c2w) > 1 else 0.0
    forward = axes.mean(0)
    forward = forward / forward.norm().clamp_min(1e-9)
    return (centres.mean(0) + forward * max(spread * 3.0, 1.0)).numpy(), False


def _setup_from_cameras(cams: Cameras, look_at: np.ndarray | None = None) -> CameraSetup:
    """Start at the first camera, looking at ``look_at`` (default: the capture's focus)."""
    c2w = cams.c2w.double()
    focus = _focus(c2w)[0] if look_at is None else np.asarray(look_at, dtype=np.float64)
    return CameraSetup(c2w[0, :3, 3].numpy(), focus, _world_up(c2w), _fov_y(cams))


def _to_uint8(rgb: torch.Tensor) -> np.ndarray:
    return (rgb.clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)


# ----------------------------------------------------------------------------- datasets
@dataclass
class DatasetView:
    """One camera of a dataset: OpenCV ``c2w (4, 4)``, vertical field of view, width / height, its split,
    its frame name and its image (``None`` when absent on disk)."""

    c2w: np.ndarray
    fov_y: float
    aspect: float
    split: str
    name: str
    image_path: Path | None


@dataclass
class DatasetSource:
    """A dataset's cameras (every split) and images, for frustums in the browser."""

    path: Path
    title: str
    views: list[DatasetView]
    size: tuple[int, int]  # (width, height) of the images
    setup: CameraSetup
    scale: float  # a length that fits the capture (median camera distance to its focus)
    aabb: np.ndarray | None = None  # (2, 3) scene box when the dataset gives one
    kind: str = field(default="dataset", init=False)

    @property
    def splits(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for v in self.views:
            counts[v.split] = counts.get(v.split, 0) + 1
        return counts

    def thumbnail(self, index: int, height: int = 64) -> np.ndarray | None:
        """View ``index``'s image at most ``height`` pixels tall, ``(h, w, 3)`` uint8 (alpha over
        white), or ``None`` when its image is missing or unreadable."""
        from anerf.data.parsers import DatasetError, read_image

        path = self.views[index].image_path
        if path is None:
            return None
        try:
            img = read_image(path)
        except (DatasetError, OSError, ValueError):
            return None
        if img.shape[-1] == 4:
            img = img[..., :3] * img[..., 3:] + (1.0 - img[..., 3:])
        img = img[..., :3]
        h, w = img.shape[:2]
        if h > height:
            size = (height, max(1, round(w * height / h)))
            img = torch.nn.functional.interpolate(img.permute(2, 0, 1)[None], size=size, mode="bilinear",
                                                  antialias=True, align_corners=False)[0].permute(1, 2, 0)
        return _to_uint8(img)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path, obj: str | None = None) -> "DatasetSource":
        """Read any posed dataset ``path`` (see the module docstring); ``obj`` picks the object of a
        prepared collection or the model of a 3D Chairs tree (a name or an index; default the first).

        Raises:
            ViewerError: the path is no dataset the viewer knows, or holds no cameras.
            DatasetError: a dataset file is malformed (naming the file and field).
        """
        from anerf.data.parsers import DatasetWarning

        path = Path(path)
        with warnings.catch_warnings():  # frames without images are shown as empty frustums
            warnings.simplefilter("ignore", DatasetWarning)
            if path.is_dir() and (path / "index.json").is_file():
                return cls._load_collection(path, obj)
            if obj is not None and not _chairs3d_models(path):
                raise ViewerError(f"{path}: --object picks an object of a prepared collection (index.json) or a "
                                  "model of a 3D Chairs tree; this is neither")
            if path.is_dir() and (path / "poses_bounds.npy").is_file():
                return cls._load_llff(path)
            if path.is_file() and path.suffix == ".json":
                return cls._load_blender(path)
            if path.is_dir() and ((path / "transforms.json").is_file() or any(path.glob("transforms_*.json"))):
                return cls._load_blender(path)
            models = _chairs3d_models(path)
            if models:
                return cls._load_chairs3d(path, models, obj)
        raise ViewerError(_not_viewable(path))

    @classmethod
    def _from_scenes(cls, path: Path, title: str, parts: list[tuple[str, Any]], aabb=None,
                     look_at=None) -> "DatasetSource":
        """From ``(split, ParsedScene)`` pairs."""
        views: list[DatasetView] = []
        for split, scene in parts:
            cams = scene.cameras
            for i in range(len(scene)):
                views.append(DatasetView(cams.c2w[i].double().numpy(), _fov_y(cams, i), cams.width / cams.height,
                                         split, str(scene.names[i]), scene.image_paths[i]))
        if not views:
            raise ViewerError(f"{path}: the dataset lists no cameras")
        all_cams = Cameras.cat([s.cameras for _, s in parts]) if len(parts) > 1 else parts[0][1].cameras
        setup = _setup_from_cameras(all_cams, look_at)
        centres = all_cams.c2w[:, :3, 3].double().numpy()
        scale = float(np.median(np.linalg.norm(centres - setup.look_at, axis=-1)))
        if not scale > 0:
            scale = 1.0
        # start behind the first camera, far enough out to see every frustum (a 60 degree view at 2.2x
        # the capture's radius holds a sphere of cameras around the focus)
        reach = float(np.max(np.linalg.norm(centres - setup.look_at, axis=-1)))
        away = setup.position - setup.look_at
        away = away / max(float(np.linalg.norm(away)), 1e-9)
        setup = CameraSetup(setup.look_at + away * 2.2 * max(reach, 1e-3), setup.look_at, setup.up,
                            max(setup.fov_y, math.radians(60.0)))
        return cls(path, title, views, (all_cams.width, all_cams.height), setup, scale,
                   None if aabb is None else np.asarray(aabb, dtype=np.float64).reshape(2, 3))

    @classmethod
    def _load_blender(cls, path: Path) -> "DatasetSource":
        from anerf.data.parsers import parse_blender

        if path.is_file():
            scene = parse_blender(path)
            split = scene.metadata.get("split") or "all"
            parts, meta, files = [(split if split in SPLIT_COLORS else "all", scene)], path, [path.name]
        else:
            ns = path / "transforms.json"
            ns_meta = _read_json(ns) if ns.is_file() else {}
            if any(f"{s}_filenames" in ns_meta for s in ("train", "val", "test")):
                # nerfstudio's split lists: every split once, as nerfstudio reads them
                parts = [(s, parse_blender(ns, s, split_lists=True)) for s in ("train", "val", "test")
                         if f"{s}_filenames" in ns_meta]
                meta, files = ns, ["transforms.json"]
            else:
                per_split = [(s, path / f"transforms_{s}.json") for s in ("train", "val", "test")
                             if (path / f"transforms_{s}.json").is_file()]
                if per_split:
                    parts = [(s, parse_blender(f)) for s, f in per_split]
                    meta, files = per_split[0][1], [f.name for _, f in per_split]
                else:  # transforms.json without split lists (every frame), or other transforms_*.json
                    found = [ns] if ns.is_file() else sorted(path.glob("transforms_*.json"))
                    parts = [("all", parse_blender(f)) for f in found]
                    meta, files = found[0], [f.name for f in found]
        extra = _read_json(meta)
        aabb = extra.get("aabb") if isinstance(extra, dict) else None
        look_at = np.asarray(aabb, dtype=np.float64).mean(0) if aabb is not None else None
        return cls._from_scenes(path, f"{path.name}: {', '.join(files)}", parts, aabb, look_at)

    @classmethod
    def _load_llff(cls, path: Path) -> "DatasetSource":
        from anerf.data.parsers import parse_llff

        scene = parse_llff(path)
        train, test = scene.metadata.get("i_train"), scene.metadata.get("i_test")
        parts = [("train", scene.subset(train)), ("test", scene.subset(test))] if test else [("all", scene)]
        return cls._from_scenes(path, f"LLFF {path.name} (recentred)", [p for p in parts if len(p[1])])

    @classmethod
    def _load_collection(cls, path: Path, obj: str | None) -> "DatasetSource":
        index = _read_json(path / "index.json")
        objects = index.get("objects") if isinstance(index, dict) else None
        if not objects:
            raise ViewerError(f"{path / 'index.json'}: lists no prepared objects (field 'objects')")
        pick = _pick(objects, obj, lambda o: str(o.get("id", o.get("path"))), path / "index.json")
        source = cls.load(path / objects[pick]["path"])
        source.path, source.title = path, f"{path.name}, object {pick + 1}/{len(objects)}: {source.title}"
        return source

    @classmethod
    def _load_chairs3d(cls, path: Path, models: list[Path], obj: str | None) -> "DatasetSource":
        from anerf.data.parsers import parse_chairs3d

        pick = _pick(models, obj, lambda m: m.name, path)
        scene = parse_chairs3d(models[pick])
        return cls._from_scenes(path, f"3D Chairs {path.name}, model {models[pick].name} "
                                      f"({pick + 1}/{len(models)})", [("all", scene)], look_at=np.zeros(3))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ViewerError(f"{path}: not a readable JSON file ({exc})") from None


def _pick(items: list, wanted: str | None, name: Callable[[Any], str], where: Path) -> int:
    """Index of ``wanted`` (a name, or an index from 0) among ``items``; 0 when ``None``."""
    if wanted is None:
        return 0
    names = [name(x) for x in items]
    if wanted in names:
        return names.index(wanted)
    if wanted.lstrip("-").isdigit() and 0 <= int(wanted) < len(items):
        return int(wanted)
    shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
    raise ViewerError(f"{where}: no object {wanted!r} (give a name or an index 0..{len(items) - 1}: {shown})")


def _chairs3d_models(path: Path) -> list[Path]:
    """Model folders (``<model>/renders/``) of a 3D Chairs tree, or ``[]``."""
    if not path.is_dir():
        return []
    if (path / "renders").is_dir():
        return [path]
    root = path / "rendered_chairs" if (path / "rendered_chairs").is_dir() else path
    return sorted(d for d in root.iterdir() if d.is_dir() and (d / "renders").is_dir())


def _not_viewable(path: Path) -> str:
    return (f"{path}: nothing to view here: expected a run folder of anerf fit or anerf train (config.json with "
            "'kind' 'fit' or 'gan') or a posed dataset (transforms.json, transforms_*.json, poses_bounds.npy, a "
            "prepared collection's index.json, or a 3D Chairs tree)")


# ----------------------------------------------------------------------------- fitted scenes
class FittedSceneSource:
    """A run folder of ``anerf fit``: its field rendered from any camera.

    Args:
        run: the run folder.
        checkpoint: ``"best"`` (highest test PSNR; ``latest`` when absent) or ``"latest"``.
        chunk: rays per forward pass (default: the run's ``render_chunk``).
    """

    kind = "fit"

    def __init__(self, run: str | Path, checkpoint: str = "best", chunk: int | None = None) -> None:
        from anerf.train.fitted import load_fitted_run

        self.path = Path(run)
        try:
            fitted = load_fitted_run(self.path, checkpoint, max_test_views=1)
        except (FileNotFoundError, ValueError) as exc:  # an unreadable checkpoint, edited derived values
            raise ViewerError(str(exc)) from None
        self.model = fitted.model
        self.data = fitted.data
        self.background = fitted.background
        self.step = fitted.step
        self.checkpoint = fitted.checkpoint
        self.chunk = int(chunk or fitted.config.render_chunk)
        train = self.data.train
        self.size = (train.width, train.height)
        look_at = None if self.data.unbounded else self.data.scene_center.double().numpy()
        self.setup = _setup_from_cameras(train, look_at)
        self.title = f"{self.path.name}: anerf fit run, step {self.step} ({self.checkpoint.name}), " \
                     f"data {self.data.source}"

    @property
    def cameras(self) -> Cameras:
        """The training cameras (drawn as frustums on request)."""
        return self.data.train

    def render(self, camera: ViewCamera, height: int, abort: Callable[[], bool] | None = None
               ) -> np.ndarray | None:
        """RGB ``(height, W, 3)`` uint8 over the run's evaluation background, or ``None`` when ``abort()``
        turned true between two chunks of rays."""

        cams = camera.cameras(height)
        o, d, n, f = self.data.rays(cams)
        bg = self.background.for_evaluation().color
        rgb = torch.empty(o.shape[0], 3)
        with torch.no_grad():
            for s in range(0, o.shape[0], self.chunk):
                if abort is not None and abort():
                    return None
                e = min(o.shape[0], s + self.chunk)
                out = self.model.render(o[s:e], d[s:e], n[s:e], f[s:e], bg, training=False, chunk=self.chunk)
                rgb[s:e] = out["rgb"].float().cpu()
        return _to_uint8(rgb.reshape(cams.height, cams.width, 3))


# ----------------------------------------------------------------------------- generators
class GeneratorSource:
    """A run folder of ``anerf train``: the generator rendered from any camera, for chosen codes.

    The shape code comes from ``shape_seed`` and the appearance code from ``appearance_seed``
    (each the matching part of one ``sample_latents`` draw with that seed), so either can change
    alone. Radiance-field generators (MLP, tri-planes, voxels) render at any camera and size;
    HoloGAN renders its own size from the camera's azimuth and elevation; the 2D GAN has no camera.

    Args:
        run: the run folder.
        checkpoint: ``"latest"`` or ``"best"`` (lowest KID so far).
        raw: the raw generator instead of its EMA.
    """

    kind = "gan"

    def __init__(self, run: str | Path, checkpoint: str = "latest", raw: bool = False) -> None:
        from anerf.models.gan import registry
        from anerf.models.gan.generator import PosedGenerator
        from anerf.train.gan_run import load_run
        from anerf.geometry import canonical_view

        self.path = Path(run)
        try:
            r, meta = load_run(self.path, checkpoint)
        except (FileNotFoundError, ValueError) as exc:  # an unreadable checkpoint, edited derived values
            raise ViewerError(str(exc)) from None
        self.G = (r.G if raw else r.G_ema).cpu().eval()
        self.step = int(meta["step"])
        self.chunk = int(r.config.render_chunk)
        self.model = str(r.config.model)
        self.posed = isinstance(self.G, PosedGenerator)
        self.free_camera = self.posed and registry.model_spec(r.config.model).free_camera
        self.shape_dim = int(getattr(self.G, "shape_dim", 0))
        self.appearance_dim = int(getattr(self.G, "appearance_dim", 0))
        self.shape_seed = 0
        self.appearance_seed = 0
        self._lock = threading.Lock()  # render swaps the generator's intrinsics
        h, w = self.G.resolution
        self.size = (int(w), int(h))
        if self.posed:
            az, el, radius, _ = canonical_view(self.G.pose_sampler)
            target = np.asarray(self.G.pose_sampler.target, dtype=np.float64)
            up = np.asarray(self.G.pose_sampler.up, dtype=np.float64)
            from anerf.geometry import look_at, spherical_to_cartesian

            eye = spherical_to_cartesian(torch.tensor([az]), torch.tensor([el]), radius).double()[0].numpy() + target
            view = look_at(torch.tensor(eye), torch.tensor(target), up=torch.tensor(up))
            intr = self.G.intrinsics
            fov_y = float(2.0 * torch.atan((intr.height / 2.0) / intr.fy[0]))
            self.setup = CameraSetup(view[:3, 3].numpy(), target, up / np.linalg.norm(up), fov_y)
            self.aabb = self.G.aabb.detach().cpu().double().numpy()
        else:
            self.setup = CameraSetup(np.array([0.0, -3.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                                     math.radians(40.0))
            self.aabb = None
        self.title = f"{self.path.name}: anerf train run ({self.model}), step {self.step}"

    def codes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``z_shape (1, shape_dim)`` from ``shape_seed``, ``z_app (1, appearance_dim)`` from ``appearance_seed``."""
        zs, _ = self.G.sample_latents(1, torch.Generator().manual_seed(int(self.shape_seed)))
        _, za = self.G.sample_latents(1, torch.Generator().manual_seed(int(self.appearance_seed)))
        return zs, za

    def render(self, camera: ViewCamera, height: int, abort: Callable[[], bool] | None = None
               ) -> np.ndarray | None:
        """RGB ``(h, w, 3)`` uint8 of the current codes: ``height`` pixels tall from ``camera`` for
        radiance-field generators, the generator's own size otherwise."""
        zs, za = self.codes()
        c2w = torch.as_tensor(camera.c2w, dtype=torch.float32).reshape(1, 4, 4)
        with self._lock, torch.no_grad():
            if not self.free_camera:
                out = self.G.render(zs, za, c2w, None, training=False, chunk=self.chunk)
            else:
                native = self.G.intrinsics
                self.G.intrinsics = camera.cameras(height).intrinsics
                try:
                    out = self.G.render(zs, za, c2w, None, training=False, chunk=self.chunk)
                finally:
                    self.G.intrinsics = native
        return _to_uint8(out["rgb"][0].permute(1, 2, 0))


# ----------------------------------------------------------------------------- detection
def open_source(path: str | Path, *, checkpoint: str | None = None, raw: bool = False, obj: str | None = None,
                chunk: int | None = None):
    """The viewer's source for ``path``: :class:`FittedSceneSource`, :class:`GeneratorSource` or
    :class:`DatasetSource` (see the module docstring).

    Args:
        checkpoint: for run folders, ``"best"`` or ``"latest"`` (default: best for fits, latest for generators).
        raw: generator runs: the raw generator instead of the EMA one.
        obj: datasets: the object of a prepared collection or model of a 3D Chairs tree.
        chunk: fitted scenes: rays per forward pass.

    Raises:
        ViewerError: ``path`` does not exist or is none of the three (the message names it), or the
            run has no checkpoint yet.
        DatasetError: a dataset file is malformed.
    """
    path = Path(path)
    if not path.exists():
        raise ViewerError(f"{path}: no such file or folder")
    cfg = path / "config.json"
    if path.is_dir() and cfg.is_file():
        saved = _read_json(cfg)
        if not isinstance(saved, dict):
            raise ViewerError(f"{cfg}: expected a JSON object (a run's config.json)")
        kind = saved.get("kind", "fit" if "derived" in saved else None)
        if kind == "fit":
            return FittedSceneSource(path, checkpoint or "best", chunk=chunk)
        if kind == "gan":
            return GeneratorSource(path, checkpoint or "latest", raw=raw)
        raise ViewerError(f"{cfg}: field 'kind' is {kind!r}; the viewer shows runs of anerf fit ('fit') and "
                          "anerf train ('gan')")
    return DatasetSource.load(path, obj)
