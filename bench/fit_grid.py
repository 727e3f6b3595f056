"""Benchmark: the ``grid`` preset (feature grids + packed occupancy marching) against the MLP presets.

Run from the repository root::

    .venv/bin/python bench/fit_grid.py            # full: 10 min per preset on the 64 px chair + growth runs
    .venv/bin/python bench/fit_grid.py --quick    # smoke run: seconds-long budgets, same tables

Two parts, every configuration trained in its own process (peak memory = that process's max RSS;
training time excludes evaluation, as in ``bench/fit_tradeoff.py``, whose data preparation is reused):

1. **Side by side** on the trade-off benchmark's data (procedural chair, 64 x 64, 100 train / 20
   test views): ``grid``, ``fast`` and ``vanilla`` for ``--minutes`` each; recorded: training time
   to reach ``--target`` dB test PSNR (the first evaluation point at or above it: an upper bound
   at the resolution of the evaluation schedule), test PSNR at 1, 3 and 10 minutes, samples per
   ray evaluated (training, and at test time with early termination), iterations, rays/s, peak RSS.
2. **Growth**: ``grid`` and ``fast`` at 128 x 128 and 256 x 256 (100 views) and with 25 / 400
   training views (64 x 64), ``--scale-minutes`` each (the 64 px / 100 view point comes from part
   1): seconds per epoch (one pass over all training rays = views x H x W rays / rays per
   second), peak memory, samples per ray, PSNR at the end of the budget.

Writes ``bench/results/fit_grid.csv``, ``fit_grid.md``, ``fit_grid.png`` (PSNR vs time; seconds per
epoch and memory vs rays per epoch) and ``fit_grid.json`` (every record; ``--replot`` rewrites the
others from it).
"""

from __future__ import annotations

import argparse
import csv
import datetime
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

from fit_tradeoff import _apply, make_dataset, time_budget  # the trade-off benchmark's data, overrides, budget

