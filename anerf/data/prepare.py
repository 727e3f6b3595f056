"""Meshes to training views: a dataset per object that nerfstudio and nerf-pytorch load unchanged.

For each object (a mesh file, or a procedural chair from a seed) this samples camera poses,
renders RGBA, metric z-depth and masks with :class:`~anerf.data.render.MeshRenderer`, splits
the views into train / val / test and writes::

    OBJECT/
      transforms.json                                                    (nerfstudio: every view)
      transforms_train.json  transforms_val.json  transforms_test.json   (Blender / NeRF-Synthetic)
      train/r_000.png   train/r_000_depth.npy (or .png)   train/r_000_mask.png   ...
      manifest.json     # written last: the object is complete

The readers' rules the files follow (tested in ``tests/data/test_prepare_readers.py``):

* ``transforms.json`` is what nerfstudio's ``nerfstudio-data`` parser opens for a folder: one
  frame per view, ``file_path`` *with* its extension relative to the folder, the file-level
  ``fl_x fl_y cx cy w h`` (nerfstudio puts pixel centres at +0.5, so ``cx = cx_ours + 0.5``),
  ``camera_model``, and ``train_filenames`` / ``val_filenames`` / ``test_filenames`` (the split
  lists nerfstudio honours instead of re-splitting).
* ``transforms_{split}.json`` are what nerfstudio's ``blender-data`` parser and nerf-pytorch's
  ``load_blender_data`` open: ``camera_angle_x`` and ``file_path`` *without* extension
  (both append ``.png``). Our :func:`~anerf.data.parsers.parse_blender` reads both forms.
* ``transform_matrix`` is camera-to-world in OpenGL axes, as Blender and nerfstudio expect.
* No split is empty (both readers fail on ``"frames": []``, nerf-pytorch needs all three files):
  with at least one view per split available each split gets its own views; with fewer views
  (``--views 1`` or ``2``, or a zero fraction) a split lists views of another split, which the
  manifest records under ``"shared_views"``.
* Depth (``depth_file_path``) is z-depth with 0 for background, exact at pixel centres (the
  renderer's ``raster_centred`` or ``raycast`` mode), stored in **millimetres of world units**:
  float32 ``.npy`` or 16-bit PNG (``1 / depth_png_scale`` world units per PNG unit). nerfstudio
  multiplies both kinds by its ``depth_unit_scale_factor`` (default ``1e-3``), so with the
  defaults it reads world units; every transforms file records the factor as
  ``depth_unit_scale_factor`` (our readers apply it) and, when it is not ``1e-3``, the nerfstudio
  flag to pass (``nerfstudio_depth_flag``).
* Masks: ``mask_path`` (Blender files) is *ours*: 255 = object, 0 = background. nerfstudio reads
  ``mask_path`` as "0 = ignore this pixel", which would drop the background from training, so
  ``transforms.json`` names the same file ``foreground_mask_path`` (nerfstudio ignores the key;
  the images' alpha channel already carries the silhouette). Neither nerfstudio's Blender parser
  nor nerf-pytorch reads masks.

A collection (a folder of meshes, or N procedural chairs) gets one folder per object and an
``index.json`` (:mod:`anerf.data.prepare_collection`). Every file is written atomically and views
already on disk are not rendered again, so a killed run resumes where it stopped; ``prepare.json``
records the options and a resumed run with different options is refused.
"""

from __future__ import annotations

import hashlib
import math
import re
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from anerf import __version__
from anerf.geometry import Cameras, Intrinsics, make_pose_sampler, opencv_to_opengl, pose_angles
from anerf.io import atomic_save_image, atomic_save_npy, atomic_write_json

__all__ = [
    "PrepareOptions",
    "MeshSource",
    "find_mesh_sources",
    "procedural_sources",
    "demo_chair_options",
    "DEMO_CHAIRS",
    "prepare_object",
    "auto_fov",
    "TOOL_VERSION",
    "DATASET_FORMAT",
    "depth_unit_scale_factor",
    "MESH_EXTENSIONS",
]

