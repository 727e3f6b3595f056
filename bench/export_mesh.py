"""Benchmark: meshes extracted from fits against the meshes the scenes were rendered from, and the
memory of the extraction.

Run from the repository root::

    .venv/bin/python bench/export_mesh.py                # both chairs, 4 min fits, memory at 256^3 / 512^3
    .venv/bin/python bench/export_mesh.py --parts real   # only the imported real chair (the rest kept)
    .venv/bin/python bench/export_mesh.py --quick        # smoke run: a 30 s fit, memory at 128^3

1. **Accuracy.** The fitting benchmarks' procedural chair (seed 3, 64 x 64, 100 train / 20 test views,
   ``bench/fit_tradeoff.py``'s data) fitted with the default preset (``auto`` = ``grid``) for
   ``--minutes`` of training, exported as ``anerf export-mesh`` does (occupied box, 256 cells, the
   opacity-0.5 level) and compared with the chair's own mesh rebuilt from its seed and placed by the
   normalisation its ``manifest.json`` records: Chamfer distance (symmetric, mean of nearest
   distances, 100,000 points on each surface) in units of the source's bounding-box diagonal,
   F-score at 1 % and 2 % of the diagonal; also for the largest component alone. The same for a real
   CAD chair (``--real-chair`` of the shared BlendSwap-CC-0 Sweet Home 3D library, imported as
   ``anerf import-meshes`` does and prepared like the procedural one), its source the imported mesh.
2. **Memory.** Peak resident memory (``ru_maxrss``, each in a fresh process) of the density grid alone
   and of the whole extraction (grid + marching cubes + mesh) of an analytic sphere at 256^3 and 512^3.

Writes ``bench/results/export_mesh/export_mesh.md``, ``export_mesh.json`` and pictures
(``chair.png``, ``real_chair.png``: the extracted mesh next to the source, two views each); the lego
section comes from ``lego.md`` beside them (a hand run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from fit_tradeoff import make_dataset  # the fitting benchmarks' 64 px chair

RESULTS = ROOT / "bench" / "results" / "export_mesh"
SHARED_LIBRARY = ROOT.parent / "shared" / "data" / "meshes" / "sweethome3d" / "BlendSwap-CC-0.sh3f"


def source_mesh(data: Path):
    """The mesh a prepared object was rendered from, in the dataset's world (rebuilt from what its
    ``manifest.json`` records: the procedural chair's parameters or the mesh file, and the normalisation)."""
    from anerf.data.object_meshes import rebuild_object_mesh

    mesh = rebuild_object_mesh(json.loads((data / "manifest.json").read_text()), data)
    if isinstance(mesh, str):
        raise SystemExit(f"error: {data}: the source mesh cannot be rebuilt: {mesh}")
    return mesh


def real_chair_dataset(work: Path, chair_id: str, library: Path) -> Path:
    """One imported real seat (``chair_id`` of ``library``, a Sweet Home 3D catalogue) prepared as the
    procedural benchmark chair is: 64 px, 100 train / 20 test views on the hemisphere."""
    from anerf.data.meshes.importing import ImportSettings, import_meshes
    from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object

    out = work / f"real_{chair_id}64"
    if (out / "manifest.json").is_file():
        return out
    meshes = work / "imported"
    if not (meshes / "index.json").is_file():
        if not library.is_file():
            raise SystemExit(f"error: {library} not found (pass --library, a Sweet Home 3D .sh3f)")
        import_meshes([library], meshes, ImportSettings(), log=lambda _: None)
    glb = next(meshes.rglob(f"{chair_id}.glb"), None)
    if glb is None:
        found = sorted(p.stem for p in meshes.rglob("*.glb"))
        raise SystemExit(f"error: no seat {chair_id!r} in {library.name}; it has {found}")
    prepare_object(MeshSource(chair_id, path=glb), out,
                   PrepareOptions(views=120, resolution=64, sampler="hemisphere", split=(100 / 120, 0.0, 20 / 120)))
    return out


def memory_probe(resolution: int, what: str) -> dict:
    """Peak RSS of one extraction step of an analytic sphere in this (fresh) process."""
    import torch

    from anerf.eval.mesh_extraction import density_grid, extract_mesh

    torch.set_num_threads(os.cpu_count() or 1)

    def sphere(p: torch.Tensor) -> torch.Tensor:
        return 1e3 * (0.8 - p.norm(dim=-1)).clamp_min(-0.05) + 100.0

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()
    if what == "grid":
        grid, _ = density_grid(sphere, [-1.0] * 3, [1.0] * 3, resolution, progress=False)
        faces = None
    else:
        faces = len(extract_mesh(sphere, [-1.0] * 3, [1.0] * 3, resolution, progress=False).faces)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"resolution": resolution, "what": what, "baseline_mb": before, "peak_mb": peak,
            "added_mb": peak - before, "seconds": seconds, "faces": faces}


