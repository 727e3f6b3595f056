"""Import real mesh libraries into the chair frame (z up, metres, on the floor, centred, front -y).

Examples::

    anerf import-meshes ../shared/data/meshes/sweethome3d/BlendSwap-CC-0.sh3f --out data/real_chairs
    anerf import-meshes usr/share/sweethome3d/furniture/ --out data/real_chairs          # every .sh3f in it
    anerf import-meshes ShapeNetCore/03001627 --out data/shapenet_chairs                # <id>/models/model_normalized.obj
    anerf import-meshes scans/ --up y --unit mm --out data/scans

Sources: Sweet Home 3D libraries (.sh3f, or sweethome3d.jar's default catalogue), ShapeNet-style
trees, folders of OBJ / OFF / PLY / STL / GLB files, and zips of these. From a catalogue the
seats are taken by default (chairs, armchairs, stools; not sofas or benches): --match / --exclude
choose others. Orientation: --up, else the source's convention (Sweet Home 3D, ShapeNet and glTF
y up; the rest z up). Size: metres; Sweet Home 3D entries at their catalogue width x depth x
height, other files x --unit. Writes one GLB per object, index.json and CREDITS.md. Bad entries
are named and skipped; exits 1 when any failed (unless --allow-failures), 2 on bad arguments or a
non-empty --out that is no earlier import.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from anerf.data.meshes.importing import NOT_SEAT_PATTERN, SEAT_PATTERN, UNITS, UP_AXES

    parser.add_argument("sources", nargs="+", type=Path, metavar="SOURCE",
                        help="a .sh3f library, a ShapeNet-style tree, a mesh file or folder, or a zip of these")
    parser.add_argument("--out", type=Path, required=True, help="output folder (new, empty, or an earlier import)")
    parser.add_argument("--match", default=None, metavar="REGEX",
                        help=f"take catalogue entries whose 'name | tags | category' matches (any case); for other "
                             f"files, their relative path. Default: catalogue seats {SEAT_PATTERN!r}, all files")
    parser.add_argument("--exclude", default=None, metavar="REGEX",
                        help=f"drop matched entries that match this; default {NOT_SEAT_PATTERN!r} with the "
                             "default --match, none with a given one")
    parser.add_argument("--up", choices=list(UP_AXES), default=None,
                        help="the file axis pointing up, for every source (default: each source's convention)")
    parser.add_argument("--unit", default="m", metavar="UNIT",
                        help=f"file unit of meshes without a catalogue: {', '.join(UNITS)} or metres per unit")
    parser.add_argument("--allow-failures", action="store_true", help="exit 0 even when some objects failed")
    parser.add_argument("--quiet", action="store_true", help="only the summary")


def run(args: argparse.Namespace) -> int:
    from anerf.data.meshes.importing import ImportSettings, import_meshes
    from anerf.io import check_writable_folder

    settings = ImportSettings(match=args.match, exclude=args.exclude, up=args.up, unit=args.unit)

    def log(line: str) -> None:
        if line.startswith("FAILED"):
            print(line, file=sys.stderr)
        elif not args.quiet:
            print(line)

    try:
        settings.validate()
        check_writable_folder(args.out)
        index = import_meshes(args.sources, args.out, settings, log=log)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    c = index["counts"]
    textured = sum(o["textured"] for o in index["objects"])
    warned = sum(bool(o["warnings"]) for o in index["objects"])
    print(f"imported {c['imported']} object(s) ({textured} textured, {warned} with warnings), skipped {c['skipped']} "
          f"not selected, {c['failed']} failed -> {args.out}")
    if c["failed"] and not args.allow_failures:
        return 1
    return 0
