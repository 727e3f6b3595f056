"""The main demo job, with no arguments and no downloads: from CAD chairs to a 3D-aware generator.

1. One ``poses_<sampler>.png`` per pose sampler (frustums in three views, azimuth and
   elevation coverage, look-at error): cameras on their sphere, looking at the centre, the
   hemisphere covered evenly in area.
2. ``chairs/``: procedural CAD chairs rendered into a nerfstudio / Blender dataset (RGBA,
   z-depth, masks), ``chairs.png`` (colour, depth and mask of the first chairs' first view)
   and the multiview-consistency check of that dataset.
3. ``run/``: ANeRF trained on those renders with the ``chairs-tiny`` preset (tri-planes, D sees colour + silhouette) for
   ``--minutes`` (10 by default) on the CPU: ``run/metrics.jsonl`` (losses, time per iteration,
   the KID to the real images and the silhouette metrics from step 0 on), ``run/samples/``,
   checkpoints (a rerun resumes).
4. ``samples/``: the trained generator's identity grid, depth, orbit GIFs and the shape /
   appearance swap grid, plus real views next to samples at the same poses.

``summary.json`` holds the statistics of all four.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch

from anerf.commands.arg_types import nonnegative_float, nonnegative_int, positive_float, positive_int
from anerf.data.prepare import DEMO_CHAIRS
from anerf.io import atomic_write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--views", type=positive_int, default=200, help="poses drawn per sampler")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the sampler poses, the procedural chairs' views, the training run and its samples")
    parser.add_argument("--radius", type=positive_float, default=2.5, help="camera distance to the object")
    parser.add_argument("--chairs", type=nonnegative_int, default=DEMO_CHAIRS,
                        help="procedural chairs to render (0: skip)")
    parser.add_argument("--chair-views", type=positive_int, default=12, help="views per chair")
    parser.add_argument("--res", type=positive_int, default=64, help="chair image size")
    parser.add_argument("--preset", default="chairs-tiny", help="anerf train preset")
    parser.add_argument("--minutes", type=nonnegative_float, default=10.0, help="training budget (0: no training)")
    parser.add_argument("--samples", type=positive_int, default=16, help="identities in the sample pictures")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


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
    if args.chairs > 0:
        summary["chairs"] = _chairs(args)
        atomic_write_json(args.out / "summary.json", summary)
        if args.minutes > 0:
            from anerf.train.run_folder import RunFolderError

            try:
                summary["train"] = _train_and_sample(args)
            except RunFolderError as exc:  # e.g. a run of an older demo preset: refused, left as it is
                print(f"error: {exc}\n(the demo resumes its own run only: remove {args.out / 'run'} to train "
                      "afresh, or pass another --out)", file=sys.stderr)
                return 2
    atomic_write_json(args.out / "summary.json", summary)
    return 0


def _train_and_sample(args: argparse.Namespace) -> dict:
    """Train ANeRF on the rendered chairs, then sample it; report the KID curve."""
    from anerf.config import gan_preset
    from anerf.data.collections import load_collection
    from anerf.train.adversarial import train
    from anerf.train.gan_run import load_run
    from anerf.train.samples import write_samples

    config = gan_preset(args.preset)
    config.minutes = args.minutes
    config.iters = None  # the time budget ends the run
    config.seed = args.seed
    run_dir = args.out / "run"
    print(f"[demo] training ANeRF ({args.preset}, {config.resolution} px) for {args.minutes:g} min -> {run_dir}")
    result = train(args.out / "chairs", run_dir, config, progress=not args.quiet)
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    curve = [(r["step"], r["kid"]) for r in records if "kid" in r]
    its = [r["s_per_it"] for r in records if "s_per_it" in r]
    run, _ = load_run(run_dir)
    collection = load_collection(args.out / "chairs", config.resolution)
    written = write_samples(run.G_ema, args.out / "samples", n=args.samples, seed=args.seed,
                            chunk=config.render_chunk, collection=collection)
    kid0, kid1 = curve[0][1], curve[-1][1]
    sil = [r for r in records if "sil_fake_semi_transparent" in r]
    print(f"[demo] {result['step']} iterations in {result['seconds']:.0f} s "
          f"({sorted(its)[len(its) // 2]:.3f} s/it median); KID (random-conv features) "
          f"{kid0:.2e} at step 0 -> {kid1:.2e} at step {curve[-1][0]} (best {result['best_kid']:.2e}; "
          f"unbiased, so it can dip below 0)")
    if sil:
        a, z = sil[0], sil[-1]
        print(f"[demo] silhouettes at 8 shared real views (step 0 -> {z['step']}): semi-transparent pixels "
              f"{a['sil_fake_semi_transparent']:.3f} -> {z['sil_fake_semi_transparent']:.3f} "
              f"(real {z['sil_real_semi_transparent']:.3f}), nearest-real IoU {a['sil_fake_nn_iou']:.3f} -> "
              f"{z['sil_fake_nn_iou']:.3f} (real vs real {z['sil_real_nn_iou']:.3f}), coverage "
              f"{a['sil_coverage']:.2f} -> {z['sil_coverage']:.2f}")
    shapes = [r for r in records if "shape_cov" in r]
    if shapes:
        a, z = shapes[0], shapes[-1]
        print(f"[demo] shapes, meshes against the real ones (step 0 -> {z['step']}): COV {a['shape_cov']:.2f} -> "
              f"{z['shape_cov']:.2f}, 1-NNA {a['shape_nna']:.2f} -> {z['shape_nna']:.2f} (the ideal 0.50)")
    for key in ("identities", "depth", "swap", "orbits", "orbit_strip", "real_poses", "meshes"):
        if key in written:
            print(f"[demo] {key:11s} -> {written[key]}")
    return {"steps": result["step"], "seconds": result["seconds"], "kid_curve": curve,
            "silhouette_curve": [{k: r[k] for k in r if k == "step" or k.startswith("sil_")} for r in sil],
            "median_s_per_it": sorted(its)[len(its) // 2] if its else None, "samples": written}


def _chairs(args: argparse.Namespace) -> dict:
    """Render procedural chairs into a dataset, picture it, and check its multiview consistency."""
    import imageio.v3 as iio
    import numpy as np

    from anerf.data.parsers import parse_blender
    from anerf.data.prepare import demo_chair_options, procedural_sources
    from anerf.data.prepare_collection import prepare_collection
    from anerf.data.depth_views import load_depth_views
    from anerf.eval.dataset_check import check_dataset
    from anerf.viz.image_grid import depth_to_gray, image_grid

    out = args.out / "chairs"
    options = demo_chair_options(views=args.chair_views, resolution=args.res, radius=args.radius, seed=args.seed)
    index = prepare_collection(procedural_sources(args.chairs), out, options, workers=2,
                               show_progress=not args.quiet)
    tiles = []
    for obj in index["objects"][:6]:
        folder = out / obj["path"]
        scene = parse_blender(folder / "transforms_train.json")
        rgb = scene.load_image(0, background=(1.0, 1.0, 1.0)).numpy()[..., :3]
        views = load_depth_views(folder, "train", indices=[0], load_rgb=False)
        mask = views.mask[0].numpy().astype(np.float32)
        tiles += [rgb, depth_to_gray(views.depth[0].numpy()), np.repeat(mask[..., None], 3, -1)]
    if tiles:
        grid = image_grid(np.stack(tiles), cols=6)
        iio.imwrite(args.out / "chairs.png", (np.clip(grid, 0, 1) * 255 + 0.5).astype(np.uint8))
    report = check_dataset(out, pairs=8, seed=args.seed)
    report.pop("per_object", None)
    print(f"[demo] chairs: {len(index['objects'])} x {args.chair_views} views at {args.res} px in "
          f"{index['seconds']:.1f} s -> {out}; picture -> {args.out / 'chairs.png'}")
    print(f"[demo] multiview check: median {report['median_px']:.2e} px, depth {report['median_depth_rel']:.2e} "
          f"of the scene scale over {report['count']} points -> {'passed' if report['passed'] else 'FAILED'}"
          + (f" ({len(report['untestable_objects'])} object(s) too thin to test)" if report["untestable_objects"] else ""))
    return {"objects": len(index["objects"]), "failed": index["failed"], "seconds": index["seconds"],
            "multiview": report}
