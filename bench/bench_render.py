"""Benchmark: offscreen mesh rendering throughput (views per second).

Run from the repository root: ``.venv/bin/python bench/bench_render.py``. Renders a mesh
(trimesh's ``chair_model.obj`` from the shared data when present, else a subdivided icosphere)
from an orbit of cameras at 64, 128 and 256 px and reports the median over repeats of

* raster colour + depth (pyrender, ``depth_mode="raster"``: one pass),
* raster colour + centred depth (``depth_mode="raster_centred"``: a second, unlit pass),
* raster unlit colour + depth (``lighting="flat"``: shows what the PBR shading costs),
* ray-cast depth, vectorised pinhole caster (``render_depth_raycast``, exact at pixel centres),
* ray-cast depth, trimesh's rtree ray caster (64 px, one view: it is slow).

Writes ``bench/results/render.md`` and prints it. Takes well under a minute.
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from anerf.data.render import MeshRenderer, ensure_gl_platform, render_depth_raycast  # noqa: E402
from anerf.geometry.cameras import Cameras, Intrinsics  # noqa: E402
from anerf.geometry.look_at import look_at  # noqa: E402

SIZES = (64, 128, 256)
N_VIEWS = 8
REPEATS = 5


def load_mesh() -> tuple[trimesh.Trimesh | trimesh.Scene, str]:
    """The benchmark mesh, centred and scaled into [-1, 1]^3, and its description."""
    shared = Path(os.environ.get("ANERF_SHARED_DATA", ROOT.parent / "shared" / "data"))
    path = shared / "meshes" / "trimesh" / "chair_model.obj"
    if path.is_file():
        mesh, name = trimesh.load(path), "trimesh chair_model.obj"
    else:
        mesh, name = trimesh.creation.icosphere(subdivisions=5), "icosphere (5 subdivisions)"
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2.0)
    mesh.apply_scale(2.0 / float((hi - lo).max()))
    return mesh, name


def orbit(size: int, n: int = N_VIEWS) -> Cameras:
    """``n`` cameras on a 30-degree-elevation circle of radius 3 around the origin, 40-degree fov."""
    az = torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
    el = math.radians(30.0)
    eyes = 3.0 * torch.stack([torch.cos(az) * math.cos(el), torch.sin(az) * math.cos(el),
                              torch.full_like(az, math.sin(el))], -1)
    return Cameras(Intrinsics.from_fov(math.radians(40.0), size, size, dtype=torch.float64), look_at(eyes))


def median_rate(fn, n_views: int, repeats: int = REPEATS) -> float:
    """Views per second: ``n_views`` over the median wall time of ``repeats`` calls of ``fn``."""
    fn()  # warm-up: shader compilation, buffer upload, ray-caster set-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n_views / statistics.median(times)


def gl_renderer_name(renderer: MeshRenderer) -> str:
    """The GL_RENDERER string of the renderer's context (e.g. llvmpipe)."""
    try:
        from OpenGL.GL import GL_RENDERER, glGetString

        renderer._renderer._platform.make_current()  # noqa: SLF001 - benchmark introspection
        return glGetString(GL_RENDERER).decode()
    except Exception as exc:  # noqa: BLE001
        return f"unknown ({type(exc).__name__})"


def main() -> None:
    t_start = time.perf_counter()
    gl_platform = ensure_gl_platform()
    mesh, mesh_name = load_mesh()
    flat = mesh if isinstance(mesh, trimesh.Trimesh) else trimesh.util.concatenate(mesh.dump())
    rows = []
    gl_name = "?"
    for size in SIZES:
        cams = orbit(size)
        row = {"size": size}
        for key, mode, lighting in (("raster", "raster", "fixed"), ("raster_centred", "raster_centred", "fixed"),
                                    ("flat", "raster", "flat")):
            with MeshRenderer(size, size, depth_mode=mode, lighting=lighting) as r:
                gl_name = gl_renderer_name(r)
                r.set_mesh(mesh)
                row[key] = median_rate(lambda: r.render(cams), N_VIEWS)
        row["pinhole"] = median_rate(lambda: render_depth_raycast(mesh, cams), N_VIEWS)
        rows.append(row)
    one = orbit(64, 1)
    trimesh_rate = median_rate(lambda: render_depth_raycast(mesh, one, backend="trimesh"), 1, repeats=1)

    lines = [
        "# Mesh rendering throughput",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- platform: PYOPENGL_PLATFORM={gl_platform}, GL renderer: {gl_name}",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPU cores, torch {torch.__version__}, "
        f"trimesh {trimesh.__version__}, numpy {np.__version__}",
        f"- mesh: {mesh_name}, {len(flat.vertices)} vertices, {len(flat.faces)} faces, scaled into [-1, 1]^3",
        f"- views: an orbit of {N_VIEWS} cameras (radius 3, elevation 30 deg, fov 40 deg); "
        f"median of {REPEATS} repeats after a warm-up; views per second (higher is better)",
        "",
        "| size (px) | raster colour + depth | raster colour + centred depth | raster, unlit (flat) colour + depth "
        "| ray-cast depth (pinhole, exact) |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(f"| {row['size']} | {row['raster']:.0f} | {row['raster_centred']:.0f} | {row['flat']:.0f} "
                     f"| {row['pinhole']:.1f} |")
    lines += [
        "",
        f"trimesh's rtree ray caster (`backend=\"trimesh\"`), one 64 x 64 view, one run: "
        f"{trimesh_rate:.3f} views/s ({1.0 / trimesh_rate:.1f} s per view).",
        "",
        "Raster depth is pyrender's, read from one 4x-MSAA sample offset by (-0.125, +0.375) px on "
        "EGL/Mesa; the centred mode re-renders depth with the principal point shifted by that "
        "offset, so it is exact at pixel centres. Colour always comes from the MSAA-averaged pass. "
        "Lit columns use 3 world-fixed directional lights (pyrender's PBR shader); on llvmpipe the "
        "per-vertex and per-fragment shading dominates (a 320-face icosphere renders in ~4 ms at 64 px).",
        f"Benchmark wall time: {time.perf_counter() - t_start:.0f} s.",
    ]
    text = "\n".join(lines) + "\n"
    out = ROOT / "bench" / "results" / "render.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
