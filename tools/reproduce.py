"""Reproduce the source paper's tables at CPU scale and write what was measured.

    python tools/reproduce.py --budget-minutes 4 --out bench/results/reproduce

On the procedural chair collection (the demo's: 128 chairs x 12 views, 64 px renders, trained
at the ``chairs-tiny`` presets' 32 px) and on one rendered scene (the trade-off benchmark's
chair, 64 px, 100 / 20 views):

* Table 1 analogue: ANeRF vs the 2D GAN (Mescheder et al. 2018 ResNet + R1), same data,
  resolution, batch and wall-clock budget: FID / KID / MMD / precision / recall in the offline
  ``random-conv`` feature space (and Inception FID when ``--inception-weights`` is given), and
  3D consistency (ANeRF only);
* Table 2 analogue: time per epoch (one pass over the real images at the run's batch size)
  and peak memory of both;
* Table 3 analogue: ANeRF without positional encoding, without latent conditioning, without
  adversarial training (reconstruction at the real poses);
* Figure 6 analogue: supervised NeRF (``fast`` preset) with and without adversarial
  regularisation (``anerf fit --adversarial-weight W``): test MSE / PSNR per iteration and
  the iterations to reach MSE 6e-3.

Every run is its own ``anerf`` process (peak memory per run), one after the other. Tables
(markdown + CSV) and plots go to ``--out``, each headed with the machine, the command, the
budget and the feature space; ``README.md`` there holds them all. Work folders (datasets,
runs) go to ``--work`` and are reused: a rerun resumes or skips finished runs.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

# name -> (what, extra anerf-train arguments). The committed tables were measured with the GRAF-like
# MLP (then called chairs-tiny, now chairs-tiny-mlp); the tri-plane demo preset is the row "anerf-triplane".
GAN_RUNS = {
    "anerf": ("ANeRF, GRAF-like MLP (chairs-tiny-mlp)", ["--preset", "chairs-tiny-mlp"]),
    "anerf-triplane": ("ANeRF, tri-planes (chairs-tiny, the demo's)", ["--preset", "chairs-tiny"]),
    "gan2d": ("2D GAN (ResNet, R1)", ["--preset", "chairs-tiny-mlp", "--model", "gan2d"]),
    "no-pe": ("ANeRF without positional encoding", ["--preset", "chairs-tiny-mlp", "--no-positional-encoding"]),
    "no-latent": ("ANeRF without latent conditioning", ["--preset", "chairs-tiny-mlp", "--no-latent"]),
    "no-adversarial": ("ANeRF without adversarial training", ["--preset", "chairs-tiny-mlp", "--no-adversarial"]),
    "anerf-bf16": ("ANeRF (chairs-tiny-mlp), bf16 autocast of the field",
                   ["--preset", "chairs-tiny-mlp", "--precision", "bf16"]),
}
PRECISION_RUNS = ("anerf", "anerf-bf16")  # the precision trade, same budget (issue: --precision defaults)
MSE_TARGET = 6e-3


def _anerf(*args: str, log: Path | None = None) -> None:
    cmd = [sys.executable, "-m", "anerf.cli", *args]
    with (open(log, "a") if log else open(os.devnull, "w")) as fh:
        res = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {res.returncode}); see {log}")


def _records(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def _median(values: list[float]) -> float:
    v = sorted(values)
    return v[len(v) // 2] if v else math.nan


def _header(args: argparse.Namespace, features: str) -> str:
    return (f"- date: {datetime.date.today()}; machine: {platform.machine()}, {os.cpu_count()} cores, "
            f"{'CUDA' if _has_cuda() else 'CPU only'}; torch threads per run: {args.threads}\n"
            f"- command: `python tools/reproduce.py --budget-minutes {args.budget_minutes:g} --out {args.out}`\n"
            f"- budget: {args.budget_minutes:g} min of training per run (evaluation excluded)\n"
            f"- feature space: {features}\n")


def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def _write_table(path: Path, rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """CSV at ``path`` and the markdown table as a string; columns are (key, header, format)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([c[0] for c in columns])
        for r in rows:
            w.writerow([r.get(c[0]) for c in columns])
    lines = ["| " + " | ".join(c[1] for c in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        cells = []
        for key, _, fmt in columns:
            v = r.get(key)
            cells.append("n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def gan_experiments(args: argparse.Namespace, work: Path) -> list[dict]:
    from anerf.data.prepare import PrepareOptions, prepare_collection, procedural_sources

    chairs = work / "chairs"
    prepare_collection(procedural_sources(128), chairs,
                       PrepareOptions(views=12, resolution=64, sampler="chairs3d",
                                      sampler_options={"radius": 2.5, "mode": "continuous"}),
                       workers=2, show_progress=False)
    from anerf.data.collections import load_collection

    n_images = len(load_collection(chairs, 32))
    rows = []
    for name, (what, extra) in GAN_RUNS.items():
        if args.only and name not in args.only:
            continue
        run = work / "runs" / name
        log = work / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        print(f"[reproduce] train {name} ({args.budget_minutes:g} min)", flush=True)
        _anerf("train", str(chairs), "--out", str(run), "--minutes",
               str(args.budget_minutes), "--quiet", *extra, log=log)
        report = run / "eval_random-conv.json"
        if not report.is_file():
            _anerf("eval", str(run), "--real", str(chairs), "--n", str(args.eval_n), "--json", str(report), log=log)
        rec = json.loads(report.read_text())
        if args.inception_weights:
            inc = run / "eval_inception.json"
            if not inc.is_file():
                _anerf("eval", str(run), "--real", str(chairs), "--n", str(args.eval_n), "--features", "inception",
                       "--inception-weights", args.inception_weights, "--json", str(inc), log=log)
            rec["inception_fid"] = json.loads(inc.read_text())["fid"]
        recs = _records(run)
        train = [r for r in recs if "s_per_it" in r]
        cfg = json.loads((run / "config.json").read_text())["config"]
        s_it = _median([r["s_per_it"] for r in train])
        kid_curve = [(r["seconds"], r["kid"]) for r in recs if "kid" in r]
        cons = rec.get("consistency") or {}
        rows.append({"name": name, "what": what, "steps": train[-1]["step"], "s_per_it": s_it,
                     "epoch_s": s_it * n_images / cfg["batch_size"], "peak_mb": max(r["peak_memory_mb"] for r in train),
                     "fid": rec["fid"], "kid": rec["kid_mean"], "kid_std": rec["kid_std"], "mmd": rec["mmd"],
                     "precision": rec["precision"], "recall": rec["recall"],
                     "inception_fid": rec.get("inception_fid"), "consistency_psnr": cons.get("psnr"),
                     "consistency_valid": cons.get("valid_fraction"), "kid_step0": kid_curve[0][1] if kid_curve else None,
                     "kid_curve": kid_curve, "n_images": n_images, "batch": cfg["batch_size"]})
    return rows


def nerf_experiments(args: argparse.Namespace, work: Path) -> list[dict]:
    from fit_tradeoff import make_dataset

    data = make_dataset(work)
    rows = []
    for name, weight in (("nerf", None), ("nerf-adv", args.adversarial_weight)):
        run = work / "fit" / name
        log = work / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        print(f"[reproduce] fit {name} ({args.budget_minutes:g} min)", flush=True)
        extra = [] if weight is None else ["--adversarial-weight", str(weight)]
        _anerf("fit", str(data), "--preset", "fast", "--out", str(run), "--minutes", str(args.budget_minutes),
               "--eval-every", str(args.nerf_eval_every), "--eval-views", "20", "--quiet", *extra, log=log)
        recs = [r for r in _records(run) if "test_psnr" in r]
        curve = [(r["step"], r["seconds"], 10 ** (-r["test_psnr"] / 10), r["test_psnr"]) for r in recs]
        reach = next((c for c in curve if c[2] <= MSE_TARGET), None)
        rows.append({"name": name, "what": "fast preset" + ("" if weight is None else f" + adversarial weight {weight}"),
                     "steps": curve[-1][0], "final_psnr": curve[-1][3], "final_mse": curve[-1][2],
                     "iters_to_target": reach[0] if reach else None, "seconds_to_target": reach[1] if reach else None,
                     "curve": curve})
    return rows


def _plots(out: Path, gan_rows: list[dict], nerf_rows: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if gan_rows:
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in gan_rows:
            if r["kid_curve"]:
                s, k = zip(*r["kid_curve"])
                ax.plot(s, k, marker=".", label=r["name"])
        ax.set_yscale("log")
        ax.set_xlabel("training seconds")
        ax.set_ylabel("KID (random-conv features)")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "kid_curves.png", dpi=120)
        written.append("kid_curves.png")
    if nerf_rows:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for r in nerf_rows:
            it, _, mse, p = zip(*r["curve"])
            axes[0].plot(it, mse, marker=".", label=r["name"])
            axes[1].plot(it, p, marker=".", label=r["name"])
        axes[0].axhline(MSE_TARGET, color="gray", ls="--", lw=1)
        axes[0].set_yscale("log")
        axes[0].set_xlabel("iteration")
        axes[0].set_ylabel("test MSE")
        axes[1].set_xlabel("iteration")
        axes[1].set_ylabel("test PSNR (dB)")
        for a in axes:
            a.grid(alpha=0.3)
            a.legend()
        fig.tight_layout()
        fig.savefig(out / "nerf_adversarial.png", dpi=120)
        written.append("nerf_adversarial.png")
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget-minutes", type=float, default=4.0, help="training minutes per run")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "reproduce")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "reproduce", help="datasets and runs")
    p.add_argument("--inception-weights", default=None, help="pt_inception-2015-12-05-6726825d.pth for Inception FID")
    p.add_argument("--eval-n", type=int, default=256, help="samples per generative evaluation")
    p.add_argument("--adversarial-weight", type=float, default=0.01, help="weight of the GAN loss in NeRF fitting")
    p.add_argument("--nerf-eval-every", type=int, default=50, help="test evaluation interval of the NeRF runs")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads per run")
    p.add_argument("--only", nargs="*", default=None, help="subset of runs: " + " ".join([*GAN_RUNS, "nerf"]))
    args = p.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)

    gan_rows = gan_experiments(args, args.work) if not args.only or set(args.only) & set(GAN_RUNS) else []
    nerf_rows = nerf_experiments(args, args.work) if not args.only or "nerf" in args.only else []
    features = "random-conv (fixed-seed random network; not comparable with published FIDs)" + (
        "; Inception FID with the given weights" if args.inception_weights else "")
    parts = [f"# Reproduction of the paper's tables at CPU scale\n\n{_header(args, features)}"]
    main_rows = [r for r in gan_rows if r["name"] in ("anerf", "gan2d")]
    abl_rows = [r for r in gan_rows if r["name"] not in ("gan2d", "anerf-bf16")]
    prec_rows = [r for r in gan_rows if r["name"] in PRECISION_RUNS]
    cols_metrics = [("name", "run", "s"), ("steps", "iterations", "d"), ("fid", "FID", ".3f"),
                    ("kid", "KID", ".4f"), ("kid_std", "KID std", ".4f"), ("mmd", "MMD", ".4f"),
                    ("precision", "precision", ".3f"), ("recall", "recall", ".3f"),
                    ("inception_fid", "Inception FID", ".2f"), ("consistency_psnr", "3D consistency PSNR (dB)", ".2f"),
                    ("consistency_valid", "consistency valid fraction", ".3f")]
    if main_rows:
        parts.append("## Table 1 analogue: ANeRF vs 2D GAN (procedural chairs, 32 px)\n\n"
                     + _write_table(args.out / "table1.csv", main_rows, cols_metrics))
        parts.append("## Table 2 analogue: time per epoch and peak memory\n\n" + _write_table(
            args.out / "table2.csv", main_rows,
            [("name", "run", "s"), ("n_images", "images", "d"), ("batch", "batch", "d"),
             ("s_per_it", "s / iteration (median)", ".3f"), ("epoch_s", "s / epoch", ".1f"),
             ("peak_mb", "peak memory (MB, process RSS)", ".0f")]))
    if abl_rows:
        parts.append("## Table 3 analogue: ablations of ANeRF\n\n"
                     + _write_table(args.out / "table3.csv", abl_rows, [("what", "variant", "s"), *cols_metrics[1:]]))
    if len(prec_rows) == 2:
        parts.append("## Precision: fp32 vs bf16 autocast of the field, same budget\n\n" + _write_table(
            args.out / "precision.csv", prec_rows,
            [("what", "run", "s"), ("steps", "iterations", "d"), ("s_per_it", "s / iteration (median)", ".3f"),
             ("peak_mb", "peak memory (MB)", ".0f"), ("fid", "FID", ".3f"), ("kid", "KID", ".4f"),
             ("kid_std", "KID std", ".4f"), ("consistency_psnr", "3D consistency PSNR (dB)", ".2f")]))
    if nerf_rows:
        parts.append("## Figure 6 analogue: NeRF with and without adversarial regularisation\n\n" + _write_table(
            args.out / "figure6.csv", nerf_rows,
            [("what", "run", "s"), ("steps", "iterations", "d"), ("final_mse", "final test MSE", ".2e"),
             ("final_psnr", "final test PSNR (dB)", ".2f"), ("iters_to_target", f"iterations to MSE {MSE_TARGET}", "d"),
             ("seconds_to_target", f"seconds to MSE {MSE_TARGET}", ".1f")]))
    for name in _plots(args.out, gan_rows, nerf_rows):
        parts.append(f"![{name}]({name})")
    (args.out / "results.md").write_text("\n\n".join(parts) + "\n")
    (args.out / "results.json").write_text(json.dumps({"gan": gan_rows, "nerf": nerf_rows}, indent=2))
    print(f"[reproduce] tables -> {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