#: format 2: depth in millimetres, ``transforms.json``, Blender ``file_path`` without extension, no empty split
DATASET_FORMAT = 2
TOOL_VERSION = f"anerf-prepare {__version__} (format {DATASET_FORMAT})"
#: stored depth units per world unit of ``.npy`` depth (nerfstudio's default ``depth_unit_scale_factor`` is 1e-3)
NPY_DEPTH_SCALE = 1000.0
NERFSTUDIO_DEFAULT_DEPTH_UNIT = 1e-3
MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf", ".zip")
SPLITS = ("train", "val", "test")


@dataclass
class PrepareOptions:
    """Everything that determines the written dataset (saved in ``prepare.json``).

    Attributes:
        views: views rendered per object (split into train / val / test).
        resolution: square image size in pixels.
        sampler: pose sampler name (:func:`anerf.geometry.make_pose_sampler`).
        sampler_options: its options (radius, ranges; angles in radians).
        fov_deg: horizontal field of view; ``None`` fits the unit sphere at the nearest radius.
        seed: camera and split seed (each object also mixes in a hash of its id).
        split: fractions for train, val, test.
        normalise: ``"sphere"`` (bounding radius 1) or ``"cube"`` (into ``[-1, 1]^3``).
        up_axis: ``"z"`` keeps the mesh file's axes; ``"y"`` rotates y-up meshes to z-up.
        background: ``"transparent"`` (RGBA PNG, straight alpha) or ``"white"`` / ``"black"`` (RGB).
        depth_format: ``"npy"`` (float32) or ``"png16"``.
        depth_png_scale: PNG units per world unit for ``png16`` (1000: millimetres).
        depth_mode: renderer depth mode (``"raster_centred"`` exact at pixel centres, ``"raycast"``).
        lighting: renderer lighting (``"fixed"``, ``"camera"``, ``"flat"``).
        random_lighting: draw a random light setup per object (recorded in the manifest).
        chunk: views rendered per renderer call.
    """

    views: int = 100
    resolution: int = 64
    sampler: str = "sphere"
    sampler_options: dict = field(default_factory=lambda: {"radius": 2.5})
    fov_deg: float | None = None
    seed: int = 0
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    normalise: str = "sphere"
    up_axis: str = "z"
    background: str = "transparent"
    depth_format: str = "npy"
    depth_png_scale: float = 1000.0
    depth_mode: str = "raster_centred"
    lighting: str = "fixed"
    random_lighting: bool = False
    chunk: int = 16

    def validate(self) -> None:
        if self.views < 1:
            raise ValueError(f"views must be >= 1, got {self.views}")
        if self.resolution < 1:
            raise ValueError(f"resolution must be >= 1, got {self.resolution}")
        if len(self.split) != 3 or any(f < 0 for f in self.split) or not math.isclose(sum(self.split), 1.0,
                                                                                       abs_tol=1e-6):
            raise ValueError(f"split must be three non-negative fractions summing to 1, got {self.split}")
        if self.normalise not in ("sphere", "cube"):
            raise ValueError(f"normalise must be 'sphere' or 'cube', got {self.normalise!r}")
        if self.background not in ("transparent", "white", "black"):
            raise ValueError(f"background must be transparent, white or black, got {self.background!r}")
        if self.depth_format not in ("npy", "png16"):
            raise ValueError(f"depth_format must be 'npy' or 'png16', got {self.depth_format!r}")
        if self.fov_deg is not None and not 0 < self.fov_deg < 180:
            raise ValueError(f"fov_deg must be in (0, 180), got {self.fov_deg}")
        make_pose_sampler(self.sampler, **self.sampler_options)  # raises naming a bad option

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["split"] = list(self.split)
        return d


@dataclass
class MeshSource:
    """One object to prepare: a mesh file, or a procedural chair seed."""

    id: str
    path: Path | None = None
    chair_seed: int | None = None

    def describe(self) -> dict[str, Any]:
        """What rebuilds the mesh later (:mod:`anerf.data.object_meshes`): a file's absolute path (a path
        relative to the directory ``anerf prepare`` ran in would be lost), or the chair's seed."""
        if self.path is not None:
            return {"kind": "file", "path": str(Path(self.path).resolve())}
        return {"kind": "procedural_chair", "seed": self.chair_seed}


