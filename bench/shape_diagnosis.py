"""Where a generator's shape metrics lose: the measurement or the shapes?

    .venv/bin/python bench/shape_diagnosis.py RUN [RUN ...]     # -> bench/results/shape_diagnosis/

`anerf eval`'s shape metrics (COV / MMD / 1-NNA by Chamfer distance, :mod:`anerf.eval.shape_metrics`)
compare marching-cubes surfaces of a generator with the CAD meshes of its collection. Before
reading a poor 1-NNA as poor shapes, this checks the three ways the pipeline itself could make
the two sets differ, then splits what is left:

1. **Normalisation**: each shape is scaled to its own bounding-box diagonal, so a floater far from
   the object shrinks the rest. Recomputed in the generator's shared frame (no per-shape scaling).
2. **CAD interiors**: a CAD mesh has faces inside its solid (parts that pierce each other, hidden
   backs), an extracted surface has none. The real meshes are re-made the way a field's surface is
   (surface voxels at 128^3 filled from outside, marching cubes) and compared with themselves and
   across halves.
3. **Extraction level**: the generated surfaces at 0.25x .. 2x the default level (the density at
   which one step of the generator's renderer reaches opacity 0.5).
4. **What differs**: MMD split into its two directed terms (`shape_metrics.mmd_parts`: each real
   shape and its nearest generated one; generated -> real is material where the real chair has none,
   real -> generated real parts the generated shape lacks), beside two real halves; the shapes'
   extents and their connected pieces.

The real shapes are the collection's first 64 (by the evaluation's seed), the generated ones the
evaluation's 64 identities, 2,048 points each: the numbers of `anerf eval --json`'s `"shape"`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "results" / "shape_diagnosis"
KEYS = ("cov", "mmd", "nna")
LEVELS = (0.25, 0.5, 1.0, 2.0)


def solidified(mesh, resolution: int = 128, points: int = 300_000, lo: float = -1.0, hi: float = 1.0):
    """``mesh`` re-made as a field's surface would be: the voxels its surface passes through (at
    ``resolution``^3 over ``[lo, hi]^3``), closed by one voxel of dilation, filled from outside, the
    filled solid's marching-cubes surface (its inner faces gone)."""
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    from anerf.eval.shape_metrics import sample_surface_points

    p = sample_surface_points(mesh, points, torch.Generator().manual_seed(0)).numpy()
    cell = (hi - lo) / resolution
    idx = np.clip(((p - lo) / cell).astype(int), 0, resolution - 1) + 1  # one empty layer around
    wall = np.zeros((resolution + 2,) * 3, bool)
    wall[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    solid = ndimage.binary_erosion(ndimage.binary_fill_holes(ndimage.binary_dilation(wall))) | wall
    v, f, _, _ = marching_cubes(solid.astype(np.float32), 0.5)
    return trimesh.Trimesh((v - 0.5) * cell + lo, f, process=False)


def clouds(meshes, seed: int, frame: str = "own") -> torch.Tensor:
    """``(S, 2048, 3)`` as the shape metrics sample them (``shape_point_clouds``); ``frame="shared"``: no
    per-shape normalisation, the generator's box ``[-1, 1]^3`` scaled to diagonal 1 for every shape."""
    from anerf.eval.shape_metrics import sample_surface_points, shape_point_clouds

    if frame == "own":
        return shape_point_clouds(meshes, 2048, seed=seed)
    return torch.stack([sample_surface_points(m, 2048, torch.Generator().manual_seed(seed + k)) / (2.0 * 3.0 ** 0.5)
                        for k, m in enumerate(meshes)])


def _metrics(fake: torch.Tensor, real: torch.Tensor, real_matrix: torch.Tensor | None = None) -> dict:
    """COV / MMD / 1-NNA (and the real halves', the MMD parts) as ``anerf eval`` computes them; ``real_matrix``:
    ``real``'s own Chamfer matrix when already known (it depends on the real set alone)."""
    from anerf.eval.shape_metrics import compare_shape_sets

    n = min(len(fake), len(real))
    res = compare_shape_sets(fake[:n], real[:n], seed=0,
                             real_matrix=None if real_matrix is None else real_matrix[:n, :n])
    return ({k: res[k] for k in KEYS} | {f"real_{k}": res[f"real_{k}"] for k in KEYS}
            | {k: res[k] for k in ("mmd_extra", "mmd_missing")})


def generated(G, n: int, level_scale: float = 1.0) -> list:
    """The evaluation's ``n`` identities meshed at 64 cells (``generator_shapes.generated_meshes``)."""
    from anerf.eval.generator_shapes import generated_meshes

    with torch.no_grad():
        return generated_meshes(G, n, seed=0, resolution=64, level_scale=level_scale).meshes


def diagnose(run: Path, n: int = 64) -> dict:
    from anerf.data.collections import load_collection
    from anerf.data.object_meshes import collection_meshes
    from anerf.train.gan_run import load_run

    t0 = time.perf_counter()
    r, meta = load_run(run)
    G = r.G_ema.eval()
    source = json.loads((run / "config.json").read_text())["data"]
    real = collection_meshes(load_collection(source, r.config.resolution).source, max_objects=n, seed=0)
    fake_meshes = generated(G, n)
    rec: dict = {"run": str(run), "step": meta.get("step"), "data": str(source), "n_real": len(real),
                 "n_generated": len(fake_meshes)}
    fake, rr = clouds(fake_meshes, 1_000_003), clouds(real.meshes, 0)
    from anerf.eval.shape_metrics import chamfer_matrix

    d_rr = chamfer_matrix(rr)  # once: every comparison against the raw real set reuses it
    rec["as_evaluated"] = _metrics(fake, rr, d_rr)
    rec["shared_frame"] = _metrics(clouds(fake_meshes, 1_000_003, "shared"), clouds(real.meshes, 0, "shared"))
    solid = clouds([solidified(m) for m in real.meshes], 0)
    half = len(rr) // 2
    rec["cad_interiors"] = {
        "raw_vs_solid_same_objects": _metrics(solid, rr, d_rr)["mmd"],
        "raw_half_vs_solid_half": _metrics(solid[:half], rr[half:2 * half]),
        "generated_vs_solid": _metrics(fake, solid)}
    rec["levels"] = {}
    for scale in LEVELS:
        meshes = fake_meshes if scale == 1.0 else generated(G, n, scale)
        rec["levels"][str(scale)] = {"n": len(meshes), **_metrics(clouds(meshes, 1_000_003), rr, d_rr)}
    halves = _metrics(rr[:half], rr[half:2 * half])
    rec["directed"] = {"mmd_extra": rec["as_evaluated"]["mmd_extra"], "mmd_missing": rec["as_evaluated"]["mmd_missing"],
                       "real_halves_mmd_extra": halves["mmd_extra"], "real_halves_mmd_missing": halves["mmd_missing"]}
    ext = lambda ms: np.median(np.array([np.ptp(np.asarray(m.vertices), 0) for m in ms]), 0).tolist()  # noqa: E731
    rec["extent_median"] = {"generated": ext(fake_meshes), "real": ext(real.meshes)}
    pieces = [len(m.split(only_watertight=False)) for m in fake_meshes]
    rec["pieces_median"] = {"generated": float(np.median(pieces)),
                            "real": float(np.median([len(m.split(only_watertight=False)) for m in real.meshes]))}
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _row(name: str, m: dict) -> str:
    return f"| {name} | {m['cov']:.2f} | {m['mmd'] * 1e3:.2f} | {m['nna']:.2f} |"


def write_markdown(rec: dict, path: Path) -> None:
    ci, d = rec["cad_interiors"], rec["directed"]
    lines = [f"# Shape diagnosis of `{rec['run']}` (step {rec['step']})", "",
             f"`bench/shape_diagnosis.py`; data `{rec['data']}`; {rec['n_generated']} generated against {rec['n_real']} "
             f"real shapes, 2,048 points each; MMD-CD in thousandths of the squared diagonal; {rec['seconds']:.0f} s.", "",
             "| comparison | COV | MMD-CD x1e3 | 1-NNA |", "|---|---|---|---|",
             _row("as `anerf eval` measures (own bounding box)", rec["as_evaluated"]),
             _row("real halves (the reference)", {k: rec["as_evaluated"][f"real_{k}"] for k in KEYS}),
             _row("1. shared frame, no per-shape scaling", rec["shared_frame"]),
             _row("1. ... real halves", {k: rec["shared_frame"][f"real_{k}"] for k in KEYS}),
             _row("2. generated vs the real meshes solidified", ci["generated_vs_solid"]),
             _row("2. raw real half vs solidified other half", ci["raw_half_vs_solid_half"]),
             *[_row(f"3. level x{s} ({v['n']} meshes)", v) for s, v in rec["levels"].items()], "",
             f"2. The same real objects raw against solidified: MMD-CD {ci['raw_vs_solid_same_objects'] * 1e3:.2f} x1e3.", "",
             f"4. MMD split (`mmd_parts`: each real shape and its nearest generated one): the generated shapes' points lie "
             f"{d['mmd_extra'] * 1e3:.2f} x1e3 from the real surfaces (extra material), the real shapes' points "
             f"{d['mmd_missing'] * 1e3:.2f} x1e3 from the generated ones (missing parts); two real halves: "
             f"{d['real_halves_mmd_extra'] * 1e3:.2f} / {d['real_halves_mmd_missing'] * 1e3:.2f}. Median extents (x, y, z; world "
             f"units): generated {np.round(rec['extent_median']['generated'], 2).tolist()}, real {np.round(rec['extent_median']['real'], 2).tolist()}; connected pieces: generated "
             f"{rec['pieces_median']['generated']:g}, real {rec['pieces_median']['real']:g}.", ""]
    path.write_text("\n".join(lines))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="+", help="anerf train run folders")
    p.add_argument("--name", nargs="*", default=None, help="a name per run (default: the folder's)")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    names = args.name or [r.name for r in args.runs]
    for run, name in zip(args.runs, names):
        rec = diagnose(run)
        (args.out / f"{name}.json").write_text(json.dumps(rec, indent=2))
        write_markdown(rec, args.out / f"{name}.md")
        print((args.out / f"{name}.md").read_text(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
