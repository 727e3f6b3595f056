"""Interactive viewer in the browser: a fitted scene, a generator, or a dataset's cameras.

Examples::

    anerf view runs/chair                  # anerf fit run: drag the camera, the field renders
    anerf view runs/chairs                 # anerf train run: buttons for new shape / appearance codes
    anerf view data/chair                  # a dataset: camera frustums with their images
    anerf view data/chairs --object 3      # one object of a prepared collection
    anerf view runs/chair --host 0.0.0.0 --port 8080    # reachable from other machines

Open the printed address (http://localhost:8080 by default) in a browser. What PATH is decides
what is shown: a run folder of ``anerf fit`` (config.json kind 'fit'), of ``anerf train`` (kind
'gan'), or a posed dataset (transforms.json / transforms_*.json, poses_bounds.npy, a prepared
collection's index.json, a 3D Chairs tree). Rendered views show a low-resolution preview while the
camera moves (sized so a frame takes about --frame-time seconds) and a still frame of
--resolution rows once it stops. Ctrl-C stops the server. Needs the viser package
(``pip install 'anerf[viewer]'``; scripts/setup.sh installs it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import nonnegative_int, port_number, positive_float, positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path,
                        help="a run folder of anerf fit or anerf train, or a dataset (Blender / nerfstudio folder "
                             "or transforms json, LLFF folder, prepared collection, 3D Chairs tree)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on; 0.0.0.0 for every interface (to open it from another machine)")
    parser.add_argument("--port", type=port_number, default=8080,
                        help="port of the page and its websocket; 0 picks a free one (a busy port: the next free "
                             "one, printed)")
    parser.add_argument("--checkpoint", choices=["latest", "best"], default=None,
                        help="run folders: which checkpoint (default: best for anerf fit runs, latest for anerf "
                             "train runs)")
    parser.add_argument("--raw", action="store_true",
                        help="anerf train runs: the raw generator instead of its EMA")
    parser.add_argument("--object", dest="obj", default=None, metavar="NAME",
                        help="datasets: the object of a prepared collection or the model of a 3D Chairs tree, by "
                             "name or index from 0 (default: the first)")
    parser.add_argument("--resolution", type=positive_int, default=None, metavar="ROWS",
                        help="rows of the still frame rendered once the camera stops (default: the fitted "
                             "images' height; generators 4x theirs, 128 to 256)")
    parser.add_argument("--frame-time", type=positive_float, default=0.15, metavar="SECONDS",
                        help="seconds a preview frame may take while the camera moves: its size follows the "
                             "measured speed")
    parser.add_argument("--max-images", type=nonnegative_int, default=300,
                        help="datasets: frustums that show their image (the others are drawn empty)")
    parser.add_argument("--show-cameras", action="store_true",
                        help="anerf fit runs: also draw the training cameras")
    parser.add_argument("--seconds", type=positive_float, default=None,
                        help="stop after this many seconds (default: serve until Ctrl-C)")


def run(args: argparse.Namespace) -> int:
    import contextlib
    import importlib.util
    import json
    import signal
    import time

    if importlib.util.find_spec("viser") is None:
        print("error: anerf view needs the viser package: pip install 'anerf[viewer]' (scripts/setup.sh installs "
              "it with the default ANERF_EXTRAS)", file=sys.stderr)
        return 2
    from anerf.data.parsers import DatasetError
    from anerf.io import dumps_strict
    from anerf.viewer.sources import ViewerError, open_source

    try:
        source = open_source(args.path, checkpoint=args.checkpoint, raw=args.raw, obj=args.obj)
    except (ViewerError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from anerf.viewer.app import Viewer, ViewerSettings

    settings = ViewerSettings(height=args.resolution, frame_time=args.frame_time, max_images=args.max_images,
                              show_cameras=args.show_cameras)
    try:
        with contextlib.redirect_stdout(sys.stderr):  # viser's banner: stdout carries JSON only
            viewer = Viewer(source, host=args.host, port=args.port, settings=settings)
    except OSError as exc:
        print(f"error: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    what = {"fit": "fitted scene", "gan": "generator", "dataset": "dataset"}[source.kind]
    print(json.dumps({"serving": viewer.url, "kind": source.kind, "path": str(args.path)}), flush=True)
    print(f"anerf view: {what} {source.title}\n  open {viewer.url} in a browser (Ctrl-C stops)",
          file=sys.stderr, flush=True)

    def stop(signum, _frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        with contextlib.redirect_stdout(sys.stderr):
            viewer.stop()
    frames = list(viewer.frames)
    summary: dict = {"frames": len(frames)}
    for kind in ("preview", "refine", "still"):
        of = [f for f in frames if f.kind == kind]
        if of:
            summary[kind] = {"frames": len(of), "median_ms": round(1000 * sorted(f.seconds for f in of)[len(of) // 2], 1),
                             "last_size": [of[-1].width, of[-1].height]}
    print(dumps_strict(summary), flush=True)
    return 0
