"""Benchmark: the speed / accuracy trade of supervised NeRF fitting, knob by knob.

Run from the repository root::

    .venv/bin/python bench/fit_tradeoff.py                  # sweep at a 60 s budget + the fast preset for 10 min
    .venv/bin/python bench/fit_tradeoff.py --sweep-seconds 30 --long-minutes 3   # quicker

Data: one procedural chair (seed 3) rendered at 64 x 64, 100 train and 20 test views
(hemisphere cameras), made on the fly. Each configuration starts from the ``fast`` preset,
changes one knob (samples per ray, PE bands, field size, occupancy skipping, hierarchical
sampling, precision) and trains for the same wall-clock budget in its own process; test
PSNR / SSIM are measured at fixed training-time points (evaluation time excluded). Recorded:
iterations, rays/s, samples evaluated per ray and per second, peak memory (max RSS of the
process), and PSNR at each time point. The ``fast`` preset also runs for ``--long-minutes``
(PSNR at 1, 3 and 10 min). Finally the field's forward + backward throughput is compared with
the machine's fp32 matmul throughput, measured in the same run.

Writes ``bench/results/fit_tradeoff.csv``, ``fit_tradeoff.md`` and ``fit_tradeoff.png`` (PSNR vs
seconds, Pareto front marked).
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

# name -> (description, overrides applied to the fast preset)
SWEEP: dict[str, tuple[str, dict]] = {
    "fast": ("fast preset: 3 x 64 field, auto bands, occupancy marching at 0.5 px steps, fp32", {}),
    "no-occupancy-48": ("stratified 48 samples/ray, no occupancy skipping", {"occupancy.enabled": False}),
    "no-occupancy-96": ("stratified 96 samples/ray, no occupancy skipping",
                        {"occupancy.enabled": False, "num_samples": 96}),
    "hierarchical-32+64": ("stratified 32 + hierarchical 64, no occupancy",
                           {"occupancy.enabled": False, "num_samples": 32, "num_importance": 64}),
    "step-1px": ("occupancy marching at 1 px steps", {"occupancy.step_ratio": 1.0}),
    "step-0.25px": ("occupancy marching at 0.25 px steps", {"occupancy.step_ratio": 0.25}),
    "bands-4": ("PE bands 4 (auto gives 7)", {"field.pos_bands": 4}),
    "bands-10": ("PE bands 10 (NeRF)", {"field.pos_bands": 10}),
    "field-4x128": ("field 4 x 128", {"field.depth": 4, "field.width": 128, "field.color_width": 64}),
    "view-dependent": ("view dependence forced on", {"field.view_dependent": True}),
    "bf16": ("bf16 autocast of the field (compositing fp32)", {"precision": "bf16"}),
    "compile": ("torch.compile of the field (dynamic shapes)", {"compile": True}),
    "vanilla": ("vanilla preset: 8 x 256, L 10/4, 64 + 128 samples, 2 fields", "vanilla"),
}


def _apply(config, overrides: dict) -> None:
    for key, value in overrides.items():
        obj = config
        parts = key.split(".")
        for p in parts[:-1]:
            obj = getattr(obj, p)
        setattr(obj, parts[-1], value)


def make_dataset(folder: Path, resolution: int = 64, train_views: int = 100, test_views: int = 20) -> Path:
    """The benchmark chair (seed 3, hemisphere cameras) at ``resolution`` px; 64 px, 100 + 20 views by default."""
    from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object

    views = train_views + test_views
    default = (resolution, train_views, test_views) == (64, 100, 20)
    out = folder / ("chair64" if default else f"chair{resolution}_{train_views}v")
    if not (out / "manifest.json").is_file():
        prepare_object(MeshSource("chair", chair_seed=3), out,
                       PrepareOptions(views=views, resolution=resolution, sampler="hemisphere",
                                      split=(train_views / views, 0.0, test_views / views)))
    return out


def time_budget(config, seconds: float, eval_points: list[float], eval_views: int) -> None:
    """Make ``config`` a benchmark run: ``seconds`` of training, evaluated on ``eval_views`` test
    views only at ``eval_points`` (training seconds), no checkpoints or final renders."""
    config.minutes = seconds / 60.0
    config.iters = None  # the time points end the run
    config.eval_every = 10**9  # only at the time points
    config.eval_at_seconds = tuple(eval_points)
    config.eval_views = eval_views
    config.checkpoint_every = 10**9
    config.final_renders = False


def run_one(name: str, data: Path, out: Path, seconds: float, eval_points: list[float]) -> dict:
    """Train one configuration in this process; returns its record (printed as JSON by --one)."""
    import torch

    from anerf.config import fit_preset
    from anerf.train.fit import fit

    torch.set_num_threads(os.cpu_count() or 1)
    desc, overrides = SWEEP[name]
    config = fit_preset("vanilla" if overrides == "vanilla" else "fast")
    if isinstance(overrides, dict):
        _apply(config, overrides)
    time_budget(config, seconds, eval_points, eval_views=20)
    t0 = time.perf_counter()
    summary = fit(data, out, config, progress=False)
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if "test_psnr" in r]
    train = [r for r in records if "rays_per_s" in r]
    steps = records[-1]["step"]
    rays = steps * config.rays_per_batch
    samples_per_ray = sum(r["samples_per_ray"] for r in train) / len(train)
    return {
        "name": name, "description": desc, "budget_s": seconds, "steps": steps,
        "rays_per_s": rays / records[-1]["seconds"], "samples_per_ray": samples_per_ray,
        "samples_per_s": rays * samples_per_ray / records[-1]["seconds"],
        "test_samples_per_ray": evals[-1]["test_samples_per_ray"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "pos_bands": summary["derived"]["pos_bands"], "view_dependent": summary["derived"]["view_dependent"],
        "evals": [{"seconds": e["seconds"], "test_psnr": e["test_psnr"], "test_ssim": e["test_ssim"]} for e in evals],
        "wall_s": time.perf_counter() - t0,
    }


def _subprocess(name: str, data: Path, tmp: Path, seconds: float, points: list[float]) -> dict:
    cmd = [sys.executable, __file__, "--one", name, "--data", str(data), "--out", str(tmp / name),
           "--seconds", str(seconds), "--points", ",".join(str(p) for p in points)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{name} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def matmul_and_field_throughput() -> dict:
    """fp32 matmul GFLOP/s and the fast / vanilla fields' forward+backward GFLOP/s, same process."""
    import torch

    from anerf.models.fields.mlp_field import RadianceField

    def timeit(fn, reps=5):
        fn()
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return sorted(ts)[len(ts) // 2]

    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    mm = 2 * 2048**3 / timeit(lambda: a @ b) / 1e9
    out = {"matmul_gflops": mm}
    for name, kw in (("fast", dict(pos_bands=7, dir_bands=2, width=64, depth=3, skips=(), color_width=32,
                                   view_dependent=False)),
                     ("vanilla", dict(pos_bands=10, dir_bands=4, width=256, depth=8, skips=(4,), color_width=128))):
        field = RadianceField(**kw)
        n = 65536
        x, d = torch.rand(n, 3) * 2 - 1, torch.nn.functional.normalize(torch.randn(n, 3), dim=-1)
        flops = 6 * sum(m.in_features * m.out_features for m in field.modules() if isinstance(m, torch.nn.Linear)) * n

        def step():
            s, c = field(x, d)
            (s.sum() + c.sum()).backward()

        t = timeit(step)
        out[f"field_{name}_gflops"] = flops / t / 1e9
        out[f"field_{name}_samples_per_s"] = n / t
    return out


def _pareto(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    front, best = [], -1e9
    for s, p in sorted(points):
        if p > best:
            front.append((s, p))
            best = p
    return front


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--one")
    parser.add_argument("--data", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--points", default="")
    parser.add_argument("--sweep-seconds", type=float, default=60.0)
    parser.add_argument("--long-minutes", type=float, default=10.0)
    parser.add_argument("--only", default="", help="comma-separated subset of the sweep")
    args = parser.parse_args()
    if args.one:
        points = [float(p) for p in args.points.split(",") if p]
        print(json.dumps(run_one(args.one, args.data, args.out, args.seconds, points)))
        return

    t_start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="anerf_fit_tradeoff_"))
    data = make_dataset(tmp)
    names = [n for n in SWEEP if not args.only or n in args.only.split(",")]
    sweep_points = [args.sweep_seconds / 3, 2 * args.sweep_seconds / 3, args.sweep_seconds]
    rows = []
    for name in names:
        rec = _subprocess(name, data, tmp, args.sweep_seconds, sweep_points)
        rows.append(rec)
        print(f"{name:20s} {rec['steps']:6d} it  {rec['rays_per_s']:8.0f} rays/s  {rec['samples_per_ray']:6.1f} "
              f"samples/ray  PSNR {rec['evals'][-1]['test_psnr']:.2f}", flush=True)
    long = None
    if args.long_minutes > 0:
        total = args.long_minutes * 60
        pts = [p for p in (60.0, 180.0, 600.0) if p < total] + [total]
        long = _subprocess("fast", data, tmp / "long", total, pts)
        long["name"] = f"fast-{args.long_minutes:g}min"
        print(f"{long['name']:20s} PSNR {[round(e['test_psnr'], 2) for e in long['evals']]}", flush=True)
    thr = matmul_and_field_throughput()

    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    all_rows = rows + ([long] if long else [])
    with (res / "fit_tradeoff.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "description", "budget_s", "eval_seconds", "test_psnr", "test_ssim", "steps", "rays_per_s",
                    "samples_per_ray", "samples_per_s", "test_samples_per_ray", "peak_rss_mb", "pos_bands"])
        for r in all_rows:
            for e in r["evals"]:
                w.writerow([r["name"], r["description"], r["budget_s"], round(e["seconds"], 1), round(e["test_psnr"], 3),
                            round(e["test_ssim"], 4), r["steps"], round(r["rays_per_s"]), round(r["samples_per_ray"], 2),
                            round(r["samples_per_s"]), round(r["test_samples_per_ray"], 2), round(r["peak_rss_mb"]),
                            r["pos_bands"]])

    # Pareto plot: PSNR vs training seconds over every evaluation point
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 6))
    pts = []
    for r in all_rows:
        xs = [e["seconds"] for e in r["evals"]]
        ys = [e["test_psnr"] for e in r["evals"]]
        pts += list(zip(xs, ys))
        ax.plot(xs, ys, "o-", ms=3, lw=1, label=r["name"])
    front = _pareto(pts)
    ax.plot([p[0] for p in front], [p[1] for p in front], "k--", lw=2, label="Pareto front")
    ax.set_xscale("log")
    ax.set_xlabel("training seconds (2-core CPU)")
    ax.set_ylabel("test PSNR (dB), 64 px chair, 20 views")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(res / "fit_tradeoff.png", dpi=90)

    lines = [
        "# Speed / accuracy trade of supervised NeRF fitting",
        "",
        f"- date: {datetime.date.today().isoformat()}; machine: {platform.machine()}, {os.cpu_count()} cores, CPU only",
        "- data: procedural chair (seed 3), 64 x 64, 100 train / 20 test views, hemisphere cameras, white background",
        f"- each row: the fast preset with one knob changed, {args.sweep_seconds:g} s of training (evaluation excluded), "
        "its own process; PSNR/SSIM over all 20 test views",
        f"- command: `.venv/bin/python bench/fit_tradeoff.py --sweep-seconds {args.sweep_seconds:g} "
        f"--long-minutes {args.long_minutes:g}` (benchmark wall time {time.perf_counter() - t_start:.0f} s)",
        "",
        "| config | knob | iterations | rays/s | samples/ray (train) | samples/s | samples/ray (test, early stop) | "
        "peak RSS MB | " + " | ".join(f"PSNR @{p:g}s" for p in sweep_points) + " | SSIM |",
        "|---|---|---:|---:|---:|---:|---:|---:|" + "---:|" * len(sweep_points) + "---:|",
    ]
    for r in rows:
        ps = [f"{e['test_psnr']:.2f}" for e in r["evals"]][:len(sweep_points)]
        ps += [""] * (len(sweep_points) - len(ps))
        lines.append(f"| {r['name']} | {r['description']} | {r['steps']} | {r['rays_per_s']:.0f} | "
                     f"{r['samples_per_ray']:.1f} | {r['samples_per_s']:.0f} | {r['test_samples_per_ray']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} | " + " | ".join(ps) + f" | {r['evals'][-1]['test_ssim']:.4f} |")
    if long:
        lines += ["", "Fast preset, longer run: " + ", ".join(
            f"{e['test_psnr']:.2f} dB (SSIM {e['test_ssim']:.4f}) at {e['seconds']:.0f} s" for e in long["evals"])
            + f"; {long['steps']} iterations, {long['rays_per_s']:.0f} rays/s."]
    lines += [
        "",
        "Pareto front (training seconds, PSNR): " + ", ".join(f"({s:.0f} s, {p:.2f} dB)" for s, p in front),
        "",
        f"Throughput in the same run: fp32 matmul (2048^3) {thr['matmul_gflops']:.0f} GFLOP/s; fast field "
        f"forward+backward {thr['field_fast_gflops']:.1f} GFLOP/s ({thr['field_fast_gflops'] / thr['matmul_gflops']:.0%}"
        f" of matmul, {thr['field_fast_samples_per_s'] / 1e6:.2f} M samples/s); vanilla field "
        f"{thr['field_vanilla_gflops']:.1f} GFLOP/s ({thr['field_vanilla_gflops'] / thr['matmul_gflops']:.0%}, "
        f"{thr['field_vanilla_samples_per_s'] / 1e6:.3f} M samples/s). FLOPs counted as 6 x (sum of in x out of the "
        "linear layers) per sample.",
        "",
    ]
    (res / "fit_tradeoff.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