DESCRIPTIONS = {
    "grid": "8 dense/hashed grid levels x 2 features + 32-wide decoder, packed occupancy marching, 1 finest cell steps",
    "fast": "3 x 64 MLP, auto PE bands, padded occupancy marching at 0.5 px steps",
    "vanilla": "8 x 256 MLP, L 10/4, 64 + 128 samples, 2 fields (NeRF paper)",
}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run_one(preset: str, data: Path, out: Path, seconds: float, points: list[float], eval_views: int,
            overrides: dict, threads: int | None = None) -> dict:
    """Train ``preset`` for ``seconds`` in this process; returns its record (printed as JSON by --one)."""
    import torch

    from anerf.config import fit_preset
    from anerf.train.fit import fit

    torch.set_num_threads(threads or os.cpu_count() or 1)
    config = fit_preset(preset)
    _apply(config, overrides)
    time_budget(config, seconds, points, eval_views)
    t0 = time.perf_counter()
    summary = fit(data, out, config, progress=False)
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if "test_psnr" in r]
    steps, secs = records[-1]["step"], records[-1]["seconds"]
    rays = steps * config.rays_per_batch
    spr = sum(r["samples_per_ray"] * r["step"] for r in records) / max(1, sum(r["step"] for r in records))
    from anerf.data.scene_data import load_scene_data

    scene, _ = load_scene_data(data, max_test_views=1)
    rays_per_epoch = len(scene.train) * scene.train.height * scene.train.width
    return {
        "preset": preset, "budget_s": seconds, "steps": steps, "train_seconds": secs,
        "rays_per_s": rays / secs, "rays_per_epoch": rays_per_epoch, "s_per_epoch": rays_per_epoch / (rays / secs),
        "samples_per_ray": spr, "test_samples_per_ray": evals[-1]["test_samples_per_ray"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "grid_resolution": summary["derived"].get("grid_resolution"),
        "resolution": scene.train.width, "views": len(scene.train),
        "evals": [{"seconds": e["seconds"], "test_psnr": e["test_psnr"], "test_ssim": e["test_ssim"]} for e in evals],
        "wall_s": time.perf_counter() - t0,
    }


def _subprocess(preset: str, data: Path, out: Path, seconds: float, points: list[float], eval_views: int,
                threads: int, overrides: dict | None = None) -> dict:
    cmd = [sys.executable, __file__, "--one", preset, "--data", str(data), "--out", str(out),
           "--seconds", str(seconds), "--points", ",".join(f"{p:g}" for p in points),
           "--eval-views", str(eval_views), "--overrides", json.dumps(overrides or {}), "--threads", str(threads)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{preset} on {data} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _time_to(evals: list[dict], target: float) -> float | None:
    for e in evals:
        if e["test_psnr"] >= target:
            return e["seconds"]
    return None


def _psnr_at(evals: list[dict], seconds: float) -> float | None:
    """PSNR of the evaluation taken when training time first passed ``seconds`` (within 2 %)."""
    for e in evals:
        if e["seconds"] >= seconds * 0.98:
            return e["test_psnr"]
    return None


def _schedule(total: float, dense_until: float, every: float) -> list[float]:
    """Evaluation points: every ``every`` s up to ``dense_until``, then 1.5x apart; always 60, 180, 600 and the end."""
    pts = {round(every * k, 3) for k in range(1, int(dense_until / every) + 1)}
    t = dense_until
    while t < total:
        t *= 1.5
        pts.add(round(min(t, total), 3))
    pts |= {p for p in (60.0, 180.0, 600.0) if p < total}
    pts.add(float(total))
    return sorted(p for p in pts if p <= total)


def _fmt(v, spec: str = ".2f", none: str = "-") -> str:
    return none if v is None else format(v, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--one")
    parser.add_argument("--data", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--points", default="")
    parser.add_argument("--eval-views", type=int, default=20)
    parser.add_argument("--overrides", default="{}")
    parser.add_argument("--quick", action="store_true", help="smoke run: 20 s side by side, 8 s growth runs")
    parser.add_argument("--minutes", type=float, default=10.0, help="side-by-side budget per preset")
    parser.add_argument("--scale-minutes", type=float, default=3.0, help="budget of each growth run")
    parser.add_argument("--target", type=float, default=27.9, help="PSNR whose time to reach is reported")
    parser.add_argument("--presets", default="grid,fast,vanilla")
    parser.add_argument("--scale-presets", default="grid,fast")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                        help="torch threads per run (default: all cores; 1 on a machine shared with other jobs, "
                             "where idle-waiting OpenMP threads slow small kernels down many times)")
    parser.add_argument("--replot", action="store_true",
                        help="rewrite csv / md / png from bench/results/fit_grid.json without training")
    args = parser.parse_args()
    if args.replot:
        saved = json.loads((ROOT / "bench" / "results" / "fit_grid.json").read_text())
        write_results(saved["meta"], saved["side_by_side"], saved["growth"], ROOT / "bench" / "results")
        return
    if args.one:
        points = [float(p) for p in args.points.split(",") if p]
        print(json.dumps(run_one(args.one, args.data, args.out, args.seconds, points, args.eval_views,
                                 json.loads(args.overrides), args.threads)))
        return

    main_s = 20.0 if args.quick else args.minutes * 60.0
    scale_s = 8.0 if args.quick else args.scale_minutes * 60.0
    t_start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="anerf_fit_grid_"))
    data64 = make_dataset(tmp)
    presets = [p for p in args.presets.split(",") if p]
    scale_presets = [p for p in args.scale_presets.split(",") if p]

    # 1. side by side
    main_rows = []
    for preset in presets:
        views = 20
        if preset == "vanilla":
            # a vanilla evaluation costs ~2 min (20 views x 4096 px x 192 samples of 8 x 256): 1 / 3 / 10 min only
            pts = [p for p in (60.0, 180.0, 600.0) if p < main_s] + [main_s]
            if args.quick:
                views = 2
        else:
            pts = [5.0, 10.0, main_s] if args.quick else _schedule(main_s, min(60.0, main_s), 5.0)
        rec = _subprocess(preset, data64, tmp / f"main_{preset}", main_s, pts, views, args.threads)
        main_rows.append(rec)
        print(f"{preset:8s} {rec['steps']:6d} it {rec['rays_per_s']:8.0f} rays/s spr {rec['samples_per_ray']:.1f} "
              f"PSNR {rec['evals'][-1]['test_psnr']:.2f} time-to-{args.target:g} {_time_to(rec['evals'], args.target)}",
              flush=True)

    # 2. growth with resolution and views (64 px / 100 views is the side-by-side run, at its scale budget)
    grow_rows = []
    sizes = [(128, 100), (256, 100), (64, 25), (64, 400)]
    for res, views in sizes:
        data = make_dataset(tmp, resolution=res, train_views=views)
        for preset in scale_presets:
            pts = [60.0, 180.0] if not args.quick else []
            pts = [p for p in pts if p < scale_s] + [scale_s]
            rec = _subprocess(preset, data, tmp / f"grow_{preset}_{res}_{views}", scale_s, pts, 4, args.threads)
            grow_rows.append(rec)
            print(f"{preset:8s} {res:4d}px {views:4d} views {rec['s_per_epoch']:8.1f} s/epoch "
                  f"{rec['peak_rss_mb']:6.0f} MB spr {rec['samples_per_ray']:.1f}", flush=True)
    import torch

    mode = "--quick" if args.quick else f"--minutes {args.minutes:g} --scale-minutes {args.scale_minutes:g}"
    if args.threads != (os.cpu_count() or 1):
        mode += f" --threads {args.threads}"
    meta = {
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()}, {_cpu_name()}, {os.cpu_count()} cores ({args.threads} torch threads per "
                   f"run), CPU only, torch {torch.__version__}",
        "command": f".venv/bin/python bench/fit_grid.py {mode}", "wall_s": time.perf_counter() - t_start,
        "main_s": main_s, "scale_s": scale_s, "target": args.target, "quick": args.quick,
        "scale_presets": scale_presets,
    }
    res_dir = ROOT / "bench" / "results"
    res_dir.mkdir(parents=True, exist_ok=True)
    (res_dir / "fit_grid.json").write_text(json.dumps({"meta": meta, "side_by_side": main_rows, "growth": grow_rows},
                                                      indent=1))
    write_results(meta, main_rows, grow_rows, res_dir)


def write_results(meta: dict, main_rows: list[dict], grow_rows: list[dict], res_dir: Path) -> None:
    """``fit_grid.csv``, ``fit_grid.png`` and ``fit_grid.md`` from the run records (also ``--replot``)."""
    main_s, scale_s, target = meta["main_s"], meta["scale_s"], meta["target"]
    scale_presets = meta["scale_presets"]
    base = {r["preset"]: r for r in main_rows}

    with (res_dir / "fit_grid.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["part", "preset", "resolution", "train_views", "budget_s", "eval_seconds", "test_psnr", "test_ssim",
                    "steps", "rays_per_s", "s_per_epoch", "samples_per_ray", "test_samples_per_ray", "peak_rss_mb",
                    "grid_resolution"])
        for part, rows in (("side_by_side", main_rows), ("growth", grow_rows)):
            for r in rows:
                for e in r["evals"]:
                    w.writerow([part, r["preset"], r["resolution"], r["views"], r["budget_s"], round(e["seconds"], 1),
                                round(e["test_psnr"], 3), round(e["test_ssim"], 4), r["steps"], round(r["rays_per_s"]),
                                round(r["s_per_epoch"], 2), round(r["samples_per_ray"], 2),
                                round(r["test_samples_per_ray"], 2), round(r["peak_rss_mb"]), r["grid_resolution"]])

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    for r in main_rows:
        axes[0].plot([e["seconds"] for e in r["evals"]], [e["test_psnr"] for e in r["evals"]], "o-", ms=3,
                     label=r["preset"])
    axes[0].axhline(target, color="k", ls=":", lw=1)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("training seconds")
    axes[0].set_ylabel("test PSNR (dB), 64 px chair, 20 views")
    axes[0].legend()
    for k, preset in enumerate(scale_presets):
        runs = ([base[preset]] if preset in base else []) + [r for r in grow_rows if r["preset"] == preset]
        color = f"C{k}"
        # two sweeps through the 64 px / 100 view point: image size (solid) and number of views (dashed)
        for style, sweep, keep in (("o-", "px", lambda r: r["views"] == 100),
                                   ("s--", "views", lambda r: r["resolution"] == 64)):
            pts = sorted((r for r in runs if keep(r)), key=lambda r: r["rays_per_epoch"])
            xs = [r["rays_per_epoch"] for r in pts]
            axes[1].plot(xs, [r["s_per_epoch"] for r in pts], style, color=color, label=f"{preset}, {sweep}")
            axes[2].plot(xs, [r["peak_rss_mb"] for r in pts], style, color=color, label=f"{preset}, {sweep}")
        for r in runs:
            axes[1].annotate(f"{r['resolution']}px/{r['views']}v", (r["rays_per_epoch"], r["s_per_epoch"]), fontsize=6)
    for ax, ylabel in ((axes[1], "seconds per epoch"), (axes[2], "peak RSS (MB)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("training rays per epoch (views x H x W)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(res_dir / "fit_grid.png", dpi=90)
    plt.close(fig)

    lines = [
        "# Grid field vs MLP presets: time to quality, samples, memory, growth",
        "",
        f"- date: {meta['date']}; machine: {meta['machine']}",
        f"- command: `{meta['command']}` (benchmark wall time {meta['wall_s']:.0f} s)",
        f"- budget: {main_s:g} s of training per preset side by side, {scale_s:g} s per growth run (evaluation "
        "excluded); each run in its own process",
        "- data: procedural chair (seed 3), hemisphere cameras, white background; side by side at 64 x 64 with "
        "100 train / 20 test views (the data of `bench/fit_tradeoff.py`)",
        "",
        "## Side by side (64 x 64, 100 views)",
        "",
        f"| preset | what | time to {target:g} dB (s) | PSNR @1 min | PSNR @3 min | PSNR @10 min | final PSNR | "
        "final SSIM | samples/ray (train) | samples/ray (test, early stop) | iterations | rays/s | peak RSS MB |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in main_rows:
        e = r["evals"]
        lines.append(f"| {r['preset']} | {DESCRIPTIONS.get(r['preset'], '')} | {_fmt(_time_to(e, target), '.0f', '> budget')} | "
                     f"{_fmt(_psnr_at(e, 60) if main_s >= 60 else None)} | {_fmt(_psnr_at(e, 180) if main_s >= 180 else None)} | "
                     f"{_fmt(_psnr_at(e, 600) if main_s >= 600 else None)} | {e[-1]['test_psnr']:.2f} | "
                     f"{e[-1]['test_ssim']:.4f} | {r['samples_per_ray']:.1f} | {r['test_samples_per_ray']:.1f} | "
                     f"{r['steps']} | {r['rays_per_s']:.0f} | {r['peak_rss_mb']:.0f} |")
    if "grid" in base:
        g = base["grid"]["evals"]
        t_target = _time_to(g, target)
        best_10 = max((x["test_psnr"] for x in g if x["seconds"] <= 600 * 1.02), default=None)
        lines += ["", "Targets (grid): "
                  f"{target:g} dB within 60 s: {'yes' if t_target is not None and t_target <= 61 else 'no'} "
                  f"({_fmt(t_target, '.0f', 'not reached')} s); >= 32 dB within 10 min: "
                  f"{'yes' if best_10 is not None and best_10 >= 32 else 'no'} (best {_fmt(best_10)} dB); peak memory "
                  f"<= 2 GB: {'yes' if base['grid']['peak_rss_mb'] <= 2048 else 'no'} "
                  f"({base['grid']['peak_rss_mb']:.0f} MB)."]
    lines += [
        "",
        "## Growth with image size and number of views",
        "",
        "Seconds per epoch = (training rays per epoch) / (rays per second over the run); an epoch is one pass "
        "over all views x H x W training rays. The 64 px / 100 view rows are the side-by-side runs.",
        "",
        "| preset | px | train views | rays/epoch | grid res | rays/s | s/epoch | samples/ray (train) | peak RSS MB | "
        "PSNR at end | budget s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for preset in scale_presets:
        pts = sorted(([base[preset]] if preset in base else []) + [r for r in grow_rows if r["preset"] == preset],
                     key=lambda r: (r["resolution"], r["views"]))
        for r in pts:
            lines.append(f"| {preset} | {r['resolution']} | {r['views']} | {r['rays_per_epoch']} | "
                         f"{_fmt(r['grid_resolution'], 'd')} | {r['rays_per_s']:.0f} | {r['s_per_epoch']:.1f} | "
                         f"{r['samples_per_ray']:.1f} | {r['peak_rss_mb']:.0f} | {r['evals'][-1]['test_psnr']:.2f} | "
                         f"{r['budget_s']:g} |")
    lines += ["", "PSNR: side by side over the 20 test views" + (" (vanilla in --quick mode: 2)" if meta["quick"] else "")
              + "; growth runs over the first 4 test views of their dataset.", ""]
    (res_dir / "fit_grid.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
