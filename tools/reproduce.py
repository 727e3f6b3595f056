"""Reproduce the source paper's tables at CPU scale and write what was measured.

    python tools/reproduce.py --budget-minutes 10 --chairs out/demo/chairs --real-chairs out/real_chairs/chairs_32 \
        --chair-features out/chair_features.pt --samples --out bench/results/reproduce

On the procedural chair collection (the demo's: 128 chairs x 12 views, 64 px renders, trained at the
presets' 32 px), optionally on a collection of real CAD chairs (``--real-chairs``, prepared by
``bench/real_chairs.py``), and on one scene (Figure 6: the shared NeRF-Synthetic lego when present):

* Table 1 analogue: ANeRF (the demo's tri-plane preset and the GRAF-like MLP) vs the paper's
  baselines -- the 2D GAN (Mescheder et al. 2018 ResNet + R1), Platonic GAN and HoloGAN (their
  CPU-size presets) -- same data, resolution and wall-clock budget: FID / KID / MMD / precision /
  recall in the offline ``random-conv`` feature space (and FID / KID / precision / recall in the
  ``chairs`` space with ``--chair-features``, Inception FID with ``--inception-weights``), silhouette
  metrics, 3D consistency and the shape metrics COV / MMD / 1-NNA (null for models without opacity /
  depth: the 2D GAN and HoloGAN), with the data's own scores beside them (two object-disjoint halves);
* Table 2 analogue: time per epoch (one pass over the real images at the run's batch size)
  and peak memory of each;
* Table 3 analogue (procedural chairs): ANeRF without positional encoding, without latent
  conditioning, without adversarial training (reconstruction at the real poses);
* Figure 6 analogue: supervised NeRF (``anerf fit``'s default preset unless ``--nerf-preset``) with and
  without adversarial regularisation (``--adversarial-weight W``): test MSE / PSNR per evaluation and
  the iterations to reach ``--mse-target``.

Every run is its own ``anerf`` process (peak memory per run), one after the other; GAN runs train
without the in-training evaluation (``--eval-every 0``: the peak memory and the clock are the
training's) and are evaluated afterwards by ``anerf eval`` in a process of their own. Tables
(markdown + CSV) and plots go to ``--out``, each headed with the machine, the command, the
budget and the feature space; ``README.md`` there holds them all. Work folders (datasets,
runs) go to ``--work`` and are reused: a rerun resumes or skips finished runs. With ``--only``,
rows of the previous ``results.json`` that were not rerun are kept (each row names its date and
budget); the real chairs' rows are ``NAME@real``.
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
    "platonicgan": ("Platonic GAN (chairs-tiny-platonicgan)", ["--preset", "chairs-tiny-platonicgan"]),
    "hologan": ("HoloGAN (chairs-tiny-hologan)", ["--preset", "chairs-tiny-hologan"]),
    "no-pe": ("ANeRF without positional encoding", ["--preset", "chairs-tiny-mlp", "--no-positional-encoding"]),
    "no-latent": ("ANeRF without latent conditioning", ["--preset", "chairs-tiny-mlp", "--no-latent"]),
    "no-adversarial": ("ANeRF without adversarial training", ["--preset", "chairs-tiny-mlp", "--no-adversarial"]),
    "anerf-bf16": ("ANeRF (chairs-tiny-mlp), bf16 autocast of the field",
                   ["--preset", "chairs-tiny-mlp", "--precision", "bf16"]),
}
PRECISION_RUNS = ("anerf", "anerf-bf16")
#: the rows of Tables 1 and 2, in this order (ANeRF's two generators first, then the paper's baselines)
TABLE1_RUNS = ("anerf-triplane", "anerf", "gan2d", "platonicgan", "hologan")
BASELINES = ("gan2d", "platonicgan", "hologan")  # the precision trade, same budget (issue: --precision defaults)
MSE_TARGET = 6e-3  # Figure 6's target of the rows measured before --mse-target (the rendered chair)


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
            f"- command: `python tools/reproduce.py {args.command}`\n"
            f"- budget: {args.budget_minutes:g} min of training per run (evaluation excluded); with --only, rows "
            f"kept from an earlier call name their own date and budget\n"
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


def _eval_report(run: Path, chairs: Path, args: argparse.Namespace, log: Path, features: str = "random-conv",
                 weights: str | None = None) -> dict:
    report = run / f"eval_{features}.json"
    if not report.is_file():
        extra = [] if weights is None else ["--feature-weights", weights]
        _anerf("eval", str(run), "--real", str(chairs), "--n", str(args.eval_n), "--features", features, *extra,
               "--json", str(report), log=log)
    return json.loads(report.read_text())


def _procedural_chairs(args: argparse.Namespace, work: Path) -> Path:
    """``--chairs``, else the demo's collection (128 procedural chairs x 12 views at 64 px) made once in ``WORK/chairs``."""
    from anerf.data.prepare_collection import prepare_demo_chairs

    return Path(args.chairs) if args.chairs else prepare_demo_chairs(work / "chairs")


