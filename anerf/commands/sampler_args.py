"""Command-line flags for choosing a pose sampler, shared by ``prepare`` and ``view-poses``.

Angles are given in degrees on the command line and passed to the samplers in radians.
"""

from __future__ import annotations

import argparse
import json
import math

from anerf.commands.arg_types import positive_float


def parse_pair(text: str) -> list[float]:
    parts = [float(x) for x in text.replace(",", " ").split()]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two numbers 'a,b', got {text!r}")
    return parts


def add_sampler_arguments(parser: argparse.ArgumentParser, default: str | None = "sphere") -> None:
    parser.add_argument("--sampler", default=default,
                        help="pose sampler: sphere, hemisphere, ranges, gaussian, grafprior, chairs3d")
    parser.add_argument("--radius", type=positive_float, nargs="+", default=[2.5],
                        help="camera distance, or two values for a range")
    parser.add_argument("--azimuth-range", type=parse_pair, help="ranges/gaussian: azimuth 'a0,a1' (deg)")
    parser.add_argument("--elevation-range", type=parse_pair, help="ranges/gaussian: elevation 'e0,e1' (deg)")
    parser.add_argument("--u-range", type=parse_pair, help="grafprior: u range 'u0,u1'")
    parser.add_argument("--v-range", type=parse_pair, help="grafprior: v range 'v0,v1'")
    parser.add_argument("--sampler-option", action="append", default=[], metavar="KEY=JSON",
                        help="any other sampler option, e.g. mean_elevation=0.3 (radians, as the library takes)")


def sampler_options_from_args(args: argparse.Namespace) -> dict:
    """Sampler options (radians) from the flags of :func:`add_sampler_arguments` (degrees)."""
    opts: dict = {"radius": args.radius[0] if len(args.radius) == 1 else list(args.radius[:2])}
    if args.azimuth_range:
        opts["azimuth_range"] = [math.radians(a) for a in args.azimuth_range]
    if args.elevation_range:
        opts["elevation_range"] = [math.radians(e) for e in args.elevation_range]
    if args.u_range:
        opts["u_range"] = list(args.u_range)
    if args.v_range:
        opts["v_range"] = list(args.v_range)
    for item in args.sampler_option:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--sampler-option needs KEY=JSON, got {item!r}")
        opts[key.replace("-", "_")] = json.loads(value)
    return opts
