"""The main demo job: sample camera poses with every sampler and draw the sanity pictures.

Writes one ``poses_<sampler>.png`` per pose sampler (frustums in three views, azimuth and
elevation coverage, look-at error) and ``summary.json`` with the statistics, so a newcomer
can see in a minute that the camera geometry behaves: cameras on their sphere, looking at
the centre, the hemisphere covered evenly in area.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--views", type=int, default=200, help="poses drawn per sampler")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--radius", type=float, default=2.5, help="camera distance to the object")


def run(args: argparse.Namespace) -> int:
    from anerf.geometry import Cameras, Intrinsics, make_pose_sampler
    from anerf.viz.pose_plot import plot_poses

    samplers = {
        "sphere": {},
        "hemisphere": {},
        "ranges": {"azimuth_range": [0.0, math.pi], "elevation_range": [math.radians(10), math.radians(40)]},
        "gaussian": {"mean_azimuth": math.pi / 2, "mean_elevation": 0.0},
        "grafprior": {"u_range": [0.0, 1.0], "v_range": [0.0, 0.5]},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    intrinsics = Intrinsics.from_fov(math.radians(45.0), 64, 64)
    box = (torch.full((3,), -1.0).numpy(), torch.full((3,), 1.0).numpy())
    summary = {}
    for name, options in samplers.items():
        sampler = make_pose_sampler(name, radius=args.radius, **options)
        c2w = sampler.sample(args.views, generator=torch.Generator().manual_seed(args.seed))
        stats = plot_poses(Cameras(intrinsics, c2w), args.out / f"poses_{name}.png", bbox=box,
                           title=f"sampler '{name}' {sampler.options()}")
        summary[name] = {"sampler": sampler.describe(), **stats}
        print(f"[demo] {name:10s} {stats['cameras']} cameras, radius {stats['radius_min']:.3f}..{stats['radius_max']:.3f}, "
              f"elevation {stats['elevation_min_deg']:.1f}..{stats['elevation_max_deg']:.1f} deg, "
              f"look-at error max {stats['look_at_error_max']:.2e} -> {args.out / f'poses_{name}.png'}")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return 0