def _safe_id(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "object"


def find_mesh_sources(path: str | Path) -> list[MeshSource]:
    """Mesh files under ``path`` (a file or a folder, searched recursively), with unique ids.

    A ``.mtl`` or texture next to an OBJ is not a mesh; ids are the relative paths without
    the extension, made filesystem-safe.
    """
    path = Path(path)
    if path.is_file():
        return [MeshSource(_safe_id(path.stem), path=path)]
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such mesh file or folder")
    files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in MESH_EXTENSIONS)
    if not files:
        raise FileNotFoundError(f"{path}: no mesh files ({', '.join(MESH_EXTENSIONS)}) found")
    sources, seen = [], set()
    for f in files:
        base = _safe_id(str(f.relative_to(path).with_suffix("")).replace("/", "__"))
        sid, k = base, 1
        while sid in seen:  # chair.obj and chair.zip side by side
            k += 1
            sid = f"{base}_{f.suffix.lstrip('.').lower()}" if k == 2 else f"{base}_{k}"
        seen.add(sid)
        sources.append(MeshSource(sid, path=f))
    return sources


def procedural_sources(n: int, first_seed: int = 0) -> list[MeshSource]:
    """``n`` procedural chairs with seeds ``first_seed .. first_seed + n - 1``."""
    return [MeshSource(f"chair_{s:05d}", chair_seed=s) for s in range(first_seed, first_seed + n)]


#: chairs in the demo's procedural collection (``anerf demo``, ``bench/gan_quality.py``, ``tools/reproduce.py``)
DEMO_CHAIRS = 128


def demo_chair_options(views: int = 12, resolution: int = 64, radius: float = 2.5, seed: int = 0) -> PrepareOptions:
    """The demo collection's dataset options: the 3D Chairs viewpoint prior (elevation 20-30 degrees, any
    azimuth, continuous) at ``radius``, ``views`` views per chair at ``resolution`` px; the benchmarks measure
    on the same collection, so they build it from here."""
    return PrepareOptions(views=views, resolution=resolution, sampler="chairs3d",
                          sampler_options={"radius": radius, "mode": "continuous"}, seed=seed)


def auto_fov(sampler_options: dict, bounding_radius: float = 1.0, margin: float = 1.05) -> float:
    """Horizontal field of view (degrees) that fits a sphere of ``bounding_radius`` at the nearest radius."""
    radius = sampler_options.get("radius", 1.0)
    r_min = min(radius) if isinstance(radius, (list, tuple)) else float(radius)
    ratio = bounding_radius * margin / r_min
    if ratio >= 1.0:
        raise ValueError(f"cameras at radius {r_min} are inside the object's bounding sphere "
                         f"({bounding_radius * margin:.3g}); increase the radius")
    return math.degrees(2.0 * math.asin(ratio))


def _object_seed(seed: int, object_id: str) -> int:
    # stable under adding or removing other objects (unlike the position in a listing)
    return (seed * 1_000_003 + zlib.crc32(object_id.encode())) % (2**63)


def _split_counts(n: int, fractions: tuple[float, float, float]) -> list[int]:
    """Views of each split: the rounded fractions, then at least one per split with a positive
    fraction while ``n`` allows (taken from the largest split)."""
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    if n_train + n_val > n:
        n_val = n - n_train
    counts = [n_train, n_val, n - n_train - n_val]
    wanted = [i for i in range(3) if fractions[i] > 0]
    if n >= len(wanted):
        for i in wanted:
            if counts[i] == 0:
                j = max(range(3), key=lambda k: counts[k])
                counts[j] -= 1
                counts[i] += 1
    return counts


