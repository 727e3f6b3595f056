"""Pose-sampling sanity viewer: draw a dataset's cameras, or a sampler's, around the object.

Examples::

    anerf view-poses ../shared/data/nerf_synthetic_lego/transforms_train.json --out lego_poses.png
    anerf view-poses ../shared/data/llff_fern --out fern_poses.png
    anerf view-poses --sampler hemisphere --radius 2.5 --views 300 --out hemi.png --mesh chair.obj

The picture shows frustums with their image-up vectors (red) in three orthographic views,
histograms of azimuth and elevation, and the look-at error: the distance of each optical
axis from the scene centre (by default the point closest to all optical axes, least squares).
A JSON line with the statistics is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from anerf.commands.arg_types import float_in, positive_int
from anerf.commands.sampler_args import add_sampler_arguments, sampler_options_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", nargs="?", type=Path,
                        help="a transforms_*.json, a Blender/nerfstudio scene folder, an LLFF folder "
                             "(poses_bounds.npy) or a prepared collection (index.json: first object)")
    parser.add_argument("--split", default="all", help="Blender split to draw: train, val, test or all")
    add_sampler_arguments(parser, default=None)
    parser.add_argument("--views", type=positive_int, default=200, help="poses drawn from --sampler")
    parser.add_argument("--seed", type=int, default=0, help="seed of the poses drawn from --sampler")
    parser.add_argument("--fov", type=float_in(0, 180), default=45.0, help="sampler mode: field of view of the frustums (deg)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--mesh", type=Path, help="draw this mesh's vertices")
    parser.add_argument("--glb", type=Path, help="also write the frustums (and --mesh) as a GLB to view interactively")
    parser.add_argument("--normalise", choices=["none", "sphere", "cube"], default="none",
                        help="normalise --mesh as the preparation tool does")
    parser.add_argument("--center", type=float, nargs=3, default=None,
                        help="scene centre (default: closest point to the optical axes)")


def _load_dataset(path: Path, split: str):
    """``(cameras, title, bbox)`` from any supported dataset path."""
    from anerf.data.parsers import parse_blender, parse_llff
    from anerf.data.parsers.errors import DatasetWarning
    from anerf.geometry import Cameras

    if path.is_dir() and (path / "index.json").is_file():
        index = json.loads((path / "index.json").read_text())
        if not index.get("objects"):
            raise ValueError(f"{path / 'index.json'}: no prepared objects listed")
        path = path / index["objects"][0]["path"]
    if path.is_dir() and (path / "poses_bounds.npy").is_file():
        scene = parse_llff(path)
        return scene.cameras, f"LLFF {path.name} (recentred)", None
    if path.is_file():
        files = [path]
    elif split == "all":  # nerfstudio's transforms.json lists every view once; else every split's file
        files = [path / "transforms.json"] if (path / "transforms.json").is_file() else sorted(
            path.glob("transforms_*.json"))
    else:
        files = [path / f"transforms_{split}.json"]
    if not files:
        raise ValueError(f"{path}: no transforms_*.json or poses_bounds.npy found")
    with warnings.catch_warnings():  # the viewer needs cameras only; missing images do not matter
        warnings.simplefilter("ignore", DatasetWarning)
        scenes = [parse_blender(f) for f in files]
    cams = Cameras.cat([s.cameras for s in scenes]) if len(scenes) > 1 else scenes[0].cameras
    meta = json.loads(files[0].read_text())
    bbox = None
    if "aabb" in meta:
        from anerf.data.scene_data import scene_box

        lo, hi = scene_box(meta, files[0]).double().numpy()  # DatasetError naming the file and 'aabb'
        bbox = (lo, hi)
    return cams, f"{path.name}: {', '.join(f.name for f in files)}", bbox


def run(args: argparse.Namespace) -> int:
    import math

    from anerf.geometry import Cameras, Intrinsics, make_pose_sampler, optical_axes_focus
    from anerf.viz.pose_plot import plot_poses

    from anerf.data.meshes import MeshError
    from anerf.io import check_writable_file, dumps_strict

    if (args.dataset is None) == (args.sampler is None):
        print("error: give either a DATASET or --sampler NAME", file=sys.stderr)
        return 2
    try:
        check_writable_file(args.out)
        if args.glb is not None:
            check_writable_file(args.glb, what="--glb")
        if args.dataset is not None:
            cameras, title, bbox = _load_dataset(args.dataset, args.split)
        else:
            sampler = make_pose_sampler(args.sampler, **sampler_options_from_args(args))
            c2w = sampler.sample(args.views, generator=torch.Generator().manual_seed(args.seed))
            cameras = Cameras(Intrinsics.from_fov(math.radians(args.fov), 64, 64), c2w)
            title = f"sampler {sampler.describe()['name']} {sampler.options()}"
            bbox = (np.full(3, -1.0), np.full(3, 1.0))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    points = mesh = None
    if args.mesh is not None:
        from anerf.data.meshes import load_mesh, normalise_mesh

        try:
            mesh = load_mesh(args.mesh)
        except MeshError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if args.normalise != "none":
            mesh, _ = normalise_mesh(mesh, mode=args.normalise)
        points = np.asarray(mesh.vertices)
        if bbox is None:
            bbox = (points.min(0), points.max(0))
    center = (torch.tensor(args.center, dtype=torch.float64) if args.center
              else optical_axes_focus(cameras.c2w.double()))
    stats = plot_poses(cameras, args.out, center=tuple(center.tolist()), bbox=bbox, points=points, title=title)
    if args.glb is not None:
        from anerf.viz.pose_plot import export_poses_glb

        stats["glb"] = str(export_poses_glb(cameras, args.glb, mesh=mesh))
    print(dumps_strict({"out": str(args.out), "center": [round(c, 6) for c in center.tolist()], **stats}))
    return 0
