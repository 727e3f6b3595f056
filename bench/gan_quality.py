"""Generator quality at a fixed wall-clock budget: the MLP preset against the tri-planes, and each
part of the tri-plane recipe switched off one at a time.

    python bench/gan_quality.py --minutes 10 --data out/demo/chairs --work out/gan_quality_v3 --out bench/results/gan_quality_v3 --ablations ""
    python bench/gan_quality.py --minutes 10 --ablations ref,no-solid-start,...   # the first round's rows
    python bench/gan_quality.py --quick            # a 20-second smoke run of two rows
    python bench/gan_quality.py --minutes 30 --main triplane64 --ablations "" --out bench/results/gan_quality_64
    python bench/gan_quality.py --budgets 1 3 10 30 --main silhouette,mlp --ablations "" --work out/gan_quality_v4
                                                   # the quality-per-minute curve -> bench/results/gan_budget

On the demo's collection (128 procedural chairs x 12 views at 64 px, the 3D Chairs viewpoint
prior; prepared into ``--work`` when missing), every row is its own ``anerf train`` process with
the same budget, then ``anerf eval`` (silhouette metrics, KID / FID / precision / recall in the
``random-conv`` space and, with chair-feature weights, in the ``chairs`` space; 3D consistency;
the shape metrics COV / MMD / 1-NNA by Chamfer distance, the real halves' values in the ``real`` row)
and ``anerf sample`` (identities, depth, real poses). Written to ``--out``:

* ``README.md``: the table (one row per run), the setup, and the pictures of every row;
* ``gan_quality.csv`` / ``.json``: the same numbers; ``curves.png``: KID and silhouette metrics
  against training time (from each run's ``metrics.jsonl``); ``<row>_*.png``: the pictures.

Rows run in groups: ``--main`` rows one at a time with all cores (the demo's setting); the
ablation rows ``--parallel`` at a time with ``--threads`` torch threads each (three 1-thread runs
at once on the 2-core machine, to fit the session), beside a reference (``ref2``; ``ref`` in the
first round), a copy of the full recipe run in the same setting, so each ablation is compared with a reference measured the same way. A rerun
skips finished rows.

``--budgets`` trades minutes for quality: each ``--main`` row trained alone for each budget (its
schedules sized to that budget, so a 3-minute run is not the 3-minute point of a 30-minute one), the
same evaluation, then ``gan_budget.csv`` / ``.json``, ``budget.png`` (each metric against the minutes,
the data's own score dashed) and the identities and meshes of every run in ``README.md``. Runs at the
``--minutes`` budget are the fixed-budget table's own folders, so the two share them.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (description, preset, --set overrides)
#: the recipe the first round's ablations start from: chairs-tiny-rgb (the demo's preset then) with EG3D's blur of
#: D's inputs (2 px, fading over the first third); the benchmark found the run better without it, so it has none now
_BLUR = ["blur_sigma=2.0"]
#: 64 px images seen by D through 32 x 32 patches whose scale reaches [0.5, 1] after 1,000 steps (GRAF's schedule)
_PATCHES_64 = ["resolution=64", "full_frames=false", "patch_size=32", "min_scale=0.5", "max_scale=1.0",
               "scale_anneal=1.0", "num_samples=32"]
ROWS: dict[str, tuple[str, str, list[str]]] = {
    "mlp": ("GRAF-like MLP (chairs-tiny-mlp)", "chairs-tiny-mlp", []),
    "triplane": ("tri-planes, D sees RGB (chairs-tiny-rgb: the demo's until 2026-12-17)", "chairs-tiny-rgb", []),
    "silhouette": ("tri-planes, D sees the silhouette, R1 alone, opacity prior 1.0 (chairs-tiny, the demo's)",
                   "chairs-tiny", []),
    "ref": ("tri-planes with D-input blur (the ablation reference)", "chairs-tiny-rgb", _BLUR),
    "no-solid-start": ("... without the opaque blob start", "chairs-tiny-rgb", _BLUR + ["triplane.solid_start=false"]),
    "patches": ("... 16 x 16 GRAF patches instead of full frames", "chairs-tiny-rgb",
                _BLUR + ["full_frames=false", "patch_size=16", "min_scale=0.5", "max_scale=1.0", "scale_anneal=1.0"]),
    "no-blur": ("... without the blur of D's inputs (= chairs-tiny-rgb)", "chairs-tiny-rgb", []),
    "step-schedules": ("... schedules in steps, not sized to the run (EMA 0.99, noise over 500 steps)",
                       "chairs-tiny-rgb", _BLUR + ["ema_kimg=none", "ema_decay=0.99", "density_noise_fraction=none",
                                               "density_noise_steps=500"]),
    "prior-poses": ("... poses from the sampler, not the data's list", "chairs-tiny-rgb", _BLUR + ["pose_source=prior"]),
    "no-opacity-prior": ("... without the annealed opacity prior", "chairs-tiny-rgb", _BLUR + ["opacity_prior=0"]),
    "no-coverage-prior": ("... without the coverage prior", "chairs-tiny-rgb", _BLUR + ["coverage_prior=0"]),
    "pose-cond-d": ("... plus a pose-conditioned discriminator", "chairs-tiny-rgb", _BLUR + ["d_pose_conditioned=true"]),
    "mbstd": ("... plus a minibatch-std channel in D", "chairs-tiny-rgb", _BLUR + ["disc_minibatch_std=4"]),
    "triplane64": ("tri-planes at 64 px (chairs-tiny recipe, 32 samples, 64 px planes)", "chairs-tiny-rgb",
                   ["resolution=64", "patch_size=64", "num_samples=32"]),
    "silhouette64": ("chairs-tiny at 64 px (32 samples per ray, full 64 px frames)", "chairs-tiny",
                     ["resolution=64", "patch_size=64", "num_samples=32"]),
    "silhouette64-patches": ("chairs-tiny at 64 px through 32 x 32 patches (GRAF / EpiGRAF: the whole image at scale 1 "
                             "for 1,000 steps, then scales in [0.5, 1]), 32 samples per ray", "chairs-tiny", _PATCHES_64),
    "silhouette64-patches-p32": ("... with 32 x 32 tri-planes (the 32 px generator; auto makes them 64 x 64 at 64 px)",
                                 "chairs-tiny", _PATCHES_64 + ["triplane.plane_resolution=32"]),
    "blob-fade": ("... with the blob faded out over the first 20 %", "chairs-tiny-rgb", _BLUR + ["triplane.blob_fade=0.2"]),
    # fourth round (issue 35): chairs-tiny's diversity (coverage, recall, COV), each change on its own
    "r1-1": ("chairs-tiny with R1 weight 1 instead of 10 (StyleGAN2-ADA's gamma heuristic at 32 px is far below 10)",
             "chairs-tiny", ["r1_weight=1.0"]),
    "batch16": ("chairs-tiny with 16 views per step instead of 8", "chairs-tiny", ["batch_size=16"]),
    "r1-30": ("chairs-tiny with R1 weight 30 instead of 10 (r1-1 collapsed: the other direction)", "chairs-tiny",
              ["r1_weight=30.0"]),
    "seed1": ("chairs-tiny with seed 1 (what two seeds of one recipe differ by)", "chairs-tiny", ["seed=1"]),
    "diffaug-t": ("chairs-tiny with DiffAugment translation (1/8 of the side) of D's inputs", "chairs-tiny",
                  ["disc_augment=translation"]),
    "diffaug-tc": ("chairs-tiny with DiffAugment translation and cutout (half the side) of D's inputs", "chairs-tiny",
                   ["disc_augment=translation,cutout"]),
    "mbstd8": ("chairs-tiny with the minibatch-std statistic over groups of 8 (the whole batch) instead of 4",
               "chairs-tiny", ["disc_minibatch_std=8"]),
    "planes64": ("chairs-tiny with 64 x 64 tri-planes at 32 px (EG3D's planes are finer than its renders; thin parts)",
                 "chairs-tiny", ["triplane.plane_resolution=64"]),
    "silhouette-rerun": ("chairs-tiny as it is, trained again beside a later round's rows (the host's speed drifts "
                         "between sessions: the baseline at that round's speed)", "chairs-tiny", []),
    "mode-seeking": ("chairs-tiny with MSGAN's mode-seeking term (weight 1, as the paper): distinct codes must give "
                     "distinct images and silhouettes", "chairs-tiny", ["mode_seeking=1.0"]),
    "mode-seeking-0.1": ("chairs-tiny with the mode-seeking term at weight 0.1 (weight 1 made fog)", "chairs-tiny",
                         ["mode_seeking=0.1"]),
    # 64 px (issue 35). "eval_resolution=R" is not a setting: the row's evaluation and pictures render at R px
    # (anerf eval / sample --resolution), compared with the real images at R (the table has a real row at R)
    "shape128": ("chairs-tiny with a 128-d shape code instead of 64 (a larger latent against the missing variety)",
                 "chairs-tiny", ["shape_dim=128"]),
    "shape128-seed1": ("shape128 with seed 1 (seed1 is chairs-tiny's second seed)", "chairs-tiny",
                       ["shape_dim=128", "seed=1"]),
    # eighth round: the 128-d code's coverage lead, checked again with both seeds of both codes on one host
    "silhouette-rerun2": ("chairs-tiny as it is, trained a third time beside the eighth round's rows", "chairs-tiny",
                          []),
    "seed1-rerun": ("seed1 trained again beside the eighth round's rows", "chairs-tiny", ["seed=1"]),
    "shape128-rerun": ("shape128 trained again beside the eighth round's rows (does its coverage lead hold?)",
                       "chairs-tiny", ["shape_dim=128"]),
    "shape128-seed1-rerun": ("shape128-seed1 trained again beside the eighth round's rows", "chairs-tiny",
                             ["shape_dim=128", "seed=1"]),
    "disc128": ("chairs-tiny with a D of twice the channels (128 to 512 instead of 64 to 256)", "chairs-tiny",
                ["disc_channels=128", "disc_max_channels=512"]),
    "g256": ("chairs-tiny with twice the plane CNN's start channels and mapping width (256 instead of 128)",
             "chairs-tiny", ["triplane.base_channels=256", "triplane.mapping_width=256"]),
    "render64": ("chairs-tiny trained at 32 px, rendered and evaluated at 64 px (no 64 px training at all)",
                 "chairs-tiny", ["eval_resolution=64"]),
    "local64": ("chairs-tiny plus a local D on 32 x 32 patches spanning half the image (64 px pixel density, "
                "disc_local_scale 0.5), evaluated at 64 px", "chairs-tiny", ["disc_local_scale=0.5", "eval_resolution=64"]),
    "local32": ("local64's recipe judged at the resolution it trains at, 32 px (does the local D's finer view help "
                "the 32 px targets?)", "chairs-tiny", ["disc_local_scale=0.5"]),
    "local32-half": ("local32 with the local D on half of each batch's objects (disc_local_fraction 0.5: 1.5x a "
                     "chairs-tiny step instead of 2x, for more iterations in 10 minutes)", "chairs-tiny",
                     ["disc_local_scale=0.5", "disc_local_fraction=0.5"]),
    "local64-late": ("chairs-tiny at 32 px for the first two thirds of the run, then the local D of local64 on "
                     "(disc_local_start 0.67: progressive growth as GRAM-HD / EpiGRAF schedule it), evaluated at 64 px",
                     "chairs-tiny", ["disc_local_scale=0.5", "disc_local_start=0.67", "eval_resolution=64"]),
    "local64-planes64": ("local64 with 64 x 64 tri-planes (the field can hold the detail the local D asks for; "
                         "32 x 32 planes spread an edge over two 64 px pixels)", "chairs-tiny",
                         ["disc_local_scale=0.5", "triplane.plane_resolution=64", "eval_resolution=64"]),
    "local64-late-ramp": ("chairs-tiny at 32 px for the first half of the run, then the local D of local64, its term "
                          "in G's loss faded in over 15 % of the run (disc_local_start 0.5, disc_local_ramp 0.15; "
                          "local64-late's abrupt switch doubled KID), evaluated at 64 px", "chairs-tiny",
                          ["disc_local_scale=0.5", "disc_local_start=0.5", "disc_local_ramp=0.15",
                           "eval_resolution=64"]),
    "local64-planes64-late-ramp": ("the two 64 px leads together: 64 x 64 tri-planes (local64-planes64) under the "
                                   "late local D faded in (local64-late-ramp), evaluated at 64 px", "chairs-tiny",
                                   ["disc_local_scale=0.5", "disc_local_start=0.5", "disc_local_ramp=0.15",
                                    "triplane.plane_resolution=64", "eval_resolution=64"]),
    "local64-planes64-late-ramp-prior": ("local64-planes64-late-ramp with the opacity prior on the local patches "
                                         "too (disc_local_opacity_prior 1: the frames' prior acts at 32 px, and every "
                                         "64 px row's edges were twice as wide as the 64 px masks')", "chairs-tiny",
                                         ["disc_local_scale=0.5", "disc_local_start=0.5", "disc_local_ramp=0.15",
                                          "triplane.plane_resolution=64", "disc_local_opacity_prior=1.0",
                                          "eval_resolution=64"]),
    "silhouette64-chunk2": ("chairs-tiny at 64 px full frames (32 samples), rendered 2 images at a time "
                            "(train_chunk_images: -40 % a step on this CPU)", "chairs-tiny",
                            ["resolution=64", "patch_size=64", "num_samples=32", "train_chunk_images=2"]),
    # second round (He init of the plane CNN in every row): the new parts of chairs-tiny-rgb switched off
    "ref2": ("tri-planes, chairs-tiny-rgb as it is (reference of the second round)", "chairs-tiny-rgb", []),
    "unbounded-planes": ("... planes without tanh (features grow unbounded)", "chairs-tiny-rgb",
                         ["triplane.bounded_planes=false"]),
    "no-mbstd": ("... without the minibatch-std channel in D", "chairs-tiny-rgb", ["disc_minibatch_std=0"]),
    "blob045": ("... with a smaller initial blob (radius 0.45 box units instead of 0.6)", "chairs-tiny-rgb",
                ["triplane.blob_radius=0.45"]),
    "lr2e-4": ("... with the first round's learning rates (2e-4 for G and D)", "chairs-tiny-rgb",
               ["lr_g=2e-4", "lr_d=2e-4"]),
}
MAIN_ROWS = ["mlp", "triplane", "silhouette"]
#: the first round's ablations (before the He init and the bounded planes): rows ref .. pose-cond-d
FIRST_ROUND_ROWS = ["ref", "no-solid-start", "patches", "no-blur", "step-schedules", "prior-poses", "no-opacity-prior",
                    "no-coverage-prior", "pose-cond-d"]
ABLATION_ROWS = ["ref2", "unbounded-planes", "no-mbstd", "lr2e-4"]
SIL_KEYS = ("fake_semi_transparent", "real_semi_transparent", "fake_nn_iou", "real_nn_iou", "coverage")
#: the "shape" report of anerf eval (COV / MMD / 1-NNA by Chamfer distance, and the real halves' values)
SHAPE_KEYS = ("cov", "mmd", "nna", "mmd_extra", "mmd_missing", "real_cov", "real_mmd", "real_nna", "n_generated", "n_real", "seconds")


def _anerf(args: list[str], log: Path, threads: int | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
        env["MKL_NUM_THREADS"] = str(threads)
    fh = open(log, "a")
    return subprocess.Popen([sys.executable, "-m", "anerf.cli", *args], stdout=fh, stderr=subprocess.STDOUT,
                            cwd=ROOT, env=env)


def _wait(procs: list[tuple[str, subprocess.Popen]]) -> None:
    for name, p in procs:
        if p.wait() != 0:
            raise RuntimeError(f"row {name}: {' '.join(map(str, p.args))} failed (exit {p.returncode})")


def _records(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def run_folder(name: str, minutes: float, main_minutes: float) -> str:
    """A row's run folder: its name at the main budget (``--minutes``), ``NAME_Mmin`` at the others, so the
    budget curve and the fixed-budget table share their runs."""
    return name if minutes == main_minutes else f"{name}_{minutes:g}min"


#: a row's entries that are not ``--set`` settings of anerf train: its seed, the resolution it is evaluated at
ROW_OPTIONS = ("seed", "eval_resolution")


def _row_option(sets: list[str], key: str) -> str | None:
    """The value of a row's ``KEY=VALUE`` entry among its sets (``ROW_OPTIONS``), else ``None``."""
    return next((x.split("=", 1)[1] for x in sets if x.startswith(key + "=")), None)