def collection_rows(args: argparse.Namespace) -> list[tuple[str, Path, Path]]:
    """``(collection label, data, work folder)`` of every collection the GAN tables are measured on."""
    work = args.work
    out = [("procedural", _procedural_chairs(args, work), work)]
    if args.real_chairs:
        out.append(("real", Path(args.real_chairs), work / "real"))
    return out


def row_name(name: str, collection: str) -> str:
    """A row's key in ``results.json``: the run's name, ``NAME@real`` on the real chairs."""
    return name if collection == "procedural" else f"{name}@{collection}"


def base_name(row: str) -> str:
    return row.split("@", 1)[0]


def reference_row(collection: str, data: Path, work: Path, args: argparse.Namespace, rows: list[dict]) -> dict:
    """What the collection itself scores (bench/gan_quality.py's yardstick): two object-disjoint halves against
    each other in both feature spaces, the real chairs' own silhouette coverage and 3D consistency, and the
    shape metrics of two halves of the real meshes (every run's evaluation draws the same halves)."""
    from gan_quality import feature_reference, real_reference

    feats = feature_reference(data, work, args.eval_n, Path(args.chair_features) if args.chair_features else None)
    real = real_reference(data, work, args.eval_n)
    shaped = next((r for r in rows if r.get("shape_real_cov") is not None), {})
    return {"name": row_name("real", collection), "collection": collection, "date": str(datetime.date.today()),
            "what": f"the {collection} chairs themselves ({feats['feature_reference']})", "reference": True,
            "fid": feats["fid"], "kid": feats["kid"], "precision": feats["precision"], "recall": feats["recall"],
            "chairs_fid": feats.get("fid_chairs"), "chairs_kid": feats.get("kid_chairs"),
            "chairs_precision": feats.get("precision_chairs"), "chairs_recall": feats.get("recall_chairs"),
            "sil_coverage": real["coverage"], "consistency_psnr": real["consistency_psnr"],
            "shape_cov": shaped.get("shape_real_cov"), "shape_mmd": shaped.get("shape_real_mmd"),
            "shape_nna": shaped.get("shape_real_nna")}


def gan_experiments(args: argparse.Namespace) -> list[dict]:
    rows = []
    for collection, chairs, work in collection_rows(args):
        rows += _gan_rows(args, collection, chairs, work)
    return rows


