"""Benchmark: real scenes at the papers' protocol (issue 15).

Run from the repository root::

    .venv/bin/python bench/real_scenes.py                          # fern + lego 200 px, grid preset, 1/3/10 min
    .venv/bin/python bench/real_scenes.py --scenes fern --presets grid fast --points 60 180 600 1800
    .venv/bin/python bench/real_scenes.py --quick                  # smoke run: 20 s budgets, same tables
    .venv/bin/python bench/real_scenes.py --replot                 # tables again from real_scenes.json

Scenes (read in place from ``../shared/data`` or ``$ANERF_SHARED_DATA``):

* ``fern``: LLFF fern, ``images_8`` (504 x 378), every 8th view held out as the NeRF paper does
  (views 0, 8, 16 of 20: 17 train, 3 test), NDC rays;
* ``lego200``: NeRF-Synthetic lego at 200 x 200, fit on the 100 train views, measured on the first
  ``--lego-val`` val views (the 200 test views are not in the shared data).

Each (scene, preset) trains in its own process (peak memory = that process's max RSS) for the last
of ``--points`` seconds of training time, evaluated at each point (training time excludes the
evaluations; they are timed too: ``eval_seconds``). Recorded: PSNR / SSIM on the held-out views at
each point, iterations, training rays/s, samples per ray (training; test with early termination),
peak RSS, wall time of the whole run including data loading, every evaluation and the final renders,
and ``os.getloadavg()`` before and after (the machine is shared: timed figures depend on the load).

Writes ``bench/results/real_scenes/real_scenes.json`` (every record, appended per call with its
command line and date) and ``real_scenes.md`` (the table, the papers' numbers beside ours).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "results" / "real_scenes"

#: the papers' numbers for the same protocol (PSNR dB, SSIM), for the table
PAPERS = {
    "fern": "NeRF 25.17 / 0.792 (GPU-days); Plenoxels 25.46 / 0.832; DVGO v2 ~25.3; TensoRF ~25.3 (GPU minutes)",
    "lego200": "no paper figure at 200 px (NeRF 32.54 / 0.961 is at 800 px); issue 15 measured 31.31 dB with grid, 10 min",
}
TARGETS = {"fern": {600: 23.0, 1800: 25.2}, "lego200": {600: 33.0, 1800: 35.0}}


def _shared() -> Path:
    env = os.environ.get("ANERF_SHARED_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


def scene_path(scene: str) -> Path:
    sub = {"fern": "llff_fern", "lego200": "nerf_synthetic_lego_200"}[scene]
    path = _shared() / sub
    if not path.is_dir():
        raise SystemExit(f"error: {path} not found (set ANERF_SHARED_DATA to the shared data folder)")
    return path


def figure4_picture(scene: str, preset: str, out: Path, evals: list[dict], total: float) -> Path:
    """The seed's Figure 4 for one run: the first test view after 1 %, 10 % and 100 % of the training
    time (the evaluations nearest those times, from ``out/progress``) beside the real view;
    ``RESULTS/figure4_<scene>_<preset>.png``."""
    import imageio.v3 as iio
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from anerf.data.background import Background
    from anerf.data.scene_data import load_scene_data

    picks = []
    for frac in (0.01, 0.1, 1.0):
        e = min(evals, key=lambda r: abs(r["seconds"] - frac * total))
        picks.append((frac, e, iio.imread(out / "progress" / f"step_{e['step']:07d}.png")))
    # only the first test view is needed: one training image is read, not all of them again
    data, _ = load_scene_data(scene_path(scene), max_test_views=1, train_views=1)
    background = json.loads((out / "config.json").read_text()).get("background", "white")
    real = Background(background).for_evaluation().composite_targets(data.test_rgb)[0, ..., :3].numpy()
    fig, axes = plt.subplots(1, 4, figsize=(4 * 3.2, 3.2 * real.shape[0] / real.shape[1] + 0.5))
    for ax, (frac, e, img) in zip(axes, picks):
        ax.imshow(img)
        ax.set_title(f"{frac:.0%}: {e['seconds']:.0f} s, it {e['step']}, {e['test_psnr']:.2f} dB", fontsize=9)
    axes[3].imshow(real)
    axes[3].set_title("held-out view", fontsize=9)
    for ax in axes:
        ax.axis("off")
    fig.suptitle(f"{scene}, preset {preset}: the first held-out view during one {total / 60:.3g}-minute run", fontsize=10)
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"figure4_{scene}_{preset}.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def run_one(scene: str, preset: str, out: Path, points: list[float], threads: int, lego_val: int,
            overrides: list[str] | None = None, figure4: bool = False) -> dict:
    """Train one (scene, preset) in this process (``overrides``: ``key=value`` as ``anerf train --set``);
    returns its record. ``figure4``: also evaluate at 1 % and 10 % of the run and draw
    :func:`figure4_picture`."""
    import torch

    from anerf.config import apply_overrides, fit_preset
    from anerf.train.fit import fit

    torch.set_num_threads(threads)
    wall0 = time.perf_counter()
    load0 = os.getloadavg()
    config = fit_preset(preset)
    config.minutes = max(points) / 60.0
    config.iters = 10**9
    config.eval_every = 10**9  # only at the time points
    config.eval_at_seconds = tuple(sorted(set(points) | ({0.01 * max(points), 0.1 * max(points)} if figure4 else set())))
    config.eval_views = 3 if scene == "fern" else lego_val
    config.checkpoint_every = 10**9
    config.final_renders = True  # part of the wall time a user sees (reuses the last evaluation's renders)
    apply_overrides(config, list(overrides or []))
    summary = fit(scene_path(scene), out, config, progress=False, tensorboard=False)
    wall = time.perf_counter() - wall0
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if "test_psnr" in r]
    if figure4:
        figure4_picture(scene, preset, out, evals, max(points))
    train = [r for r in records if "rays_per_s" in r]
    steps, secs = records[-1]["step"], records[-1]["seconds"]
    rays = steps * config.rays_per_batch
    spr_train = sum(r["samples_per_ray"] * r["rays_per_s"] for r in train) / max(sum(r["rays_per_s"] for r in train), 1e-9)
    return {
        "scene": scene, "preset": preset + "".join(f" {o}" for o in overrides or []), "threads": threads,
        "evals": [{k: r.get(k) for k in ("step", "seconds", "test_psnr", "test_ssim", "test_samples_per_ray",
                                         "eval_seconds", "occupied_fraction")} for r in evals],
        "iterations": steps, "train_seconds": secs, "rays_per_s": rays / max(secs, 1e-9),
        "samples_per_ray_train": spr_train,
        "eval_seconds_total": sum(r.get("eval_seconds", 0.0) for r in evals),
        "wall_seconds": wall, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "loadavg_before": load0, "loadavg_after": os.getloadavg(), "derived": summary["derived"],
        "rays_per_batch": config.rays_per_batch,
    }


def _subprocess(scene: str, preset: str, out: Path, points: list[float], threads: int, lego_val: int,
                overrides: list[str], figure4: bool) -> dict:
    cmd = [sys.executable, __file__, "--one", scene, preset, str(out), "--points", *map(str, points),
           "--threads", str(threads), "--lego-val", str(lego_val), *(["--set", *overrides] if overrides else []),
           *(["--figure4"] if figure4 else [])]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"{scene}/{preset} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _fmt(v, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def _at(rec: dict, seconds: float, key: str):
    """The evaluation at the time point ``seconds`` (the first at or after it, within 5 % and 5 s: a run's
    evaluation comes at the first step past its point), or None where the run was not evaluated there."""
    for e in rec["evals"]:
        if seconds - 1e-6 <= e["seconds"] <= seconds * 1.05 + 5.0:
            return e[key]
    return None


def write_tables(runs: list[dict]) -> None:
    points = sorted({p for c in runs for p in c["points"]})
    head = (["scene", "preset"] + [f"PSNR @{p / 60:g} min" for p in points] + [f"SSIM @{p / 60:g} min" for p in points]
            + ["iterations at the points", "rays/s (train)", "samples/ray (train)", "samples/ray (test)", "eval s (all points)",
               "wall s (incl. eval)", "peak RSS MB", "threads", "load before -> after (1 min avg)", "date"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * (len(head) - 4) + "---|---|"]
    for call in runs:
        for r in call["records"]:
            lines.append("| " + " | ".join(
                [r["scene"], r["preset"]] + [_fmt(_at(r, p, "test_psnr")) for p in points]
                + [_fmt(_at(r, p, "test_ssim"), ".3f") for p in points]
                + [" / ".join(str(e["step"]) for e in r["evals"]), f"{r['rays_per_s']:.0f}", f"{r['samples_per_ray_train']:.1f}",
                   _fmt(r["evals"][-1]["test_samples_per_ray"] if r["evals"] else None, ".1f"),
                   f"{r['eval_seconds_total']:.0f}", f"{r['wall_seconds']:.0f}", f"{r['peak_rss_mb']:.0f}",
                   str(r["threads"]) + (" (scenes side by side)" if call.get("parallel") else ""),
                   f"{r['loadavg_before'][0]:.1f} -> {r['loadavg_after'][0]:.1f}",
                   call["date"]]) + " |")
    scenes = sorted({r["scene"] for c in runs for r in c["records"]})
    papers = ["", "The papers' numbers (PSNR / SSIM on the same held-out views):", ""]
    papers += [f"- {s}: {PAPERS[s]}; target on the 2-core CPU: "
               + ", ".join(f">= {v} dB in {p / 60:g} min" for p, v in TARGETS[s].items()) for s in scenes]
    cmds = ["", "Commands (one per call):", ""] + [f"- {c['date']}: `{c['command']}`" for c in runs]
    (RESULTS / "real_scenes.md").write_text("\n".join(lines + papers + cmds) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["fern", "lego200"], choices=["fern", "lego200"])
    p.add_argument("--presets", nargs="+", default=["grid"])
    p.add_argument("--points", nargs="+", type=float, default=[60.0, 180.0, 600.0],
                   help="training seconds at which to evaluate; the last ends the run")
    p.add_argument("--threads", type=int, default=2, help="torch threads per run (default: 2)")
    p.add_argument("--lego-val", type=int, default=20, help="lego val views measured (the first N)")
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                   help="config overrides for every run (e.g. grid.ndc_parallax_px=1.0); named in the preset column")
    p.add_argument("--figure4", action="store_true",
                   help="also evaluate at 1 %% and 10 %% of each run and draw figure4_<scene>_<preset>.png")
    p.add_argument("--parallel", action="store_true",
                   help="the scenes' runs side by side (one process each; use with --threads 1 on 2 cores)")
    p.add_argument("--quick", action="store_true", help="smoke run: 10 and 20 s")
    p.add_argument("--replot", action="store_true", help="only rewrite real_scenes.md from real_scenes.json")
    p.add_argument("--one", nargs=3, metavar=("SCENE", "PRESET", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        scene, preset, out = args.one
        print(json.dumps(run_one(scene, preset, Path(out), args.points, args.threads, args.lego_val, args.set,
                                 args.figure4)))
        return
    RESULTS.mkdir(parents=True, exist_ok=True)
    store = RESULTS / "real_scenes.json"
    runs = json.loads(store.read_text()) if store.is_file() else []
    if args.replot:
        write_tables(runs)
        return
    points = [10.0, 20.0] if args.quick else sorted(args.points)
    call = {"command": " ".join([".venv/bin/python", "bench/real_scenes.py", *sys.argv[1:]]),
            "date": datetime.date.today().isoformat(), "points": points, "parallel": bool(args.parallel),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores", "records": []}
    with tempfile.TemporaryDirectory(prefix="real_scenes_", dir=ROOT / "out" if (ROOT / "out").is_dir() else None) as tmp:
        jobs = [(scene, preset) for preset in args.presets for scene in args.scenes]
        groups = [jobs[i:i + len(args.scenes)] for i in range(0, len(jobs), len(args.scenes))] if args.parallel \
            else [[j] for j in jobs]
        for group in groups:
            t0 = time.perf_counter()
            with ThreadPoolExecutor(len(group)) as pool:
                recs = list(pool.map(lambda job: _subprocess(job[0], job[1], Path(tmp) / f"{job[0]}_{job[1]}", points,
                                                             args.threads, args.lego_val, args.set, args.figure4), group))
            for (scene, preset), rec in zip(group, recs):
                call["records"].append(rec)
                print(f"{scene}/{preset}: " + ", ".join(f"{e['seconds']:.0f}s {e['test_psnr']:.2f} dB" for e in rec["evals"])
                      + f"; wall {time.perf_counter() - t0:.0f} s", flush=True)
    if not args.quick:
        runs.append(call)
        store.write_text(json.dumps(runs, indent=1))
        write_tables(runs)
    else:
        print(json.dumps(call, indent=1))


if __name__ == "__main__":
    main()