def _run_group(jobs: list[tuple[str, str, float]], args, work: Path, threads: int | None) -> None:
    """Train, evaluate and sample the runs of one group side by side; ``jobs``: (run folder, row, minutes)."""
    todo = [j for j in jobs if not (work / "runs" / j[0] / "eval_random-conv.json").is_file()]
    if not todo:
        return
    procs = []
    for folder, name, minutes in todo:
        _, preset, sets = ROWS[name]
        run = work / "runs" / folder
        seed = _row_option(sets, "seed") or str(args.seed)  # a row's own
        cmd = ["train", str(args.data), "--preset", preset, "--out", str(run), "--minutes", f"{minutes:g}",
               "--quiet", "--seed", seed]
        for s in sets:
            if s.split("=", 1)[0] not in ROW_OPTIONS:
                cmd += ["--set", s]
        print(f"[gan_quality] train {folder} ({minutes:g} min, threads {threads or 'all'})", flush=True)
        procs.append((folder, _anerf(cmd, work / "logs" / f"{folder}.log", threads)))
    _wait(procs)
    procs = []
    for folder, name, _ in todo:  # evaluation is not timed: run it with the same thread setting, side by side
        run = work / "runs" / folder
        log = work / "logs" / f"{folder}.log"
        size = _row_option(ROWS[name][2], "eval_resolution")
        at = ["--resolution", size] if size else []
        cmds = [["sample", str(run), "--out", str(run / "pictures"), "--n", "16", "--no-orbit", *at]]
        if args.chair_features:
            cmds.append(["eval", str(run), "--n", str(args.eval_n), "--features", "chairs", "--feature-weights",
                         str(args.chair_features), "--json", str(run / "eval_chairs.json"), *at])
        cmds.append(["eval", str(run), "--n", str(args.eval_n), "--json", str(run / "eval_random-conv.json"), *at])
        procs.append((folder, cmds, log))
    for folder, cmds, log in procs:
        for cmd in cmds:
            _wait([(folder, _anerf(cmd, log, threads))])


