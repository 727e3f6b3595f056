"""Turn meshes (files, folders, or procedural chairs) into nerfstudio / Blender datasets.

Examples::

    anerf prepare --meshes chair.obj --out data/chair --views 100 --res 128 --sampler hemisphere
    anerf prepare --procedural 200 --out data/chairs --views 40 --res 64 --sampler chairs3d --workers 2

Angles on the command line are in degrees. A killed run continues where it stopped when run
again with the same options. Exits 1 when any mesh failed (listed at the end), unless
``--allow-failures``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import float_in, nonnegative_int, positive_int
from anerf.commands.sampler_args import add_sampler_arguments, sampler_options_from_args


def _split(text: str) -> tuple[float, float, float]:
    parts = tuple(float(x) for x in text.split(","))
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three fractions 'train,val,test', got {text!r}")
    return parts  # type: ignore[return-value]


#: the largest image the offscreen renderer draws: OpenGL's usual maximum framebuffer side (OSMesa's
#: MAX_WIDTH); a larger one fails inside GL
MAX_RES = 16384


def _resolution(text: str) -> int:
    value = positive_int(text)
    if value > MAX_RES:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_RES} (the largest framebuffer OpenGL renders "
                                         f"offscreen), got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--meshes", type=Path, help="a mesh file (or .zip) or a folder searched recursively")
    src.add_argument("--procedural", type=positive_int, metavar="N", help="N procedural chairs (seeds first..first+N-1)")
    parser.add_argument("--first-seed", type=nonnegative_int, default=0, help="first procedural chair seed")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--views", type=positive_int, default=100, help="views per object")
    parser.add_argument("--res", type=_resolution, default=64, help=f"image size (square, at most {MAX_RES})")
    add_sampler_arguments(parser)
    parser.add_argument("--fov", type=float_in(0, 180), default=None, help="horizontal field of view (deg); default fits "
                        "the unit sphere at the nearest camera")
    parser.add_argument("--seed", type=int, default=0, help="camera and split seed")
    parser.add_argument("--split", type=_split, default=(0.8, 0.1, 0.1), help="train,val,test fractions")
    parser.add_argument("--normalise", choices=["sphere", "cube"], default="sphere",
                        help="scale each mesh into the unit sphere or the cube [-1, 1]^3")
    parser.add_argument("--up-axis", choices=["z", "y"], default="z", help="'y' rotates y-up meshes to z-up")
    parser.add_argument("--background", choices=["transparent", "white", "black"], default="transparent",
                        help="transparent: RGBA PNGs (straight alpha); white / black: RGB")
    parser.add_argument("--depth-format", choices=["npy", "png16"], default="npy",
                        help="z-depth in millimetres of world units: float32 .npy or 16-bit PNG")
    parser.add_argument("--depth-mode", choices=["raster_centred", "raycast", "raster"], default="raster_centred",
                        help="raster_centred / raycast: depth exact at pixel centres; raster: one MSAA sample")
    parser.add_argument("--lighting", choices=["fixed", "camera", "flat"], default="fixed",
                        help="fixed: world-fixed lights (multi-view consistent); camera: a headlight following "
                             "each camera; flat: unlit albedo")
    parser.add_argument("--random-lighting", action="store_true", help="a random light setup per object")
    parser.add_argument("--workers", type=positive_int, default=1, help="processes rendering objects in parallel")
    parser.add_argument("--allow-failures", action="store_true", help="exit 0 even when some meshes failed")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from anerf.data.prepare import PrepareOptions, find_mesh_sources, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    options = PrepareOptions(
        views=args.views, resolution=args.res, sampler=args.sampler, sampler_options=sampler_options_from_args(args),
        fov_deg=args.fov, seed=args.seed, split=args.split, normalise=args.normalise, up_axis=args.up_axis,
        background=args.background, depth_format=args.depth_format, depth_mode=args.depth_mode,
        lighting=args.lighting, random_lighting=args.random_lighting,
    )
    from anerf.io import check_writable_folder

    try:
        check_writable_folder(args.out)
        options.validate()
        if args.procedural is not None:
            sources, single = procedural_sources(args.procedural, args.first_seed), False
        else:
            sources = find_mesh_sources(args.meshes)
            single = args.meshes.is_file()
        from anerf.data.meshes.importing import read_import_credits

        credits_file, credits = read_import_credits(args.meshes) if args.meshes is not None else (None, {})
        index = prepare_collection(sources, args.out, options, workers=args.workers, single_object_layout=single,
                                   show_progress=not args.quiet, credits=credits, credits_file=credits_file)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ok = len(index["objects"])
    print(f"prepared {ok} object(s) in {index['seconds']:.1f} s ({index['views_rendered']} views rendered) -> {args.out}")
    for f in index["failed"]:
        print(f"FAILED {f['id']}: {f.get('error')}", file=sys.stderr)
    if index["failed"] and not args.allow_failures:
        return 1
    return 0