def _gan_rows(args: argparse.Namespace, collection: str, chairs: Path, work: Path) -> list[dict]:
    from anerf.data.collections import load_collection

    n_images = len(load_collection(chairs, 32))
    rows = []
    names = GAN_RUNS if collection == "procedural" else TABLE1_RUNS  # ablations and precision: procedural only
    for name in names:
        key = row_name(name, collection)
        if args.only is not None and key not in args.only:
            continue
        what, extra = GAN_RUNS[name]
        run = work / "runs" / name
        log = work / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        print(f"[reproduce] train {key} ({args.budget_minutes:g} min)", flush=True)
        _anerf("train", str(chairs), "--out", str(run), "--minutes",
               str(args.budget_minutes), "--eval-every", "0", "--quiet", *extra, log=log)
        rec = _eval_report(run, chairs, args, log)
        rec_c = (_eval_report(run, chairs, args, log, "chairs", args.chair_features) if args.chair_features else {})
        if args.samples:  # anerf sample's pictures; the small PNGs are copied next to the tables
            import shutil

            pics = work / "samples" / name
            if not (pics / "summary.json").is_file():
                _anerf("sample", str(run), "--n", "16", "--frames", "12", "--out", str(pics), log=log)
            (args.out / "samples").mkdir(parents=True, exist_ok=True)
            for pic in ("identities", "depth", "orbit_strip", "real_poses"):
                if (pics / f"{pic}.png").is_file():
                    stem = name if collection == "procedural" else f"{collection}_{name}"
                    shutil.copyfile(pics / f"{pic}.png", args.out / "samples" / f"{stem}_{pic}.png")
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
        sil = rec.get("silhouette") or {}
        shape = rec.get("shape") or {}
        gate = [r["d_updated"] for r in train if "d_updated" in r]
        rows.append({"name": key, "collection": collection, "what": what, "date": str(datetime.date.today()),
                     "budget_minutes": args.budget_minutes, "steps": train[-1]["step"], "s_per_it": s_it,
                     "epoch_s": s_it * n_images / cfg["batch_size"], "peak_mb": max(r["peak_memory_mb"] for r in train),
                     "fid": rec["fid"], "kid": rec["kid_mean"], "kid_std": rec["kid_std"], "mmd": rec["mmd"],
                     "precision": rec["precision"], "recall": rec["recall"],
                     "inception_fid": rec.get("inception_fid"), "consistency_psnr": cons.get("psnr"),
                     "consistency_valid": cons.get("valid_fraction"), "kid_step0": kid_curve[0][1] if kid_curve else None,
                     "chairs_fid": rec_c.get("fid"), "chairs_kid": rec_c.get("kid_mean"),
                     "chairs_precision": rec_c.get("precision"), "chairs_recall": rec_c.get("recall"),
                     "sil_fake_nn_iou": sil.get("fake_nn_iou"),
                     "sil_semi": sil.get("fake_semi_transparent"), "sil_coverage": sil.get("coverage"),
                     "shape_cov": shape.get("cov"), "shape_mmd": shape.get("mmd"), "shape_nna": shape.get("nna"),
                     "shape_real_cov": shape.get("real_cov"), "shape_real_mmd": shape.get("real_mmd"),
                     "shape_real_nna": shape.get("real_nna"),
                     "d_update_fraction": sum(gate) / len(gate) if gate else None,
                     "final_d_real": train[-1].get("d_real"), "final_d_fake": train[-1].get("d_fake"),
                     "kid_curve": kid_curve, "n_images": n_images, "batch": cfg["batch_size"]})
    if any(base_name(r["name"]) in TABLE1_RUNS for r in rows):
        rows.append(reference_row(collection, chairs, work, args, rows))
    return rows


def _default_scene() -> Path | None:
    """The real NeRF-Synthetic lego of the shared data (``ANERF_SHARED_DATA`` may point elsewhere), if present."""
    shared = Path(os.environ.get("ANERF_SHARED_DATA", ROOT.parent / "shared" / "data"))
    lego = shared / "nerf_synthetic_lego_200"
    return lego if (lego / "transforms_train.json").is_file() else None