def real_reference(data: Path, work: Path, eval_n: int, resolution: int = 32, seed: int = 0) -> dict:
    """The targets' yardstick: what the real objects themselves score on the two measures whose value depends
    on the data -- ``coverage`` with as many samples per view as the evaluation scores (``real_coverage``) and
    3D consistency of the meshes rendered as the training images are (``real_render_consistency``)."""
    cache = work / f"real_reference_{resolution}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    from anerf.eval.generator_consistency import real_render_consistency
    from anerf.eval.silhouette import real_coverage, reference_from_meshes

    ref = reference_from_meshes(data, resolution=resolution, views=8, seed=seed)  # the evaluation's views
    cov = real_coverage(ref.masks, fakes_per_view=min(eval_n, 128) // 8, seed=seed)
    cons = real_render_consistency(data, resolution, n=min(eval_n, 16), seed=seed)
    row = {"row": "real", "what": "the real objects themselves (reference: coverage with as many samples, "
           "consistency of their meshes' renders)", "setting": "data", "coverage": cov["coverage"],
           "coverage_std": cov["coverage_std"], "consistency_psnr": cons["psnr"]}
    cache.write_text(json.dumps(row, indent=2))
    return row


def object_images(data: Path, res: int):
    """``(images (N, 3, H, W) in [0, 1], object index (N,))`` of a prepared collection, object by object."""
    import torch

    from anerf.data.collections import load_collection
    from anerf.data.object_meshes import object_folders

    images, owner = [], []
    for i, folder in enumerate(object_folders(data)):
        c = load_collection(folder, res)
        images.append((c.batch(torch.arange(len(c))) + 1.0) * 0.5)
        owner.append(torch.full((len(c),), i))
    return torch.cat(images), torch.cat(owner)


def feature_reference(data: Path, work: Path, eval_n: int, chair_features: Path | None, resolution: int = 32,
                      seed: int = 0) -> dict:
    """The feature-space yardstick: FID / KID / precision / recall between ``eval_n`` images of one half of the
    collection's objects and ``eval_n`` of the other half (object-disjoint, so a generator of new chairs from
    the real distribution scores about this), scored as ``anerf eval`` scores a generator (same subsets for
    KID), in ``random-conv`` and, with weights, ``chairs`` features. Keys as the rows' (``kid``, ``fid_chairs``, ...)."""
    cache = work / f"real_features_{resolution}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    import torch

    from anerf.eval.gan_metrics import generation_metrics
    from anerf.eval.model_metrics import feature_extractor

    images, owner = object_images(data, resolution)
    n_obj = int(owner.max()) + 1
    perm = torch.randperm(n_obj, generator=torch.Generator().manual_seed(seed)).tolist()
    halves = []
    for part in (perm[: n_obj // 2], perm[n_obj // 2:]):
        imgs = torch.cat([images[owner == i] for i in part])  # object by object, in the drawn order
        pick = torch.randperm(len(imgs), generator=torch.Generator().manual_seed(seed + 1))[:eval_n]
        halves.append(imgs[pick])
    row = {"feature_reference": f"two object-disjoint halves of the collection, {len(halves[0])} against "
           f"{len(halves[1])} images"}
    spaces = {"": feature_extractor("random-conv")}
    if chair_features:
        spaces["_chairs"] = feature_extractor("chairs", str(chair_features))
    for suffix, fx in spaces.items():
        with torch.no_grad():
            fa, fb = fx(halves[0]), fx(halves[1])
        m = generation_metrics(fa, fb, feature_space=suffix or "random-conv",
                               kid_subset_size=min(1000, max(2, min(len(fa), len(fb)) // 2)),
                               generator=torch.Generator().manual_seed(seed))
        row.update({f"kid{suffix}": m["kid_mean"], f"fid{suffix}": m["fid"], f"precision{suffix}": m["precision"],
                    f"recall{suffix}": m["recall"]})
    cache.write_text(json.dumps(row, indent=2))
    return row


def with_shape_reference(real: dict, rows: list[dict]) -> dict:
    """The ``real`` row with the shape metrics of two halves of the real set (every row's evaluation draws
    the same halves: the same data and seed) as its COV / MMD / 1-NNA."""
    ref = next((r for r in rows if r.get("shape_real_cov") is not None), None)
    if ref is None:
        return real
    return {**real, "shape_cov": ref["shape_real_cov"], "shape_mmd": ref["shape_real_mmd"],
            "shape_nna": ref["shape_real_nna"], "shape_n_real": ref["shape_n_real"]}


def _row(name: str, work: Path, setting: str, folder: str | None = None, minutes: float | None = None) -> dict:
    run = work / "runs" / (folder or name)
    rep = json.loads((run / "eval_random-conv.json").read_text())
    chairs = run / "eval_chairs.json"
    rep_c = json.loads(chairs.read_text()) if chairs.is_file() else {}
    recs = _records(run)
    train = [r for r in recs if "s_per_it" in r]
    s_it = sorted(r["s_per_it"] for r in train)
    sil = rep.get("silhouette") or {}
    cons = rep.get("consistency") or {}
    shape = rep.get("shape") or {}
    return {"row": name, "what": ROWS[name][0], "setting": setting, "px": rep.get("resolution"), "minutes": minutes,
            "iterations": train[-1]["step"] if train else 0,
            "images_seen": train[-1].get("images") if train else None,
            **{k: sil.get(k) for k in SIL_KEYS},
            "kid": rep.get("kid_mean"), "kid_std": rep.get("kid_std"), "fid": rep.get("fid"),
            "precision": rep.get("precision"), "recall": rep.get("recall"),
            "kid_chairs": rep_c.get("kid_mean"), "fid_chairs": rep_c.get("fid"),
            "precision_chairs": rep_c.get("precision"), "recall_chairs": rep_c.get("recall"),
            "consistency_psnr": cons.get("psnr"),
            **{f"shape_{k}": shape.get(k) for k in SHAPE_KEYS}, "shape_skipped": shape.get("skipped"),
            "s_per_it": s_it[len(s_it) // 2] if s_it else None,
            "peak_memory_mb": max((r.get("peak_memory_mb", 0) for r in train), default=None)}


COLUMNS = [("row", "row", "s"), ("setting", "setting", "s"), ("px", "px", "d"), ("iterations", "iters", "d"),
           ("fake_semi_transparent", "semi-transp. fake", ".3f"), ("real_semi_transparent", "real", ".3f"),
           ("fake_nn_iou", "nn-IoU fake", ".3f"), ("real_nn_iou", "real", ".3f"), ("coverage", "coverage", ".2f"),
           ("kid", "KID rc", ".4f"), ("precision", "P rc", ".2f"), ("recall", "R rc", ".2f"),
           ("kid_chairs", "KID chairs", ".4f"), ("fid_chairs", "FID chairs", ".1f"),
           ("precision_chairs", "P ch", ".2f"), ("recall_chairs", "R ch", ".2f"),
           ("consistency_psnr", "3D cons. dB", ".1f"),
           ("shape_cov", "COV", ".2f"), ("shape_mmd", "MMD-CD x1e3", ".2f"), ("shape_nna", "1-NNA", ".2f"),
           ("s_per_it", "s/it", ".3f"),
           ("peak_memory_mb", "peak MB", ".0f")]


def _fmt(v, fmt: str, key: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v * 1e3 if key == "shape_mmd" else v, fmt)  # Chamfer in thousandths, as the papers print it


def _table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(c[1] for c in COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(_fmt(r.get(k), f, k) for k, _, f in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def _curves(names: list[str], work: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("kid", "KID (random-conv)"), ("sil_fake_semi_transparent", "semi-transparent fraction"),
            ("sil_fake_nn_iou", "nearest-real IoU"), ("sil_coverage", "coverage"),
            ("shape_mmd", "shape MMD-CD (training: 16 shapes, 48 cells)"), ("shape_nna", "shape 1-NNA")]
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 4))
    colours = plt.get_cmap("tab20").colors
    for i, name in enumerate(names):
        recs = [r for r in _records(work / "runs" / name) if "kid" in r]
        for ax, (k, title) in zip(axes, keys):
            pts = [(r["seconds"] / 60, r[k]) for r in recs if k in r]
            if pts:
                ax.plot(*zip(*pts), marker=".", label=name, color=colours[(2 * i) % 20 if i < 10 else 2 * (i - 10) + 1],
                        linewidth=2.5 if name in MAIN_ROWS else 1.2)
            ax.set_title(title)
            ax.set_xlabel("training minutes")
    axes[0].set_yscale("log")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_rows(rows: list[dict], args, work: Path, stem: str) -> list[dict]:
    """The ``real`` rows (the data's own scores, one at each resolution the rows are evaluated at;
    ``--reference-resolution`` for a row whose report names none) and ``OUT/STEM.csv`` / ``.json`` of ``rows``
    and them."""
    sizes = sorted({r.get("px") or args.reference_resolution for r in rows}) or [args.reference_resolution]
    reals = [with_shape_reference({**real_reference(args.data, work, args.eval_n, resolution=res),
                                   **feature_reference(args.data, work, args.eval_n, args.chair_features,
                                                       resolution=res), "px": res}, rows) for res in sizes]
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / f"{stem}.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in rows + reals for k in r)), restval="")
        w.writeheader()
        w.writerows(rows + reals)
    (args.out / f"{stem}.json").write_text(json.dumps(rows + reals, indent=2))
    return reals


def _readme_header(title: str, t0: float, argv) -> list[str]:
    return [f"# {title}", "",
            f"- date: {datetime.date.today()}; machine: {platform.machine()}, {os.cpu_count()} cores, CPU; "
            f"wall time of this invocation {(time.time() - t0) / 60:.0f} min (runs reused from earlier invocations "
            "excluded)",
            "- command: `python bench/gan_quality.py " + " ".join(argv if argv is not None else sys.argv[1:]) + "`"]


def _copy_pictures(work: Path, folder: str, out: Path, pictures: tuple[str, ...]) -> dict[str, str | None]:
    """``anerf sample``'s ``pictures`` of run ``folder`` copied to ``OUT/FOLDER_PIC.png``: ``{pic: markdown image
    or None when the run has none}``."""
    cells: dict[str, str | None] = {}
    for pic in pictures:
        src = work / "runs" / folder / "pictures" / f"{pic}.png"
        if src.is_file():
            shutil.copyfile(src, out / f"{folder}_{pic}.png")
        cells[pic] = f"![]({folder}_{pic}.png)" if (out / f"{folder}_{pic}.png").is_file() else None
    return cells


#: the quality-per-minute plot: (row key, title, the real reference's key in the row or in the real row)
BUDGET_PANELS = [("coverage", "coverage", "coverage"), ("fake_nn_iou", "nearest-real IoU", "real_nn_iou"),
                 ("fake_semi_transparent", "semi-transparent fraction", "real_semi_transparent"),
                 ("consistency_psnr", "3D consistency (dB)", "consistency_psnr"),
                 ("fid_chairs", "FID (chairs space)", "fid_chairs"), ("kid_chairs", "KID (chairs space)", "kid_chairs"),
                 ("recall_chairs", "recall (chairs space)", "recall_chairs"), ("shape_cov", "shape COV", "shape_cov"),
                 ("shape_mmd", "shape MMD-CD", "shape_mmd"), ("shape_nna", "shape 1-NNA (0.5 ideal)", "shape_nna")]


def _budget_plot(rows: list[dict], reals: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 5, figsize=(22, 8))
    names = list(dict.fromkeys(r["row"] for r in rows))
    colours = plt.get_cmap("tab10").colors
    for ax, (key, title, ref_key) in zip(axes.flat, BUDGET_PANELS):
        for i, name in enumerate(names):
            pts = sorted((r["minutes"], r[key]) for r in rows if r["row"] == name and r.get(key) is not None)
            if pts:
                ax.plot(*zip(*pts), marker="o", color=colours[i % 10], label=name)
        for real, style in zip(reals, ("--", ":", "-.")):  # the data's own score at each resolution
            px = real["px"]
            ref = real.get(ref_key)
            if ref is None:  # a silhouette reference the rows at this resolution carry
                ref = next((r[ref_key] for r in rows if r.get(ref_key) is not None
                            and (r.get("px") or px) == px), None)
            if ref is not None:
                ax.axhline(ref, color="k", linestyle=style, linewidth=1,
                           label="real data" + (f" ({px} px)" if len(reals) > 1 else ""))
        ax.set_xscale("log")
        ax.set_xticks(sorted({r["minutes"] for r in rows}))
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.set_title(title)
        ax.set_xlabel("training minutes (2-core CPU)")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def budget_curve(names: list[str], args, work: Path, t0: float, argv) -> int:
    """``--budgets``: every row of ``names`` trained for each budget, alone with every core; one table, one
    plot of each metric against the minutes and the identities of each run, in ``args.out``."""
    budgets = sorted(set(args.budgets))
    jobs = [(run_folder(n, b, args.minutes), n, b) for b in budgets for n in names]
    if args.report_only:  # the table of the runs there are; the missing cells say "not run"
        missing = [j[0] for j in jobs if not (work / "runs" / j[0] / "eval_random-conv.json").is_file()]
        jobs = [j for j in jobs if j[0] not in missing]
        if missing:
            print(f"[gan_quality] not run (left out of the table): {', '.join(missing)}", flush=True)
    for job in jobs:
        _run_group([job], args, work, None)
    rows = [_row(n, work, f"alone, {os.cpu_count()} threads", folder, b) for folder, n, b in jobs]
    rows.sort(key=lambda r: (names.index(r["row"]), r["minutes"]))
    reals = write_rows(rows, args, work, "gan_budget")
    real = reals[0]
    out = args.out
    _budget_plot(rows, reals, out / "budget.png")
    head = ["| row | " + " | ".join(f"{b:g} min" for b in budgets) + " |", "|---|" + "---|" * len(budgets)]
    pictures, meshes = list(head), list(head)
    for name in names:
        cells = [_copy_pictures(work, run_folder(name, b, args.minutes), out, ("identities", "meshes")) for b in budgets]
        pictures.append(f"| {name} | " + " | ".join(c["identities"] or "not run" for c in cells) + " |")
        meshes.append(f"| {name} | " + " | ".join(c["meshes"] or "not run" for c in cells) + " |")
    table_rows = [{**r, "setting": f"{r['minutes']:g} min"} for r in rows] + reals
    readme = [
        *_readme_header("Quality per minute (`bench/gan_quality.py --budgets`)", t0, argv),
        f"- data: {args.data} (the demo's collection); every run alone with every core, trained for its budget "
        "(the schedules sized to the run: EMA, density noise, opacity prior), evaluation excluded; seed "
        f"{args.seed}; the {args.minutes:g}-minute runs are the fixed-budget table's",
        f"- metrics as in the fixed-budget table: {args.eval_n} EMA samples, silhouettes at 8 shared views, chairs "
        "feature space, 3D consistency, shapes COV / MMD-CD (x 1e-3) / 1-NNA of 64 identities against 64 real meshes; "
        "the `real` row is the data's own score (the ceiling): coverage with as many samples, the meshes' renders' 3D "
        f"consistency, KID / FID / precision / recall of {real.get('feature_reference', 'n/a')}, shapes of two halves "
        "of the real meshes", "",
        _table(table_rows), "", *(["Readings by hand: [NOTES.md](NOTES.md)", ""] if (out / "NOTES.md").is_file() else []),
        "![each metric against training minutes](budget.png)", "",
        "## Identities (canonical view) at each budget", "", *pictures, "",
        "## Their meshes (`anerf sample`'s meshes.png)", "", *meshes, ""]
    (out / "README.md").write_text("\n".join(readme))
    print(_table(table_rows))
    print(f"-> {out / 'README.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="training budget per row")
    p.add_argument("--out", type=Path, default=None, help="default bench/results/gan_quality (gan_budget with --budgets)")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "gan_quality", help="datasets and runs (reused)")
    p.add_argument("--data", type=Path, default=None, help="collection (default: WORK/chairs, the demo's)")
    p.add_argument("--chair-features", type=Path, default=ROOT / "out" / "chair_features.pt",
                   help="weights of the chairs feature space (anerf make-chair-features); skipped when missing")
    p.add_argument("--main", default=",".join(MAIN_ROWS), help="rows run one at a time with all cores")
    p.add_argument("--ablations", default=",".join(ABLATION_ROWS), help="rows run side by side")
    p.add_argument("--parallel", type=int, default=3, help="ablation rows at once")
    p.add_argument("--threads", type=int, default=1, help="torch threads per ablation row")
    p.add_argument("--budgets", type=float, nargs="+", default=None, metavar="MIN",
                   help="the quality-per-minute curve: each --main row trained for each budget (alone, every core; "
                        "the --minutes budget reuses the fixed-budget table's runs), one table and one plot in --out "
                        "(default bench/results/gan_budget)")
    p.add_argument("--report-only", action="store_true", help="with --budgets: train nothing, tabulate the runs there are")
    p.add_argument("--eval-n", type=int, default=256)
    p.add_argument("--reference-resolution", type=int, default=32,
                   help="resolution of the real row (the data's own scores) for --real-only and for rows whose "
                        "report names none; the tables have a real row at each resolution their rows are evaluated at")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="smoke run: 0.3 min, rows triplane and no-blur")
    p.add_argument("--real-only", action="store_true",
                   help="only the 'real' reference row (coverage, 3D consistency of the data): OUT/real_reference.json")
    args = p.parse_args(argv)
    args.out = args.out or ROOT / "bench" / "results" / ("gan_budget" if args.budgets else "gan_quality")
    if args.quick:
        args.minutes, args.main, args.ablations, args.eval_n = 0.3, "triplane", "no-blur", 32
        args.work = args.work.with_name(args.work.name + "_quick")
        args.out = args.work / "results"
    work = args.work
    (work / "logs").mkdir(parents=True, exist_ok=True)
    args.data = args.data or work / "chairs"
    from anerf.data.prepare_collection import prepare_demo_chairs

    prepare_demo_chairs(args.data)
    if args.real_only:
        real = real_reference(args.data, work, args.eval_n, resolution=args.reference_resolution)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "real_reference.json").write_text(json.dumps(real, indent=2))
        print(_table([real]))
        return 0
    if args.chair_features and not Path(args.chair_features).is_file():
        print(f"[gan_quality] no chair-feature weights at {args.chair_features}: the chairs space is skipped "
              "(make them with: anerf make-chair-features --out PATH)", flush=True)
        args.chair_features = None
    main_rows = [r for r in args.main.split(",") if r]
    abl_rows = [r for r in args.ablations.split(",") if r]
    unknown = [r for r in main_rows + abl_rows if r not in ROWS]
    if unknown:
        p.error(f"unknown rows {unknown}; choose from {sorted(ROWS)}")
    t0 = time.time()
    if args.budgets:
        return budget_curve(main_rows, args, work, t0, argv)
    for name in main_rows:
        _run_group([(name, name, args.minutes)], args, work, None)
    for i in range(0, len(abl_rows), args.parallel):
        _run_group([(n, n, args.minutes) for n in abl_rows[i:i + args.parallel]], args, work, args.threads)
    threads_all = os.cpu_count()
    rows = [_row(n, work, f"alone, {threads_all} threads") for n in main_rows]
    rows += [_row(n, work, f"{args.parallel} at once, {args.threads} thread(s) each") for n in abl_rows]
    reals = write_rows(rows, args, work, "gan_quality")
    real = reals[0]
    out = args.out
    _curves(main_rows + abl_rows, work, out / "curves.png")
    pictures = []
    for name in main_rows + abl_rows:
        cells = _copy_pictures(work, name, out, ("identities", "depth", "real_poses", "meshes"))
        pictures.append(f"| {name} | " + " | ".join(c or "n/a" for c in cells.values()) + " |")
    space = "random-conv" + (" and chairs (`" + str(args.chair_features.name) + "`)" if args.chair_features else "")
    readme = [
        *_readme_header("Generator quality at a fixed budget (`bench/gan_quality.py`)", t0, argv),
        f"- data: {args.data} (the demo's collection); budget {args.minutes:g} min of training per row "
        "(evaluation excluded); seed " + str(args.seed),
        f"- feature spaces: {space} (weights made by `anerf make-chair-features` with its defaults); {args.eval_n} "
        "EMA samples; silhouettes at 8 shared views (real masks ray-cast from the meshes)",
        "- shapes: COV / MMD (Chamfer, squared bounding-box diagonals, x 1e-3) / 1-NNA of 64 identities meshed at "
        "64 cells against 64 real meshes (docs/gan.md); the `real` row: two halves of those real meshes",
        "- rows 'alone' ran one after another with every core; the others ran side by side, so compare each "
        f"ablation with `{abl_rows[0] if abl_rows else 'ref'}` (the reference recipe in the same setting), not with "
        "`triplane`", "",
        _table(rows + reals), "", *(["Readings by hand, the targets met and missed: [NOTES.md](NOTES.md)", ""]
                                      if (out / "NOTES.md").is_file() else []), "Rows:", "", f"- `real`: {real['what']}; KID / FID / precision / recall: {real.get('feature_reference', 'n/a')}; "
        "shapes: two halves of the real meshes",
        *[f"- `{r['row']}`: {r['what']} (`--preset {ROWS[r['row']][1]}"
          + "".join(f" --set {x}" for x in ROWS[r['row']][2]) + "`)" for r in rows],
        "", "![curves](curves.png)", "",
        "| row | identities (canonical view) | depth (opacity > 0.5) | real view / sample at its pose | meshes (two views each) |",
        "|---|---|---|---|---|", *pictures, ""]
    (out / "README.md").write_text("\n".join(readme))
    print(_table(rows + reals))
    print(f"-> {out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