def _split_views(n: int, fractions: tuple[float, float, float], generator: torch.Generator
                 ) -> tuple[dict[str, list[int]], dict[str, list[int]]]:
    """``(own, shared)``: the views each split renders, and those it lists from other splits.

    A split left without views of its own (fewer views than splits, or a zero fraction) lists
    the views of the test split, else val, else train: no split is ever empty.
    """
    order = torch.randperm(n, generator=generator).tolist()
    counts = _split_counts(n, fractions)
    own, start = {}, 0
    for split, c in zip(SPLITS, counts):
        own[split] = sorted(order[start:start + c])
        start += c
    shared: dict[str, list[int]] = {s: [] for s in SPLITS}
    for split in SPLITS:
        if not own[split]:
            donor = next(d for d in ("test", "val", "train") if own[d])
            shared[split] = list(own[donor])
    return own, shared


def _load_source(source: MeshSource, options: PrepareOptions):
    """``(normalised mesh, normalisation dict, generator params or None, mesh info)``."""
    from anerf.data.meshes import build_chair_mesh, load_mesh, normalise_mesh, sample_chair_params

    if source.path is not None:
        mesh = load_mesh(source.path, up_axis=options.up_axis)
        digest = hashlib.sha256(source.path.read_bytes()).hexdigest()
        params = None
    else:
        chair = sample_chair_params(int(source.chair_seed))
        # built in the chair frame (metres), so the recorded normalisation maps that frame
        mesh = build_chair_mesh(chair, normalise=False)
        digest = None
        params = {"seed": source.chair_seed, "params": chair.to_dict(), "shape": chair.shape_params(),
                  "appearance": chair.appearance_params()}
    mesh, norm = normalise_mesh(mesh, mode=options.normalise)
    info = {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)), "sha256": digest,
            "watertight": bool(mesh.is_watertight)}
    return mesh, norm.to_dict(), params, info


_RENDERERS: dict[tuple, Any] = {}


def _renderer(options: PrepareOptions):
    """One renderer (GL context) per process and configuration, reused across objects."""
    from anerf.data.render import MeshRenderer

    key = (options.resolution, options.background, options.depth_mode, options.lighting)
    if key not in _RENDERERS:
        _RENDERERS[key] = MeshRenderer(options.resolution, options.resolution, background=options.background,
                                       depth_mode=options.depth_mode, lighting=options.lighting)
    return _RENDERERS[key]


def _frame_files(split: str, k: int, options: PrepareOptions) -> dict[str, str]:
    """A view's files on disk (with extensions), relative to the object's folder."""
    depth_ext = ".npy" if options.depth_format == "npy" else ".png"
    return {"file_path": f"{split}/r_{k:03d}.png", "depth_file_path": f"{split}/r_{k:03d}_depth{depth_ext}",
            "mask_path": f"{split}/r_{k:03d}_mask.png"}


def depth_unit_scale_factor(options: PrepareOptions) -> float:
    """World units per stored depth unit (nerfstudio's ``depth_unit_scale_factor``)."""
    return 1.0 / (NPY_DEPTH_SCALE if options.depth_format == "npy" else options.depth_png_scale)


def _blender_frame_paths(files: dict[str, str]) -> dict[str, str]:
    """Blender / NeRF-Synthetic form: ``./`` prefix, ``file_path`` without extension (readers append .png)."""
    out = {k: f"./{v}" for k, v in files.items()}
    out["file_path"] = out["file_path"][: -len(".png")]
    return out


def _image_array(rgba: np.ndarray, background: str) -> np.ndarray:
    """uint8 PNG pixels: straight-alpha RGBA for a transparent background, else RGB."""
    if background != "transparent":
        return (np.clip(rgba[..., :3], 0, 1) * 255 + 0.5).astype(np.uint8)
    alpha = rgba[..., 3:4]
    # the renderer composites over black (premultiplied); PNG alpha is straight
    rgb = np.where(alpha > 0, rgba[..., :3] / np.maximum(alpha, 1e-8), 0.0)
    return (np.clip(np.concatenate([rgb, alpha], -1), 0, 1) * 255 + 0.5).astype(np.uint8)


