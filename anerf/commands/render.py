"""Render RGB and depth from a fitted run: an orbit, or camera poses from a file.

Examples::

    anerf render runs/chair --orbit --out renders/chair
    anerf render runs/chair --poses data/chair/transforms_test.json --out renders/chair_test
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder written by anerf fit")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--orbit", action="store_true", help="an orbit around the scene centre")
    what.add_argument("--poses", type=Path, help="a transforms_*.json whose cameras to render")
    parser.add_argument("--frames", type=positive_int, default=36, help="orbit frames")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--checkpoint", choices=["latest", "best"], default="best",
                        help="which checkpoint of RUN/checkpoints: best (highest test PSNR) or latest")


def run(args: argparse.Namespace) -> int:
    import imageio.v3 as iio
    import numpy as np

    from anerf.data.parsers import parse_blender
    from anerf.geometry import Cameras, orbit_poses, pose_angles
    from anerf.io import UnwritableOutput, atomic_save_image, check_writable_folder, dumps_strict
    from anerf.train.fitted import load_fitted_run, render_views

    try:
        check_writable_folder(args.out)
    except UnwritableOutput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        fitted = load_fitted_run(args.run, args.checkpoint, max_test_views=1)
    except (FileNotFoundError, ValueError) as exc:  # no run, a broken config.json or checkpoint, edited derived values, DatasetError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    model, data, background, config = fitted.model, fitted.data, fitted.background, fitted.config
    intr = data.train.intrinsics[0]
    if args.orbit:
        center = tuple(data.scene_center.tolist())
        _, elev, radius = pose_angles(data.train.c2w.double(), target=center)
        c2w = orbit_poses(args.frames, radius=float(radius.median()), elevation=float(elev.median()), target=center)
        cams = Cameras(intr, c2w.float())
    else:
        cams = parse_blender(args.poses, downscale=config.downscale).cameras
    rgb, depth, spr = render_views(model, cams, data, background, config.render_chunk, config.eval_supersample)
    args.out.mkdir(parents=True, exist_ok=True)
    frames = (rgb.numpy() * 255 + 0.5).astype(np.uint8)
    for k in range(len(cams)):
        atomic_save_image(args.out / f"rgb_{k:03d}.png", frames[k])
        np.save(args.out / f"depth_{k:03d}.npy", depth[k].numpy().astype(np.float32))
    if args.orbit:
        iio.imwrite(args.out / "orbit.gif", list(frames), extension=".gif", duration=80, loop=0)
    print(dumps_strict({"frames": len(cams), "out": str(args.out), "samples_per_ray": spr}))
    return 0
