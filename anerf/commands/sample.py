"""Sample a trained generator: identity grid, orbit GIFs, depth, shape / appearance swaps.

Examples::

    anerf sample runs/chairs --n 16 --out samples/chairs
    anerf sample runs/chairs --n 8 --out samples/chairs --no-orbit --seed 3
    anerf sample runs/chairs --n 16 --out samples/chairs_64 --resolution 64   # a 32 px run rendered at 64 px

Writes ``identities.png``, ``depth.png``, ``swap.png`` (rows share the shape code, columns the
appearance code), ``orbit_XX.gif`` per identity and ``orbits.gif`` (all identities), and for a
prepared dataset ``real_poses.png`` (real views next to samples at those poses), and for generators
with a density ``meshes.png`` (each identity's extracted surface, shaded, from two views).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder written by anerf train")
    parser.add_argument("--n", type=positive_int, default=16, help="identities")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the latent codes")
    parser.add_argument("--orbit", dest="orbit", action="store_true", default=True, help="write orbit GIFs")
    parser.add_argument("--no-orbit", dest="orbit", action="store_false", help="no orbit GIFs (faster)")
    parser.add_argument("--frames", type=positive_int, default=36, help="frames per orbit")
    parser.add_argument("--checkpoint", choices=["latest", "best"], default="latest",
                        help="which checkpoint of RUN/checkpoints: latest or best (lowest KID so far)")
    parser.add_argument("--raw", action="store_true", help="sample the raw generator instead of its EMA")
    parser.add_argument("--resolution", type=positive_int, default=None,
                        help="render at this many pixels instead of the trained resolution (radiance generators)")


def run(args: argparse.Namespace) -> int:
    from anerf.data.parsers import DatasetError
    from anerf.io import check_writable_folder, dumps_strict
    from anerf.train.gan_run import load_run
    from anerf.train.samples import write_samples

    try:
        check_writable_folder(args.out)
        r, meta = load_run(args.run, args.checkpoint)
        size = r.set_output_resolution(args.resolution)
        collection = None
        if meta.get("collection", {}).get("kind") == "prepared":
            from anerf.data.collections import load_collection

            try:
                collection = load_collection(meta["data"], size, max_images=r.config.max_images)
            except (DatasetError, FileNotFoundError) as exc:  # data moved: skip the real-pose renders
                print(f"warning: no real-pose renders ({exc})", file=sys.stderr)
        G = r.G if args.raw else r.G_ema
        written = write_samples(G, args.out, n=args.n, seed=args.seed, orbit=args.orbit, frames=args.frames,
                                chunk=r.config.render_chunk, collection=collection)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written["step"] = meta["step"]
    print(dumps_strict({k: v for k, v in written.items() if k != "orbit_per_identity"}))
    return 0