def _write_view(out_dir: Path, files: dict[str, str], rgba: np.ndarray, depth: np.ndarray, mask: np.ndarray,
                options: PrepareOptions) -> None:
    if options.depth_format == "npy":  # millimetres: nerfstudio's default unit (module docstring)
        atomic_save_npy(out_dir / files["depth_file_path"], (depth.astype(np.float64) * NPY_DEPTH_SCALE).astype(np.float32))
    else:
        units = np.round(depth.astype(np.float64) * options.depth_png_scale)
        if units.max() > 65535:
            raise ValueError(f"depth {depth.max():.3f} overflows a 16-bit PNG at scale {options.depth_png_scale}; "
                             "lower depth_png_scale or use depth_format='npy'")
        atomic_save_image(out_dir / files["depth_file_path"], units.astype(np.uint16))
    atomic_save_image(out_dir / files["mask_path"], (mask.astype(np.uint8) * 255))
    # the colour image last: a view counts as done when all three files exist
    atomic_save_image(out_dir / files["file_path"], _image_array(rgba, options.background))


def _view_done(out_dir: Path, files: dict[str, str]) -> bool:
    return all((out_dir / f).is_file() for f in files.values())


def prepare_object(
    source: MeshSource,
    out_dir: str | Path,
    options: PrepareOptions,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Render and write one object's dataset; resumes from the views already on disk.

    Args:
        source: the mesh file or procedural chair.
        out_dir: the object's folder.
        options: dataset options.
        progress: called with the number of views finished since the last call.

    Returns:
        ``{"id", "status": "ok" | "skipped" | "failed", "views_rendered", "seconds", "error"?}``.
        Mesh problems (missing, unreadable, empty, degenerate) give ``"failed"`` with an error
        naming the mesh, not an exception.
    """
    from anerf.data.meshes import MeshError

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"id": source.id, "source": source.describe(), "views_rendered": 0}
    if (out_dir / "manifest.json").is_file():
        return {**result, "status": "skipped", "seconds": 0.0}
    try:
        mesh, normalisation, params, info = _load_source(source, options)
    except MeshError as exc:
        return {**result, "status": "failed", "error": str(exc), "seconds": time.perf_counter() - t0}
    except Exception as exc:  # noqa: BLE001 - any reader failure names the mesh and the run goes on
        where = source.path if source.path is not None else f"procedural chair seed {source.chair_seed}"
        return {**result, "status": "failed", "error": f"{where}: {type(exc).__name__}: {exc}",
                "seconds": time.perf_counter() - t0}

    gen = torch.Generator().manual_seed(_object_seed(options.seed, source.id))
    sampler = make_pose_sampler(options.sampler, **options.sampler_options)
    c2w = sampler.sample(options.views, generator=gen, dtype=torch.float64)
    splits, shared = _split_views(options.views, options.split, gen)
    fov = options.fov_deg if options.fov_deg is not None else auto_fov(options.sampler_options)
    intr = Intrinsics.from_fov(math.radians(fov), options.resolution, options.resolution, dtype=torch.float64)
    cameras = Cameras(intr, c2w)

    renderer = _renderer(options)
    renderer.set_mesh(mesh)
    lights = None
    if options.random_lighting:
        lights = renderer.randomize_lighting(torch.Generator().manual_seed(_object_seed(options.seed + 1, source.id)))

    # every view's split-local index and files, then render only those not yet on disk
    todo = []
    plan: dict[str, list[tuple[int, dict[str, str]]]] = {s: [] for s in SPLITS}
    home: dict[int, dict[str, str]] = {}
    for split in SPLITS:
        for k, view in enumerate(splits[split]):
            files = _frame_files(split, k, options)
            plan[split].append((view, files))
            home[view] = files
            if not _view_done(out_dir, files):
                todo.append((view, files))
            elif progress:
                progress(1)
    for split in SPLITS:  # a split without views of its own lists another split's files
        plan[split] += [(view, home[view]) for view in shared[split]]
    for start in range(0, len(todo), options.chunk):
        batch = todo[start:start + options.chunk]
        idx = torch.tensor([v for v, _ in batch])
        out = renderer.render(cameras[idx].to(torch.float32))
        rgba = out.rgba.float().numpy() if out.rgba.dtype != torch.uint8 else out.rgba.numpy() / 255.0
        depth, mask = out.depth.numpy(), out.mask.numpy()
        for j, (_, files) in enumerate(batch):
            _write_view(out_dir, files, rgba[j], depth[j], mask[j], options)
        result["views_rendered"] += len(batch)
        if progress:
            progress(len(batch))

    azimuth, elevation, radius = pose_angles(c2w)
    c2w_gl = opencv_to_opengl(c2w)
    common = {
        "camera_angle_x": float(intr.fov_x[0]),
        "camera_angle_y": float(intr.fov_y[0]),
        "fl_x": float(intr.fx[0]), "fl_y": float(intr.fy[0]),
        # nerfstudio's principal point has pixel centres at +0.5
        "cx": float(intr.cx[0]) + 0.5, "cy": float(intr.cy[0]) + 0.5,
        "w": options.resolution, "h": options.resolution,
        "camera_model": "PINHOLE",
        "aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]],
        "scene_scale": 1.0,
        "object_id": source.id,
    }
    unit = depth_unit_scale_factor(options)
    common["depth_unit_scale_factor"] = unit
    if not math.isclose(unit, NERFSTUDIO_DEFAULT_DEPTH_UNIT, rel_tol=1e-12):
        common["nerfstudio_depth_flag"] = f"nerfstudio-data --depth-unit-scale-factor {unit!r}"

    def frame(view: int, paths: dict[str, str]) -> dict[str, Any]:
        return {**paths, "transform_matrix": c2w_gl[view].tolist(), "view_index": view,
                "azimuth": float(azimuth[view]), "elevation": float(elevation[view]), "radius": float(radius[view])}

    for split in SPLITS:  # Blender / NeRF-Synthetic: one file per split, never empty
        frames = [frame(view, _blender_frame_paths(files)) for view, files in plan[split]]
        atomic_write_json(out_dir / f"transforms_{split}.json", {**common, "frames": frames})
    # nerfstudio: every view once, with the split lists (mask under a key nerfstudio does not read)
    ns_frames = [frame(view, {"file_path": home[view]["file_path"], "depth_file_path": home[view]["depth_file_path"],
                              "foreground_mask_path": home[view]["mask_path"]})
                 for view in sorted(home)]
    split_lists = {f"{split}_filenames": [files["file_path"] for _, files in plan[split]] for split in SPLITS}
    atomic_write_json(out_dir / "transforms.json", {**common, **split_lists, "frames": ns_frames})

    manifest = {
        "tool_version": TOOL_VERSION,
        "object_id": source.id,
        "source": source.describe(),
        "mesh": info,
        "normalisation": normalisation,
        "generator": params,
        "seed": options.seed,
        "object_seed": _object_seed(options.seed, source.id),
        "sampler": sampler.describe(),
        "fov_deg": fov,
        "options": options.to_dict(),
        "lights": None if lights is None else {k: np.asarray(v).tolist() for k, v in asdict(lights).items()},
        "views": {s: len(plan[s]) for s in SPLITS},
        "shared_views": {s: len(shared[s]) for s in SPLITS if shared[s]},
        "depth": {"kind": "z-depth", "background": 0.0, "mode": options.depth_mode,
                  "format": options.depth_format, "depth_unit_scale_factor": unit,
                  "note": "exact at pixel centres" if options.depth_mode in ("raster_centred", "raycast")
                  else "one MSAA sample, offset from the pixel centre"},
        "masks": "mask_path / foreground_mask_path: 255 = object, 0 = background (nerfstudio's mask_path means "
                 "0 = ignore the pixel, so transforms.json does not use that key)",
    }
    atomic_write_json(out_dir / "manifest.json", manifest)  # last: marks the object complete
    return {**result, "status": "ok", "seconds": time.perf_counter() - t0}