def nerf_experiments(args: argparse.Namespace, work: Path) -> list[dict]:
    if args.nerf_data:
        data = Path(args.nerf_data)
    elif _default_scene() is not None:
        data = _default_scene()
    else:  # no shared data: the trade-off benchmark's rendered chair
        from fit_tradeoff import make_dataset

        data = make_dataset(work)
    args.nerf_scene = str(data)
    preset = [] if args.nerf_preset is None else ["--preset", args.nerf_preset]
    rows = []
    for name, weight in (("nerf", None), ("nerf-adv", args.adversarial_weight)):
        run = work / "fit" / name
        log = work / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        print(f"[reproduce] fit {name} ({args.budget_minutes:g} min)", flush=True)
        extra = [] if weight is None else ["--adversarial-weight", str(weight)]
        _anerf("fit", str(data), *preset, "--out", str(run), "--minutes", str(args.budget_minutes),
               "--eval-every", str(args.nerf_eval_every), "--eval-views", str(args.nerf_eval_views), "--quiet",
               *extra, log=log)
        recs = [r for r in _records(run) if "test_psnr" in r]
        curve = [(r["step"], r["seconds"], 10 ** (-r["test_psnr"] / 10), r["test_psnr"]) for r in recs]
        reach = next((c for c in curve if c[2] <= args.mse_target), None)
        cfg = json.loads((run / "config.json").read_text())["config"]
        what = f"{cfg.get('preset', 'default')} preset" + ("" if weight is None else f" + adversarial weight {weight}")
        rows.append({"name": name, "what": what, "scene": data.name, "steps": curve[-1][0],
                     "final_psnr": curve[-1][3], "final_mse": curve[-1][2], "mse_target": args.mse_target,
                     "iters_to_target": reach[0] if reach else None, "seconds_to_target": reach[1] if reach else None,
                     "curve": curve, "date": str(datetime.date.today()), "budget_minutes": args.budget_minutes})
    return rows