def fit_chair(data: Path, run: Path, minutes: float) -> dict:
    cmd = [sys.executable, "-m", "anerf.cli", "fit", str(data), "--out", str(run), "--minutes", f"{minutes:g}",
           "--eval-views", "20", "--quiet"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    summary["wall_s"] = time.perf_counter() - t0
    return summary


def export_and_compare(run: Path, data: Path, resolution: int, points: int) -> tuple[dict, object, object]:
    from anerf.eval.field_surfaces import fit_surface_fields
    from anerf.eval.mesh_distance import compare_meshes
    from anerf.eval.mesh_extraction import extract_mesh, largest_component
    from anerf.train.fitted import load_fitted_run

    fitted = load_fitted_run(run, "best", max_test_views=1)
    fields = fit_surface_fields(fitted.model, fitted.data.aabb)
    t0 = time.perf_counter()
    mesh = extract_mesh(fields.density, fields.box_min.numpy(), fields.box_max.numpy(), resolution,
                        level=fields.level, colour_fn=fields.colour, progress=False)
    seconds = time.perf_counter() - t0
    source = source_mesh(data)
    whole = compare_meshes(mesh, source, n=points)
    largest = compare_meshes(largest_component(mesh), source, n=points)
    record = {"resolution": resolution, "level": fields.level, "step": fields.step, "export_seconds": seconds, "vertices": len(mesh.vertices),
              "faces": len(mesh.faces), "watertight": bool(mesh.is_watertight),
              "components": len(mesh.split(only_watertight=False)),
              "box": [fields.box_min.tolist(), fields.box_max.tolist()], "whole": whole, "largest": largest,
              "source_bounds": source.bounds.tolist(), "mesh_bounds": mesh.bounds.tolist()}
    return record, mesh, source


def picture(mesh, source, path: Path) -> None:
    import numpy as np

    from anerf.eval.mesh_pictures import mesh_views
    from anerf.io import atomic_save_image
    from anerf.viz.image_grid import image_grid

    lo, hi = source.bounds[0] - 0.05, source.bounds[1] + 0.05
    grey = source.copy()
    grey.visual.vertex_colors = np.tile([180, 180, 180, 255], (len(grey.vertices), 1)).astype(np.uint8)
    tiles = np.concatenate([mesh_views(mesh, lo, hi, size=256), mesh_views(grey, lo, hi, size=256)])
    atomic_save_image(path, (np.clip(image_grid(tiles, cols=2), 0, 1) * 255 + 0.5).astype(np.uint8))


#: what each accuracy row fits: title, picture
OBJECTS = {"procedural": ("the 64 px procedural chair (seed 3, 100 train / 20 test views)", "chair.png"),
           "real": ("an imported real chair, 64 px (100 train / 20 test views)", "real_chair.png")}


def write_table(record: dict, path: Path) -> None:
    lines = ["# Mesh export: extracted surfaces against their source meshes", "",
             f"`{record['command']}` on {record['machine']} ({record['date']}); the machine is shared. Each object is "
             "fitted with the default preset (`auto` = `grid`), exported as `anerf export-mesh` does (256 cells on the "
             "occupied box's longest side, the opacity-0.5 level of the fit's marching step) and compared with the "
             "mesh it was rendered from (rebuilt from its `manifest.json`): Chamfer distance (symmetric, mean of "
             "nearest distances) in units of the source's bounding-box diagonal, F-score at 1 % and 2 % of it.", ""]
    for key, (title, picture) in OBJECTS.items():
        obj = record["objects"].get(key)
        if obj is None:
            continue
        fit, acc = obj["fit"], obj["accuracy"]
        lines += [f"## Accuracy: {obj.get('what', title)}", "",
                  f"Fitted for a budget of {fit['budget_min']:g} min of training "
                  f"({fit['step']} iterations, {fit['seconds']:.0f} s), test PSNR {fit['test_psnr']:.2f} dB on the 20 test "
                  f"views. Exported at {acc['resolution']} cells, marching step {acc['step']:.4f} (density level "
                  f"{acc['level']:.1f}; {acc['export_seconds']:.1f} s; {acc['faces']} faces, {acc['components']} components, "
                  f"watertight: {acc['watertight']}). Source diagonal {acc['whole']['diagonal']:.3f} world units, "
                  f"{acc['whole']['points']} points on each surface.", "",
                  "| mesh | Chamfer / diagonal | F-score @ 1 % (precision / recall) | F-score @ 2 % (precision / recall) |",
                  "|---|---|---|---|"]
        for name, part in (("whole extraction", "whole"), ("largest component", "largest")):
            c = acc[part]
            f1, f2 = c["fscore"]["0.01"], c["fscore"]["0.02"]
            lines.append(f"| {name} | {c['chamfer']:.4f} | {f1['fscore']:.3f} ({f1['precision']:.3f} / {f1['recall']:.3f}) "
                         f"| {f2['fscore']:.3f} ({f2['precision']:.3f} / {f2['recall']:.3f}) |")
        lines += ["", f"![extracted (top) and source (bottom), two views each]({picture})", ""]
    lines += ["## Peak memory of the extraction (analytic sphere, CPU)", "",
              "Resident set (`ru_maxrss`) of a fresh process; `added` is above the process after imports "
              "(torch, scikit-image, trimesh).", "",
              "| grid | step | peak RSS (MB) | added (MB) | seconds |", "|---|---|---|---|---|"]
    for m in record["memory"]:
        n = m["resolution"] + 1
        what = "density grid" if m["what"] == "grid" else "grid + marching cubes + mesh"
        lines.append(f"| {n}^3 samples ({m['resolution']} cells) | {what} | {m['peak_mb']:.0f} | {m['added_mb']:.0f} "
                     f"| {m['seconds']:.1f} |")
    lego = path.parent / "lego.md"  # run by hand (a 5-minute lego fit does not fit this script's budget)
    lines += ["", lego.read_text().strip() if lego.is_file() else "Lego 200 px: not run.", ""]
    path.write_text("\n".join(lines))


def fit_and_export(data: Path, run: Path, minutes: float, out_png: Path) -> dict:
    if not (run / "checkpoints" / "best.pt").is_file():
        fit = fit_chair(data, run, minutes)
    else:
        fit = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    fit = {"budget_min": minutes, "step": fit["step"], "seconds": fit["seconds"],
           "test_psnr": fit.get("best_test_psnr") or fit.get("test_psnr")}
    print(fit, flush=True)
    accuracy, mesh, source = export_and_compare(run, data, 256, 100_000)
    print({k: accuracy[k] for k in ("whole", "largest")}, flush=True)
    picture(mesh, source, out_png)
    return {"fit": fit, "accuracy": accuracy}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a 30 s fit, memory at 128^3 only")
    parser.add_argument("--minutes", type=float, default=4.0, help="training budget of each fit")
    parser.add_argument("--parts", default="memory,procedural,real",
                        help="what to (re)measure; the others are kept from OUT/export_mesh.json")
    parser.add_argument("--real-chair", default="BlendSwap-CC-0__chair", help="the imported seat of --library to fit")
    parser.add_argument("--library", type=Path, default=SHARED_LIBRARY, help="Sweet Home 3D catalogue (.sh3f)")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "anerf_bench_export",
                        help="folder for the datasets and the runs")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--probe", nargs=2, metavar=("RESOLUTION", "WHAT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.probe:
        print(json.dumps(memory_probe(int(args.probe[0]), args.probe[1])))
        return
    minutes = 0.5 if args.quick else args.minutes
    parts = set(args.parts.split(","))
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    previous = args.out / "export_mesh.json"
    record = json.loads(previous.read_text()) if previous.is_file() and not args.quick else {}
    if "fit" in record:  # the first version's layout: the procedural chair only
        record["objects"] = {"procedural": {"fit": record.pop("fit"), "accuracy": record.pop("accuracy")}}
    record.setdefault("objects", {})
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if "memory" in parts:
        record["memory"] = []
        for res in ((128,) if args.quick else (256, 512)):
            for what in ("grid", "extract"):
                out = subprocess.run([sys.executable, __file__, "--probe", str(res), what], check=True,
                                     capture_output=True, text=True, env=env)
                record["memory"].append(json.loads(out.stdout.strip().splitlines()[-1]))
                print(record["memory"][-1], flush=True)
    if "procedural" in parts:
        data = make_dataset(args.work)
        record["objects"]["procedural"] = {
            "what": OBJECTS["procedural"][0],
            **fit_and_export(data, args.work / f"chair64_fit_{minutes:g}min", minutes, args.out / "chair.png")}
    if "real" in parts:
        data = real_chair_dataset(args.work, args.real_chair, args.library)
        record["objects"]["real"] = {
            "what": f"the real chair `{args.real_chair}` of `{args.library.name}` (imported by `anerf import-meshes`), "
                    "64 px, 100 train / 20 test views on the hemisphere",
            **fit_and_export(data, args.work / f"real_{args.real_chair}_fit_{minutes:g}min", minutes,
                             args.out / "real_chair.png")}
    record.update({"command": "bench/export_mesh.py" + (" --quick" if args.quick else f" --minutes {minutes:g}"),
                   "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                   "date": time.strftime("%Y-%m-%d")})
    (args.out / "export_mesh.json").write_text(json.dumps(record, indent=2))
    write_table(record, args.out / "export_mesh.md")


if __name__ == "__main__":
    main()
