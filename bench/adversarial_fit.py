"""Benchmark: the seed's Figure 6 claim on NeRF-Synthetic lego at 200 px (issue 15).

The claim: adversarial regularisation of supervised NeRF (a patch GAN loss beside the photometric
MSE) reaches MSE 6e-3 in 34.4 % fewer iterations and ends 3 dB higher, "preventing overfitting to
training views". Run from the repository root::

    .venv/bin/python bench/adversarial_fit.py                           # grid preset, 8 / 16 / 25 / 100 views
    .venv/bin/python bench/adversarial_fit.py --presets vanilla --views 8 100 --iters 300 --downscale 4
    .venv/bin/python bench/adversarial_fit.py --quick                   # smoke run, 2 views x 20 iterations
    .venv/bin/python bench/adversarial_fit.py --replot                  # tables again from figure6.json

Every (preset, train views, weight) is one ``anerf fit`` in its own process, ``--parallel`` at a time
with ``--threads`` torch threads each, for the same number of iterations (``--iters``). The first
``--val`` val views are evaluated every ``--eval-every`` iterations, densely enough to see the
6e-3 MSE (22.2 dB) crossed. The sparse runs keep N of the 100 training views spread evenly over the
list (``anerf fit --train-views N``). Per pair (regulariser off / on) the table gives:

* val PSNR at equal iterations (the last), and at equal time (the "on" run's curve read at the
  training time the "off" run needed for all its iterations: the regulariser costs time);
* iterations (and seconds) to val MSE 6e-3, read off the curve by linear interpolation in PSNR;
* the best val PSNR and the train - val gap at the end (overfitting: train PSNR is the mean of the
  last logged batches).

Writes ``bench/results/adversarial_fit/figure6.json`` (every run's curve), ``README.md`` (the table
and the verdict lines) and ``figure6_<preset>.png`` (val PSNR against iterations and against time).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.real_scenes import _fmt, scene_path  # noqa: E402  (the shared data folder; table cells)

RESULTS = ROOT / "bench" / "results" / "adversarial_fit"
MSE_TARGET = 6e-3  # the paper's Figure 6 threshold
PSNR_TARGET = -10.0 * math.log10(MSE_TARGET)  # 22.22 dB


def _lego() -> Path:
    return scene_path("lego200")


def run_one(preset: str, views: int, weight: float, iters: int, eval_every: int, val: int, downscale: float,
            out: Path, threads: int, seed: int) -> dict:
    """One fit in this process; returns its curve."""
    import torch

    from anerf.config import fit_preset
    from anerf.train.fit import fit

    torch.set_num_threads(threads)
    config = fit_preset(preset)
    config.iters, config.minutes = iters, None
    config.eval_every, config.eval_views = eval_every, val
    config.train_views = None if views >= 100 else views
    config.adversarial_weight = weight
    config.downscale = downscale
    config.checkpoint_every = 10**9
    config.final_renders = False
    config.log_every = min(config.log_every, eval_every)
    config.seed = seed
    t0 = time.perf_counter()
    fit(_lego(), out, config, progress=False, tensorboard=False)
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [{k: r[k] for k in ("step", "seconds", "test_psnr", "test_ssim", "train_psnr")} for r in records
             if "test_psnr" in r]
    return {"preset": preset, "views": views, "weight": weight, "iters": iters, "downscale": downscale,
            "threads": threads, "seed": seed, "evals": evals, "wall_seconds": time.perf_counter() - t0}


def _subprocess(job: dict, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, __file__, "--one", json.dumps(job), str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": str(job["threads"]), "MKL_NUM_THREADS": str(job["threads"])}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _first_reach(evals: list[dict], by: str, level: float, key: str) -> float | None:
    """``key`` where ``by`` first reaches ``level`` over the evaluations, linear between the two around it
    (the first evaluation's value when that one already reaches it); None when it never does."""
    prev = None
    for e in evals:
        if e[by] >= level:
            if prev is None:
                return float(e[key])
            f = (level - prev[by]) / max(e[by] - prev[by], 1e-12)
            return prev[key] + f * (e[key] - prev[key])
        prev = e
    return None


def crossing(evals: list[dict], key: str, level: float = PSNR_TARGET) -> float | None:
    """``key`` ("step" or "seconds") where val PSNR first reaches ``level``; None when it never does."""
    return _first_reach(evals, "test_psnr", level, key)


def psnr_at_seconds(evals: list[dict], seconds: float) -> float | None:
    """Val PSNR at training time ``seconds`` (None past the run's end)."""
    return _first_reach(evals, "seconds", seconds, "test_psnr")


def pair_rows(runs: list[dict]) -> list[dict]:
    """One row per (preset, views, downscale): the run without the regulariser beside the one with it."""
    rows = []
    keyf = lambda r: (r["preset"], r["downscale"], r["views"])  # noqa: E731
    for key in sorted({keyf(r) for r in runs}):
        group = [r for r in runs if keyf(r) == key]
        off = next((r for r in group if r["weight"] == 0), None)
        for on in (r for r in group if r["weight"] > 0):
            if off is None:
                continue
            o, a = off["evals"], on["evals"]
            t_off = o[-1]["seconds"]
            it_off, it_on = crossing(o, "step"), crossing(a, "step")
            rows.append({
                "preset": key[0], "downscale": key[1], "views": key[2], "weight": on["weight"], "iters": o[-1]["step"],
                "psnr_off": o[-1]["test_psnr"], "psnr_on": a[-1]["test_psnr"],
                "psnr_on_at_off_time": psnr_at_seconds(a, t_off), "seconds_off": t_off, "seconds_on": a[-1]["seconds"],
                "best_off": max(e["test_psnr"] for e in o), "best_on": max(e["test_psnr"] for e in a),
                "iters_to_target_off": it_off, "iters_to_target_on": it_on,
                "seconds_to_target_off": crossing(o, "seconds"), "seconds_to_target_on": crossing(a, "seconds"),
                "gap_off": o[-1]["train_psnr"] - o[-1]["test_psnr"], "gap_on": a[-1]["train_psnr"] - a[-1]["test_psnr"],
                "fewer_iters_pct": None if it_off is None or it_on is None else 100.0 * (1 - it_on / it_off),
            })
    return rows


def write_outputs(store: dict) -> None:
    runs = store["runs"]
    rows = pair_rows(runs)
    head = ["preset", "px", "train views", "W", "iterations", "val PSNR off", "on", "on at off's time",
            "best off", "best on", "iters to 6e-3 off", "on", "fewer iters %", "s to 6e-3 off", "on",
            "train-val gap off", "on", "train s off", "on"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for r in rows:
        px = round(200 / r["downscale"])
        lines.append("| " + " | ".join([
            r["preset"], str(px), str(r["views"]), f"{r['weight']:g}", str(r["iters"]), _fmt(r["psnr_off"]),
            _fmt(r["psnr_on"]), _fmt(r["psnr_on_at_off_time"]), _fmt(r["best_off"]), _fmt(r["best_on"]),
            _fmt(r["iters_to_target_off"], ".0f"), _fmt(r["iters_to_target_on"], ".0f"), _fmt(r["fewer_iters_pct"], ".1f"),
            _fmt(r["seconds_to_target_off"], ".0f"), _fmt(r["seconds_to_target_on"], ".0f"), _fmt(r["gap_off"]),
            _fmt(r["gap_on"]), f"{r['seconds_off']:.0f}", f"{r['seconds_on']:.0f}"]) + " |")
    calls = "\n".join(f"- {c['date']} ({c['machine']}): `{c['command']}`" for c in store["calls"])
    text = f"""# The seed's Figure 6 on lego 200 px: adversarial regularisation of supervised NeRF

Regenerate: `.venv/bin/python bench/adversarial_fit.py` (see its docstring for the options). Every run: NeRF-Synthetic
lego from `../shared/data/nerf_synthetic_lego_200`, fit on N of its 100 train views (spread evenly), val PSNR on the
first val views at every evaluation; "off" is the plain fit, "on" adds `--adversarial-weight W` (16 x 16 patches,
2 per step). MSE 6e-3 is {PSNR_TARGET:.2f} dB. "on at off's time": the regularised run's val PSNR at the training
time the plain run needed for all its iterations. Train-val gap: train PSNR of the last logged batches minus val
PSNR (overfitting). Fewer iters %: how many fewer iterations the regularised run needed to reach 6e-3 (the paper:
34.4 %).

{chr(10).join(lines)}

Calls:

{calls}
"""
    (RESULTS / "README.md").write_text(text + store.get("verdict", ""))
    _plot(runs)


def _plot(runs: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for preset in sorted({r["preset"] for r in runs}):
        mine = [r for r in runs if r["preset"] == preset]
        views = sorted({(r["downscale"], r["views"]) for r in mine})
        fig, axes = plt.subplots(2, len(views), figsize=(3.6 * len(views), 6.2), squeeze=False)
        for j, (ds, v) in enumerate(views):
            for r in (r for r in mine if (r["downscale"], r["views"]) == (ds, v)):
                lab = "plain" if r["weight"] == 0 else f"adversarial W={r['weight']:g}"
                steps = [e["step"] for e in r["evals"]]
                secs = [e["seconds"] for e in r["evals"]]
                ps = [e["test_psnr"] for e in r["evals"]]
                axes[0, j].plot(steps, ps, label=lab)
                axes[1, j].plot(secs, ps, label=lab)
            for i in range(2):
                axes[i, j].axhline(PSNR_TARGET, color="grey", lw=0.8, ls="--")
                axes[i, j].set_ylabel("val PSNR (dB)")
                axes[i, j].grid(alpha=0.3)
            axes[0, j].set_title(f"{v} train views, {round(200 / ds)} px")
            axes[0, j].set_xlabel("iteration")
            axes[1, j].set_xlabel("training seconds")
            axes[0, j].legend(fontsize=7)
        fig.suptitle(f"lego, preset {preset}: adversarial regularisation off / on (dashed: MSE 6e-3)")
        fig.tight_layout()
        fig.savefig(RESULTS / f"figure6_{preset}.png", dpi=90)
        plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=["grid"])
    p.add_argument("--views", nargs="+", type=int, default=[8, 16, 25, 100], help="train views (100: all)")
    p.add_argument("--weights", nargs="+", type=float, default=[0.0, 0.01], help="adversarial weights (0: plain)")
    p.add_argument("--iters", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=50)
    p.add_argument("--val", type=int, default=4, help="val views evaluated (the first N)")
    p.add_argument("--downscale", type=float, default=1.0, help="divide the 200 px images by this")
    p.add_argument("--parallel", type=int, default=2, help="runs at once")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="smoke run: 2 views, 20 iterations, nothing written")
    p.add_argument("--replot", action="store_true", help="only rewrite README.md and the figures")
    p.add_argument("--one", nargs=2, metavar=("JOB", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        job = json.loads(args.one[0])
        print(json.dumps(run_one(**job, out=Path(args.one[1]))))
        return
    RESULTS.mkdir(parents=True, exist_ok=True)
    store_file = RESULTS / "figure6.json"
    store = json.loads(store_file.read_text()) if store_file.is_file() else {"calls": [], "runs": []}
    if args.replot:
        write_outputs(store)
        return
    if args.quick:
        args.views, args.iters, args.eval_every, args.val, args.downscale = [2], 20, 10, 1, 4.0
    jobs = [{"preset": pr, "views": v, "weight": w, "iters": args.iters, "eval_every": args.eval_every,
             "val": args.val, "downscale": args.downscale, "threads": args.threads, "seed": args.seed}
            for pr in args.presets for v in args.views for w in args.weights]
    done = []
    with tempfile.TemporaryDirectory(prefix="adv_fit_", dir=ROOT / "out" if (ROOT / "out").is_dir() else None) as tmp:
        for i in range(0, len(jobs), args.parallel):
            group = [(job, _subprocess(job, Path(tmp) / f"run{i + k}")) for k, job in enumerate(jobs[i:i + args.parallel])]
            for job, proc in group:
                stdout, stderr = proc.communicate()
                if proc.returncode != 0:
                    raise RuntimeError(f"{job} failed:\n{stderr[-3000:]}")
                rec = json.loads(stdout.strip().splitlines()[-1])
                done.append(rec)
                last = rec["evals"][-1]
                print(f"{rec['preset']} views {rec['views']} W {rec['weight']:g}: {last['step']} it, "
                      f"{last['seconds']:.0f} s, val {last['test_psnr']:.2f} dB", flush=True)
    if args.quick:
        print(json.dumps(pair_rows(done), indent=1))
        return
    store["calls"].append({"command": " ".join([".venv/bin/python", "bench/adversarial_fit.py", *sys.argv[1:]]),
                           "date": datetime.date.today().isoformat(),
                           "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"})
    # a rerun of the same (preset, views, weight, downscale, iters) replaces the old run
    key = lambda r: (r["preset"], r["views"], r["weight"], r["downscale"], r["iters"])  # noqa: E731
    fresh = {key(r) for r in done}
    store["runs"] = [r for r in store["runs"] if key(r) not in fresh] + done
    store_file.write_text(json.dumps(store, indent=1))
    write_outputs(store)


if __name__ == "__main__":
    main()
