"""Frame times of ``anerf view``: a scripted user drags the camera, then lets go.

For each PATH (an ``anerf fit`` run, an ``anerf train`` run or a dataset) the viewer is started
in-process on a free port and a headless client speaking the browser page's websocket protocol
(:mod:`anerf.viewer.client`) sends camera messages at ``--rate`` Hz for ``--moving`` seconds (an
orbit about the start camera's look-at point, canvas ``--canvas``), then waits for the still frame.
Written: ``OUT/viewer.json`` and ``OUT/viewer.md`` (preview frames while moving: count, median time,
sizes; then every refinement up to the still frame), and with ``--screenshots`` (needs Debian's
``chromium``) ``OUT/<name>.png``: the page in headless Chromium once its still frame arrived
(Chrome DevTools Protocol).

    .venv/bin/python bench/bench_viewer.py runs/chair runs/chairs ../shared/data/nerf_synthetic_lego_200 --screenshots
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from anerf.geometry import look_at  # noqa: E402
from anerf.viewer.app import Viewer, ViewerSettings  # noqa: E402
from anerf.viewer.client import BrowserLikeClient  # noqa: E402
from anerf.viewer.sources import open_source  # noqa: E402


def _orbit_pose(setup, angle: float) -> np.ndarray:
    up = setup.up / np.linalg.norm(setup.up)
    offset = setup.position - setup.look_at
    c, s = np.cos(angle), np.sin(angle)
    turned = offset * c + np.cross(up, offset) * s + up * np.dot(up, offset) * (1 - c)  # Rodrigues about up
    return look_at(torch.tensor(setup.look_at + turned), torch.tensor(setup.look_at), up=torch.tensor(up)).numpy()


def drag(path: Path, moving: float, rate: float, canvas: tuple[int, int], settings: ViewerSettings,
         still_wait: float) -> dict:
    t0 = time.perf_counter()
    source = open_source(path)
    load_s = time.perf_counter() - t0
    viewer = Viewer(source, port=0, settings=settings)
    try:
        setup = source.setup
        with BrowserLikeClient(viewer.port) as client:
            client.wait_for(lambda m: m["type"] == "ReplayDoneMessage")
            sent, start = 0, time.monotonic()
            while time.monotonic() - start < moving:
                client.send_camera(_orbit_pose(setup, 0.05 * sent), setup.fov_y, *canvas, look_at=setup.look_at,
                                   up=setup.up)
                sent += 1
                client.collect(1.0 / rate)
            while_moving = len(viewer.frames)
            deadline = time.monotonic() + still_wait
            while time.monotonic() < deadline and source.kind != "dataset":
                client.collect(0.5)
                if viewer.frames[while_moving:] and viewer.frames[-1].kind == "still":
                    break
            frustums = sum(m["type"] == "CameraFrustumMessage" for m in client.received)
    finally:
        viewer.stop()
    frames = viewer.frames
    previews = [f for f in frames[:while_moving] if f.kind == "preview"]
    return {
        "path": str(path), "kind": source.kind, "title": source.title, "load_s": round(load_s, 2),
        "camera_messages": sent, "moving_s": moving, "frustums": frustums,
        "preview_frames": len(previews),
        "preview_median_ms": round(1000 * float(np.median([f.seconds for f in previews])), 1) if previews else None,
        "preview_median_size": ([int(np.median([f.width for f in previews])), int(np.median([f.height for f in previews]))]
                                if previews else None),
        "after_stop": [{"kind": f.kind, "size": [f.width, f.height], "ms": round(1000 * f.seconds, 1)}
                       for f in frames[while_moving:]],
    }


def screenshot(path: Path, out: Path, settings: ViewerSettings, window=(1000, 620), wait: float = 120.0) -> None:
    """The page in headless Chromium once the still frame arrived (or after 8 s for a dataset)."""
    from websockets.sync.client import connect

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("no chromium: screenshots skipped", file=sys.stderr)
        return
    source = open_source(path)
    viewer = Viewer(source, port=0, settings=settings)
    profile = tempfile.mkdtemp(prefix="anerf-view-chromium-")
    proc = subprocess.Popen([chromium, "--headless", "--no-sandbox", "--disable-dev-shm-usage",
                             "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                             f"--window-size={window[0]},{window[1]}", "--hide-scrollbars",
                             "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = Path(profile) / "DevToolsActivePort"
        for _ in range(150):
            if port_file.is_file() and port_file.read_text().strip():
                break
            time.sleep(0.2)
        port = int(port_file.read_text().split()[0])
        tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10))
        ws = connect(next(t for t in tabs if t["type"] == "page")["webSocketDebuggerUrl"], max_size=None)
        ids = iter(range(1, 1 << 30))

        def call(method: str, **params):
            i = next(ids)
            ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                m = json.loads(ws.recv(timeout=60))
                if m.get("id") == i:
                    return m.get("result")

        call("Page.navigate", url=viewer.url)
        start = time.time()
        while time.time() - start < wait:
            time.sleep(0.5)
            if source.kind == "dataset" and time.time() - start > 8:
                break
            if viewer.frames and viewer.frames[-1].kind == "still" and time.monotonic() - viewer.frames[-1].at > 2:
                break
        out.write_bytes(base64.b64decode(call("Page.captureScreenshot", format="png")["data"]))
        ws.close()
    finally:
        proc.terminate()
        proc.wait()
        viewer.stop()
        shutil.rmtree(profile, ignore_errors=True)


def _table(rows: list[dict]) -> str:
    lines = ["| path | kind | preview frames in the drag | preview median | preview size (median) | after the drag: frame, size, ms |",
             "|---|---|---:|---:|---|---|"]
    for r in rows:
        after = "; ".join(f"{a['kind']} {a['size'][0]}x{a['size'][1]} {a['ms']:.0f}" for a in r["after_stop"]) or "-"
        size = "x".join(map(str, r["preview_median_size"])) if r["preview_median_size"] else "-"
        ms = f"{r['preview_median_ms']:.0f} ms" if r["preview_median_ms"] is not None else "-"
        what = f"{r['frustums']} frustums" if r["kind"] == "dataset" else r["kind"]
        lines.append(f"| `{r['path']}` | {what} | {r['preview_frames']} | {ms} | {size} | {after} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="anerf fit / train runs or datasets")
    parser.add_argument("--moving", type=float, default=3.0, help="seconds of camera motion")
    parser.add_argument("--rate", type=float, default=10.0, help="camera messages per second while moving")
    parser.add_argument("--canvas", type=int, nargs=2, default=[1280, 720], help="browser canvas width height")
    parser.add_argument("--frame-time", type=float, default=0.15, help="the viewer's --frame-time")
    parser.add_argument("--still-wait", type=float, default=120.0, help="seconds to wait for the still frame")
    parser.add_argument("--screenshots", action="store_true", help="also PNG pictures of the page in chromium")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "viewer")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    settings = lambda: ViewerSettings(frame_time=args.frame_time)  # noqa: E731 - one per viewer
    env = {"threads": torch.get_num_threads(), "cpus": os.cpu_count(), "load_average_1min": round(os.getloadavg()[0], 2),
           "date": time.strftime("%Y-%m-%d %H:%M")}
    rows = [drag(p, args.moving, args.rate, tuple(args.canvas), settings(), args.still_wait) for p in args.paths]
    (args.out / "viewer.json").write_text(json.dumps({"environment": env, "rows": rows}, indent=1) + "\n")
    md = (f"# anerf view frame times\n\n`{' '.join(['bench/bench_viewer.py', *sys.argv[1:]])}`: {env['cpus']} CPUs, "
          f"torch threads {env['threads']}, 1-minute load average {env['load_average_1min']} at the start of "
          f"the table ({env['date']}). A {args.moving:g} s drag at {args.rate:g} camera messages per second on a "
          f"{args.canvas[0]}x{args.canvas[1]} canvas, frame time {args.frame_time:g} s, then the refinements "
          "up to the still frame.\n\n" + _table(rows) + "\n")
    (args.out / "viewer.md").write_text(md)
    print(md)
    if args.screenshots:
        for p in args.paths:
            screenshot(p, args.out / f"{p.name}.png", settings())
    return 0


if __name__ == "__main__":
    sys.exit(main())
