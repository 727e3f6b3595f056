"""Check the multiview consistency of a prepared dataset's depth maps and cameras.

Random pairs of overlapping views (optical axes within 90 degrees) are reprojected into each
other with their depth (see :mod:`anerf.eval.multiview`); the command prints one JSON line
with the pooled statistics and exits 0 when the median reprojection error and the median
relative depth error are within the thresholds, 1 when they are not (or no point of any pair
was visible in the other view, or fewer than ``--min-visible-fraction``), 2 when the dataset
cannot be read.
"""

from __future__ import annotations

import argparse
import json
import sys

from anerf.commands.arg_types import float_in, nonnegative_float, positive_float, positive_int
from anerf.io import dumps_strict

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options on ``parser``."""
    parser.add_argument("dataset", metavar="DATASET",
                        help="dataset folder (transforms_{split}.json) or collection folder (index.json)")
    parser.add_argument("--pairs", type=positive_int, default=20, help="random view pairs per object")
    parser.add_argument("--split", default="train", help="which transforms_{split}.json to read")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pair selection")
    parser.add_argument("--max-median-px", type=nonnegative_float, default=0.05,
                        help="largest allowed median reprojection error (pixels)")
    parser.add_argument("--max-depth-rel", type=nonnegative_float, default=1e-3,
                        help="largest allowed median depth error, relative to the scene scale")
    parser.add_argument("--min-visible-fraction", type=float_in(0, 1, low_open=False, high_open=False), default=0.0,
                        help="also fail when fewer of the testable points than this are visible (0 = off)")
    parser.add_argument("--scene-scale", type=positive_float, default=None,
                        help="scene length scale (default: the json's 'scene_scale' or 'aabb' bounding "
                             "radius, else 1.0 for normalised objects)")
    parser.add_argument("--occlusion-tol", type=nonnegative_float, default=0.01,
                        help="visibility tolerance, relative to the scene scale")
    parser.add_argument("--max-objects", type=positive_int, default=None,
                        help="check at most this many objects of a collection")
    parser.add_argument("--no-colors", action="store_true", help="do not load images for the colour report")


def run(args: argparse.Namespace) -> int:
    """Run the check; print exactly one JSON line to stdout; return the exit status."""
    from anerf.data.parsers.errors import DatasetError
    from anerf.eval.dataset_check import check_dataset
    from anerf.eval.multiview import Thresholds

    thresholds = Thresholds(max_median_px=args.max_median_px, max_depth_rel=args.max_depth_rel,
                            min_visible_fraction=args.min_visible_fraction)
    try:
        result = check_dataset(
            args.dataset, pairs=args.pairs, seed=args.seed, split=args.split, thresholds=thresholds,
            scene_scale=args.scene_scale, occlusion_tol=args.occlusion_tol, max_objects=args.max_objects,
            colors=not args.no_colors,
        )
    except (DatasetError, OSError, ValueError) as exc:
        print(json.dumps({"error": str(exc), "passed": False}), flush=True)
        return 2
    print(dumps_strict(result), flush=True)
    return 0 if result["passed"] else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="check_multiview", description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