def _plots(out: Path, gan_rows: list[dict], nerf_rows: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    curves = [r for r in gan_rows if r.get("kid_curve")]  # runs trained with in-training evaluation only
    if curves:
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in curves:
            if r["kid_curve"]:
                s, k = zip(*r["kid_curve"])
                ax.plot(s, k, marker=".", label=f"{r['name']} ({r.get('date')})")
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
        axes[0].axhline(nerf_rows[0].get("mse_target", MSE_TARGET), color="gray", ls="--", lw=1)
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


def _claims(main_rows: list[dict]) -> list[str]:
    """The paper's three claims (FID, time per epoch, memory) computed from one collection's Table 1 / 2 rows."""
    def lower(a: float, b: float) -> str:
        """``a`` relative to ``b`` as 'x % lower' or 'x % higher'."""
        return f"{abs(100 * (1 - a / b)):.0f} % {'lower' if a <= b else 'higher'}"

    baselines = [r for r in main_rows if base_name(r["name"]) in BASELINES]
    best = min(baselines, key=lambda r: r["fid"], default=None)
    lines = []
    for r in (x for x in main_rows if base_name(x["name"]) in ("anerf-triplane", "anerf")):
        if best is not None:
            lines.append(f"- {r['name']}: FID {r['fid']:.3f}, {lower(r['fid'], best['fid'])} than the best baseline "
                         f"({best['name']}, {best['fid']:.3f})")
        with_chairs = [x for x in baselines if x.get("chairs_fid") is not None]
        if with_chairs and r.get("chairs_fid") is not None:
            bc = min(with_chairs, key=lambda x: x["chairs_fid"])
            lines.append(f"  - in the chairs feature space: FID {r['chairs_fid']:.1f}, "
                         f"{lower(r['chairs_fid'], bc['chairs_fid'])} than the best baseline there "
                         f"({bc['name']}, {bc['chairs_fid']:.1f})")
        for bl in baselines:
            ratio = bl["epoch_s"] / r["epoch_s"]
            speed = f"{ratio:.2f}x faster" if ratio >= 1 else f"{1 / ratio:.2f}x slower"
            lines.append(f"  - vs {bl['name']}: {speed} per epoch ({r['epoch_s']:.1f} vs {bl['epoch_s']:.1f} s), "
                         f"peak memory {lower(r['peak_mb'], bl['peak_mb'])} ({r['peak_mb']:.0f} vs "
                         f"{bl['peak_mb']:.0f} MB)")
    return lines


def _keep_previous(args: argparse.Namespace, gan_rows: list[dict], nerf_rows: list[dict]) -> tuple[list, list]:
    """With ``--only``: the rows of the previous ``results.json`` this call did not rerun, kept beside the new."""
    previous = args.out / "results.json"
    if not previous.is_file():
        return gan_rows, nerf_rows
    old = json.loads(previous.read_text())
    if args.tables_only:  # the header names the call that measured the newest rows
        args.command = old.get("command", args.command)
        args.threads = old.get("threads", args.threads)
        args.budget_minutes = old.get("budget_minutes") or args.budget_minutes
    date, budget = old.get("date"), old.get("budget_minutes")
    md = args.out / "results.md"
    if date is None and md.is_file():  # files written before rows carried their date: the header's
        import re

        text = md.read_text()
        found_date, found_budget = re.search(r"date: ([0-9-]+)", text), re.search(r"budget: ([0-9.]+) min", text)
        date = found_date.group(1) if found_date else None
        budget = float(found_budget.group(1)) if found_budget else None
    for r in old.get("gan", []):
        r.setdefault("date", date)
        r.setdefault("budget_minutes", budget)
        r.setdefault("collection", "procedural")
    done = {r["name"] for r in gan_rows}
    # a replaced row stays (marked superseded) when rows of its own call remain: Tables 3 and the precision
    # table compare rows of one call, never a new row with old ones
    old_dates = {r["date"] for r in old.get("gan", []) if r["name"] not in done}
    kept = [r for r in old.get("gan", []) if r["name"] not in done or r.get("date") in old_dates]
    for r in kept:
        if r["name"] in done:
            r["superseded"] = True
    if "nerf" not in args.only:
        nerf_rows = old.get("nerf", [])
        args.nerf_scene = old.get("nerf_scene", args.nerf_scene)
    for r in nerf_rows:
        r.setdefault("date", date)
        r.setdefault("budget_minutes", budget)
    return kept + gan_rows, nerf_rows


def _order(r: dict) -> tuple:
    base = base_name(r["name"])
    return (r.get("collection", "procedural") != "procedural",
            list(GAN_RUNS).index(base) if base in GAN_RUNS else len(GAN_RUNS), bool(r.get("superseded")))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget-minutes", type=float, default=10.0, help="training minutes per run")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "reproduce")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "reproduce", help="datasets and runs")
    p.add_argument("--inception-weights", default=None, help="pt_inception-2015-12-05-6726825d.pth for Inception FID")
    p.add_argument("--eval-n", type=int, default=256, help="samples per generative evaluation")
    p.add_argument("--adversarial-weight", type=float, default=0.01, help="weight of the GAN loss in NeRF fitting")
    p.add_argument("--nerf-data", default=None,
                   help="Figure 6's scene (default: the shared lego, ../shared/data/nerf_synthetic_lego_200; without "
                        "the shared data, the trade-off benchmark's rendered chair)")
    p.add_argument("--nerf-preset", default=None, help="anerf fit preset of Figure 6 (default: anerf fit's own)")
    p.add_argument("--nerf-eval-every", type=int, default=250, help="test evaluation interval of the NeRF runs")
    p.add_argument("--nerf-eval-views", type=int, default=8, help="test views of each NeRF evaluation")
    p.add_argument("--mse-target", type=float, default=1e-3, help="Figure 6: the test MSE whose first reach is timed")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads per run")
    p.add_argument("--only", nargs="*", default=None,
                   help="subset of runs: " + " ".join([*GAN_RUNS, "nerf"]) + "; NAME@real on --real-chairs")
    p.add_argument("--chairs", default=None,
                   help="an already prepared chair collection to reuse (e.g. out/demo/chairs; same options)")
    p.add_argument("--real-chairs", default=None,
                   help="a prepared collection of real CAD chairs (bench/real_chairs.py's WORK/chairs_32): Tables 1 "
                        "and 2 are measured on it as well")
    p.add_argument("--chair-features", default=None,
                   help="weights of the chairs feature space (anerf make-chair-features): FID / KID / precision / "
                        "recall there too")
    p.add_argument("--tables-only", action="store_true",
                   help="no runs: rewrite the tables of OUT/results.json with this version of the tool")
    p.add_argument("--samples", action="store_true",
                   help="anerf sample each GAN run; identities / depth / orbit strip / real-pose PNGs to OUT/samples")
    args = p.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    args.nerf_scene = None

    args.command = " ".join(sys.argv[1:] if argv is None else argv)
    if args.tables_only:
        args.only = []
    wants_gan = args.only is None or any(base_name(n) in GAN_RUNS for n in args.only)
    gan_rows = gan_experiments(args) if wants_gan else []
    nerf_rows = nerf_experiments(args, args.work) if args.only is None or "nerf" in args.only else []
    if args.only is not None:
        gan_rows, nerf_rows = _keep_previous(args, gan_rows, nerf_rows)
    gan_rows.sort(key=_order)
    features = "random-conv (fixed-seed random network; not comparable with published FIDs)" + (
        "; chairs (anerf make-chair-features weights)" if any(r.get("chairs_fid") is not None for r in gan_rows)
        else "") + ("; Inception FID with the given weights" if args.inception_weights else "")
    parts = [f"# Reproduction of the paper's tables at CPU scale\n\n{_header(args, features)}"]
    current = [r for r in gan_rows if not r.get("superseded")]

    def same_call(names: tuple[str, ...], anchor: str) -> list[dict]:
        """Rows ``names`` measured in the call that measured ``anchor`` (its date), else the current ones."""
        date = next((r["date"] for r in gan_rows if r["name"] == anchor and not r.get("superseded")), None)
        rows = [r for r in gan_rows if r["name"] in names and r.get("date") == date] if date else []
        return rows or [r for r in current if r["name"] in names]

    abl_rows = same_call(("anerf", "no-pe", "no-latent", "no-adversarial"), "no-pe")
    prec_rows = same_call(PRECISION_RUNS, "anerf-bf16")
    cols_metrics = [("name", "run", "s"), ("date", "measured", "s"), ("budget_minutes", "budget (min)", "g"),
                    ("steps", "iterations", "d"), ("fid", "FID", ".3f"),
                    ("kid", "KID", ".4f"), ("kid_std", "KID std", ".4f"), ("mmd", "MMD", ".4f"),
                    ("precision", "precision", ".3f"), ("recall", "recall", ".3f"),
                    ("inception_fid", "Inception FID", ".2f"), ("consistency_psnr", "3D consistency PSNR (dB)", ".2f"),
                    ("consistency_valid", "consistency valid fraction", ".3f")]
    cols_table1 = [*cols_metrics, ("chairs_fid", "FID (chairs features)", ".2f"), ("chairs_kid", "KID (chairs)", ".4f"),
                   ("chairs_precision", "precision (chairs)", ".2f"), ("chairs_recall", "recall (chairs)", ".2f"),
                   ("sil_fake_nn_iou", "silhouette IoU to nearest real", ".3f"),
                   ("sil_semi", "semi-transparent fraction", ".3f"), ("sil_coverage", "silhouette coverage", ".3f"),
                   ("shape_cov", "shape COV", ".2f"), ("shape_mmd", "shape MMD-CD", ".5f"),
                   ("shape_nna", "shape 1-NNA", ".2f")]
    cols_table2 = [("name", "run", "s"), ("date", "measured", "s"), ("budget_minutes", "budget (min)", "g"),
                   ("n_images", "images", "d"), ("batch", "batch", "d"),
                   ("s_per_it", "s / iteration (median)", ".3f"), ("epoch_s", "s / epoch", ".1f"),
                   ("peak_mb", "peak memory (MB, process RSS)", ".0f")]
    collections = sorted({r.get("collection", "procedural") for r in current}, key=lambda c: c != "procedural")
    all_main = []
    for collection in collections:
        rows = [r for r in current if r.get("collection", "procedural") == collection]
        main_rows = sorted((r for r in rows if base_name(r["name"]) in TABLE1_RUNS),
                           key=lambda r: TABLE1_RUNS.index(base_name(r["name"])))
        if not main_rows:
            continue
        all_main += main_rows
        ref = [r for r in rows if r.get("reference")]
        suffix = "" if collection == "procedural" else f"_{collection}"
        parts.append(f"## Table 1 analogue: ANeRF vs the baselines ({collection} chairs, 32 px)\n\n"
                     + _write_table(args.out / f"table1{suffix}.csv", main_rows + ref, cols_table1)
                     + ("\n\nThe last row is the data's own score: two object-disjoint halves against each other in "
                        "the feature spaces, the real chairs' silhouette coverage with as many samples, the 3D "
                        "consistency of their meshes' renders, and two halves of the real meshes." if ref else ""))
        parts.append(f"## The paper's claims on the {collection} chairs, from Tables 1 and 2\n\n"
                     "Paper: FID 57 % lower than the best baseline on chairs; 2.0-2.6x faster per epoch; 43 % less "
                     "memory.\n\n" + "\n".join(_claims(main_rows)))
    if all_main:
        parts.append("## Table 2 analogue: time per epoch and peak memory\n\n"
                     + _write_table(args.out / "table2.csv", all_main, cols_table2))
    if abl_rows:
        parts.append("## Table 3 analogue: ablations of ANeRF\n\n"
                     + _write_table(args.out / "table3.csv", abl_rows, [("what", "variant", "s"), *cols_table1[1:]]))
    if len(prec_rows) == 2:
        parts.append("## Precision: fp32 vs bf16 autocast of the field, same budget\n\n" + _write_table(
            args.out / "precision.csv", prec_rows,
            [("what", "run", "s"), ("date", "measured", "s"), ("steps", "iterations", "d"),
             ("s_per_it", "s / iteration (median)", ".3f"),
             ("peak_mb", "peak memory (MB)", ".0f"), ("fid", "FID", ".3f"), ("kid", "KID", ".4f"),
             ("kid_std", "KID std", ".4f"), ("consistency_psnr", "3D consistency PSNR (dB)", ".2f")]))
    if nerf_rows:
        target = nerf_rows[0].get("mse_target", MSE_TARGET)
        scene = nerf_rows[0].get("scene") or args.nerf_scene or "the trade-off benchmark's chair"
        parts.append(f"## Figure 6 analogue: NeRF with and without adversarial regularisation ({scene})\n\n"
                     + _write_table(args.out / "figure6.csv", nerf_rows,
                                    [("what", "run", "s"), ("date", "measured", "s"), ("steps", "iterations", "d"),
                                     ("final_mse", "final test MSE", ".2e"),
                                     ("final_psnr", "final test PSNR (dB)", ".2f"),
                                     ("iters_to_target", f"iterations to MSE {target:g}", "d"),
                                     ("seconds_to_target", f"seconds to MSE {target:g}", ".1f")]))
    for name in _plots(args.out, [r for r in gan_rows if not r.get("reference")], nerf_rows):
        parts.append(f"![{name}]({name})")
    (args.out / "results.md").write_text("\n\n".join(parts) + "\n")
    (args.out / "results.json").write_text(json.dumps({
        "gan": gan_rows, "nerf": nerf_rows, "date": str(datetime.date.today()), "budget_minutes": args.budget_minutes,
        "command": args.command, "threads": args.threads, "nerf_scene": args.nerf_scene}, indent=2))
    print(f"[reproduce] tables -> {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
