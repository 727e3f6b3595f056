"""The demo's generator (``chairs-tiny``) trained on real CAD chairs, measured against them.

    python bench/real_chairs.py --minutes 10 30                      # the shared BlendSwap-CC-0 seats
    python bench/real_chairs.py --minutes 10 30 --meshes data/real/chairs   # scripts/get_real_chairs.sh's folder
    python bench/real_chairs.py --minutes 0.5 --work out/real_chairs_smoke --out out/real_chairs_smoke/results

1. **Data**: ``--meshes`` (an ``anerf import-meshes`` folder; default: the seats of
   ``../shared/data/meshes/sweethome3d/BlendSwap-CC-0.sh3f`` imported into ``WORK/meshes``) prepared
   like the demo's collection (``--views`` views per chair from the 3D Chairs viewpoint prior,
   continuous, radius 2.5; RGBA, depth, masks; ``--res`` px), the multiview check on every object
   (the objects it cannot test, and why), and a procedural collection of as many chairs prepared the
   same way.
2. **References** (the data alone): FID / KID between two object-disjoint halves of the real chairs
   against the same between one half and as many procedural images, in the ``random-conv`` and the
   ``chairs`` feature spaces (does the chairs space, trained on procedural chairs only, separate real
   from procedural more than real from real?); the real objects' coverage and 3D consistency
   (``bench/gan_quality.py``'s ``real`` row).
3. **Rows**, one per ``--minutes`` budget: ``chairs-tiny`` trained through the library's ``train()``
   (resumed when interrupted; a row whose ``row.json`` exists is reused), then every metric of
   ``anerf eval`` in both feature spaces (silhouettes, 3D consistency, shapes; the real-vs-real
   values beside them), the sample pictures of ``anerf sample`` plus an 8-step interpolation between
   two shape codes, and **memorisation** (:mod:`anerf.eval.memorisation`): each of ``--memo-n``
   samples' nearest training chair by silhouettes at the shared real views and by chairs features,
   against each real chair's nearest other real chair.

Written to ``--out``: ``real_chairs.md`` / ``.json`` (the table and everything measured),
``README.md`` (setup, table, pictures and what the samples look like), ``<row>_*.png`` pictures,
``<row>_memorisation.png`` histograms, ``real_chairs.png`` (real views) and ``CREDITS.md`` (the
chairs' creators and licences).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from gan_quality import object_images, real_reference, with_shape_reference  # noqa: E402  (the real-vs-real references)

SHARED_LIBRARY = ROOT.parent / "shared" / "data" / "meshes" / "sweethome3d" / "BlendSwap-CC-0.sh3f"
PRESET = "chairs-tiny"
#: the 64 px variant: bench/gan_quality.py's triplane64 row on the silhouette recipe
SETS_64 = ["resolution=64", "patch_size=64", "num_samples=32"]
RADIUS = 2.5
SHARED_VIEWS = 8  # the evaluation's silhouette views


def log(msg: str) -> None:
    print(f"[real_chairs {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def write_json(path: Path, data) -> None:
    from anerf.io import atomic_write_json, json_safe

    atomic_write_json(path, json_safe(data))


# ------------------------------------------------------------------------------------------- data
def prepare_options(args):
    from anerf.data.prepare import demo_chair_options

    # as the demo's collection: the 3D Chairs viewpoint prior, continuous
    return demo_chair_options(views=args.views, resolution=args.res, radius=RADIUS, seed=args.seed)


def import_default_meshes(work: Path, quiet: bool) -> Path:
    from anerf.data.meshes.importing import ImportSettings, import_meshes

    out = work / "meshes"
    if (out / "index.json").is_file():
        return out
    if not SHARED_LIBRARY.is_file():
        raise SystemExit(f"error: {SHARED_LIBRARY} not found; pass --meshes (an anerf import-meshes folder, "
                         "e.g. from scripts/get_real_chairs.sh)")
    log(f"importing the seats of {SHARED_LIBRARY.name} -> {out}")
    index = import_meshes([SHARED_LIBRARY], out, ImportSettings(), log=(lambda _: None) if quiet else print)
    log(f"imported {index['counts']['imported']} seats ({index['counts']['failed']} failed)")
    return out


def prepare_real(meshes: Path, out: Path, args) -> dict:
    from anerf.data.meshes.importing import read_import_credits
    from anerf.data.prepare import find_mesh_sources
    from anerf.data.prepare_collection import prepare_collection

    credits_file, credits = read_import_credits(meshes)
    t0 = time.time()
    index = prepare_collection(find_mesh_sources(meshes), out, prepare_options(args), workers=2,
                               show_progress=not args.quiet, credits=credits, credits_file=credits_file)
    log(f"real chairs: {len(index['objects'])} x {args.views} views at {args.res} px ({time.time() - t0:.0f} s, "
        f"{len(index['failed'])} failed) -> {out}")
    return index


def prepare_procedural(n: int, out: Path, args) -> dict:
    from anerf.data.prepare import procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    index = prepare_collection(procedural_sources(n), out, prepare_options(args), workers=2,
                               show_progress=not args.quiet)
    log(f"procedural chairs: {len(index['objects'])} prepared the same way -> {out}")
    return index


def multiview(data: Path, seed: int) -> dict:
    """The multiview check of every object, with the reason for each one it cannot test."""
    from anerf.eval.dataset_check import check_dataset

    rep = check_dataset(data, pairs=8, seed=seed)
    reasons = {}
    for o in rep["per_object"]:
        if o.get("untestable"):
            reasons[o["id"]] = ("foreground in the depth maps, but no point lands on a continuous 2 x 2 depth block "
                                "of the other view: parts thinner than the discontinuity test resolves at this size")
        elif o.get("pairs", 0) == 0:
            reasons[o["id"]] = "no pair of views within 90 degrees"
    for s in rep.get("skipped_objects") or []:
        sid = s.get("id", str(s)) if isinstance(s, dict) else str(s)
        reasons[sid] = (s.get("reason") if isinstance(s, dict) else None) or "skipped (not prepared)"
    per_object = rep.pop("per_object")
    rep["untested"] = reasons
    rep["per_object_median_px"] = {o["id"]: o.get("median_px") for o in per_object}
    log(f"multiview check: median {rep['median_px']:.2e} px over {rep['count']} points, {rep['objects']} objects, "
        f"{len(rep['failed_objects'])} failed, {len(reasons)} untested -> {'passed' if rep['passed'] else 'FAILED'}")
    return rep


def separation(data: Path, procedural: Path, args, spaces: dict) -> dict:
    """FID / KID between two object-disjoint halves of the real chairs, and between one half and as many
    procedural images, in each feature space."""
    import torch

    from anerf.eval.gan_metrics import generation_metrics

    real, owner = object_images(data, args.res)
    proc, _ = object_images(procedural, args.res)
    n_obj = int(owner.max()) + 1
    perm = torch.randperm(n_obj, generator=torch.Generator().manual_seed(args.seed))
    half_a = torch.isin(owner, perm[: n_obj // 2])
    a, b = real[half_a], real[~half_a]
    p = proc[torch.randperm(len(proc), generator=torch.Generator().manual_seed(args.seed + 1))[: len(b)]]
    out = {"objects": n_obj, "half_a_images": len(a), "half_b_images": len(b), "procedural_images": len(p)}
    size = max(2, min(len(a), len(b)) // 2)
    for name, fx in spaces.items():
        fa, fb, fp = fx(a), fx(b), fx(p)
        rr = generation_metrics(fa, fb, feature_space=name, kid_subset_size=size,
                                generator=torch.Generator().manual_seed(args.seed))
        rp = generation_metrics(fa, fp, feature_space=name, kid_subset_size=size,
                                generator=torch.Generator().manual_seed(args.seed))
        out[name] = {"fid_real_halves": rr["fid"], "kid_real_halves": rr["kid_mean"],
                     "fid_real_procedural": rp["fid"], "kid_real_procedural": rp["kid_mean"],
                     "fid_ratio": rp["fid"] / rr["fid"] if rr["fid"] > 0 else None}
        log(f"{name:11s} FID real half vs real half {rr['fid']:.3g}, real half vs procedural {rp['fid']:.3g} "
            f"(x{out[name]['fid_ratio']:.2f})")
    return out


def chair_weights(args) -> Path:
    # the weights bench/gan_quality.py uses when they exist, else the bench's own
    path = args.chair_features or next((p for p in (ROOT / "out" / "chair_features.pt", args.work / "chair_features.pt")
                                        if p.is_file()), args.work / "chair_features.pt")
    if path.is_file():
        return path
    from anerf.train.chair_features import train_chair_features

    log(f"no chair-feature weights at {path}: training them ({args.chair_feature_chairs} procedural chairs; "
        "anerf make-chair-features)")
    summary = train_chair_features(path, chairs=args.chair_feature_chairs, epochs=args.chair_feature_epochs,
                                   seed=args.seed, show_progress=not args.quiet)
    write_json(path.with_suffix(".json"), summary)
    return path


# ------------------------------------------------------------------------------------------- rows
def row_name(minutes: float, res: int) -> str:
    return f"{res}px_{minutes:g}min"


def train_row(data: Path, run: Path, minutes: float, args) -> None:
    from anerf.config import gan_preset
    from anerf.config.loader import apply_overrides
    from anerf.train.adversarial import train

    config = gan_preset(PRESET)
    if args.res == 64:
        config = apply_overrides(config, SETS_64)
    config.minutes, config.iters, config.seed = minutes, None, args.seed
    log(f"train {run.name}: {PRESET}{' + ' + ' '.join(SETS_64) if args.res == 64 else ''}, {minutes:g} min -> {run}")
    res = train(data, run, config, progress=not args.quiet)
    log(f"train {run.name}: {res['step']} iterations in {res['seconds']:.0f} s")


def interpolation_strip(G, path: Path, steps: int, seed: int, chunk: int) -> None:
    """Rows: pairs of shape codes blended linearly in ``steps`` steps, one appearance code per row, the
    canonical view."""
    import numpy as np
    import torch

    from anerf.geometry import canonical_view, look_at, spherical_to_cartesian
    from anerf.io import atomic_save_image
    from anerf.train.samples import render_batch
    from anerf.viz.image_grid import image_grid

    az, el, radius, _ = canonical_view(G.pose_sampler)
    target = torch.tensor(G.pose_sampler.target, dtype=torch.float32)
    eye = spherical_to_cartesian(torch.tensor([az]), torch.tensor([el]), radius).float()[0] + target
    view = look_at(eye, target, up=torch.tensor(G.pose_sampler.up, dtype=torch.float32)).reshape(1, 4, 4)
    zs, za = G.sample_latents(8, torch.Generator().manual_seed(seed + 7))
    t = torch.linspace(0, 1, steps)[:, None]
    rows_s, rows_a = [], []
    for r in range(4):  # 4 pairs: codes 2r -> 2r + 1
        rows_s.append((1 - t) * zs[2 * r] + t * zs[2 * r + 1])
        rows_a.append(za[2 * r].expand(steps, -1))
    s, a = torch.cat(rows_s), torch.cat(rows_a)
    rgb = render_batch(G, s, a, view.expand(len(s), 4, 4), chunk)["rgb"].numpy()
    atomic_save_image(path, (np.clip(image_grid(rgb, cols=steps), 0, 1) * 255 + 0.5).astype(np.uint8))


def nearest_picture(views_rgb, real_rgb, report: dict, path: Path, count: int = 16) -> None:
    """Pairs ``sample | its nearest training chair`` (by silhouettes) at the first shared view."""
    import numpy as np

    from anerf.io import atomic_save_image
    from anerf.viz.image_grid import image_grid

    idx = report["sample_nearest_index"][:count]
    tiles = []
    for i, o in enumerate(idx):
        tiles += [views_rgb[i, 0].permute(1, 2, 0).numpy(), real_rgb[o, 0].permute(1, 2, 0).numpy()]
    grid = image_grid(np.stack(tiles), cols=8).repeat(2, 0).repeat(2, 1)  # small images: shown twice as large
    atomic_save_image(path, (np.clip(grid, 0, 1) * 255 + 0.5).astype(np.uint8))


def histogram(memo: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [(k, lab) for k, lab in (("silhouette", "silhouette distance (1 - mean IoU over 8 shared views)"),
                                     ("features", "chairs-feature distance (mean over 8 shared views)"))
             if memo.get(k)]
    fig, axes = plt.subplots(1, len(parts), figsize=(6 * len(parts), 3.6), squeeze=False)
    for ax, (k, lab) in zip(axes[0], parts):
        r = memo[k]
        hi = max(max(r["sample_nearest"]), max(r["real_nearest_other"])) * 1.05 or 1.0
        bins = [hi * i / 30 for i in range(31)]
        ax.hist(r["sample_nearest"], bins=bins, alpha=0.6, density=True,
                label=f"sample -> nearest training chair ({r['samples']})")
        ax.hist(r["real_nearest_other"], bins=bins, alpha=0.6, density=True,
                label=f"real chair -> nearest other ({r['objects']})")
        ax.axvline(r["threshold"], color="k", linestyle="--",
                   label=f"near-copy threshold (p{r['percentile']:g} of real): {r['near_copy_fraction']:.0%} samples")
        ax.set_xlabel(lab)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


class MemorisationSetup:
    """The shared real views (masks and colours) and the chairs feature space, built once for all rows."""

    def __init__(self, data: Path, res: int, seed: int, weights: Path) -> None:
        from anerf.data.collections import load_collection
        from anerf.eval.chair_features import load_chair_features
        from anerf.eval.memorisation import render_reference_colours
        from anerf.eval.silhouette import reference_from_meshes

        t0 = time.time()
        collection = load_collection(data, res)
        self.reference = reference_from_meshes(collection, res, views=SHARED_VIEWS, seed=seed)
        self.real_rgb = render_reference_colours(data, self.reference)
        self.extractor = load_chair_features(weights).eval()
        log(f"memorisation reference: {len(self.reference.objects)} chairs x {SHARED_VIEWS} shared views "
            f"({time.time() - t0:.0f} s; skipped: {self.reference.skipped or 'none'})")


def finish_row(name: str, run: Path, data: Path, args, weights: Path, memo_setup) -> dict:
    """Evaluate, picture and measure memorisation of a trained row; ``run/row.json`` marks it done."""
    from anerf.commands.eval import evaluate_run
    from anerf.data.collections import load_collection
    from anerf.eval.memorisation import memorisation_of_views, render_at_views
    from anerf.train.gan_run import load_run
    from anerf.train.samples import write_samples

    t0 = time.time()
    reports = {}
    for space, kw in (("random-conv", {}), ("chairs", {"weights": str(weights), "shapes": 0})):
        path = run / f"eval_{space}.json"
        if not path.is_file():
            log(f"{name}: anerf eval --features {space} (n {args.eval_n})")
            write_json(path, evaluate_run(run, features=space, n=args.eval_n, seed=args.seed, **kw))
        reports[space] = json.loads(path.read_text())
    r, meta = load_run(run)
    G = r.G_ema.eval()
    collection = load_collection(data, r.config.resolution)
    log(f"{name}: pictures (identities, depth, real poses, orbits, swap, interpolation)")
    pics = run / "pictures"
    written = write_samples(G, pics, n=16, seed=args.seed, orbit=True, frames=24, chunk=r.config.render_chunk,
                            collection=collection)
    interpolation_strip(G, pics / "interpolation.png", 8, args.seed, r.config.render_chunk)
    log(f"{name}: memorisation ({args.memo_n} samples x {SHARED_VIEWS} shared views)")
    setup = memo_setup()
    views = render_at_views(G, setup.reference.poses, args.memo_n, seed=args.seed, chunk=r.config.render_chunk)
    memo = memorisation_of_views(views["opacity"], views["rgb"], setup.reference, extractor=setup.extractor,
                                 real_rgb=setup.real_rgb)
    nearest_picture(views["rgb"], setup.real_rgb, memo["silhouette"], pics / "nearest.png")
    histogram(memo, pics / "memorisation.png", f"{name}: nearest training chair of each sample")
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    train_recs = [x for x in records if "s_per_it" in x]
    s_it = sorted(x["s_per_it"] for x in train_recs)
    row = {"row": name, "training_seconds": train_recs[-1].get("seconds") if train_recs else None, "step": meta["step"],
           "iterations": train_recs[-1]["step"] if train_recs else 0,
           "s_per_it": s_it[len(s_it) // 2] if s_it else None,
           "eval": reports, "memorisation": memo, "pictures": {k: v for k, v in written.items()
                                                               if isinstance(v, str) and v.endswith((".png", ".gif"))},
           "overhead_seconds": round(time.time() - t0, 1)}
    write_json(run / "row.json", row)
    log(f"{name}: done (eval + pictures + memorisation {row['overhead_seconds']:.0f} s); near-copies: "
        f"silhouettes {memo['silhouette']['near_copy_fraction']:.0%}, features "
        f"{memo['features']['near_copy_fraction']:.0%}, both {memo['both']:.0%}")
    return row


# ------------------------------------------------------------------------------------------ table
def flat_row(row: dict) -> dict:
    rc, ch = row["eval"]["random-conv"], row["eval"]["chairs"]
    sil = rc.get("silhouette") or {}
    shape = rc.get("shape") or {}
    memo = row["memorisation"]
    return {"row": row["row"], "iterations": row["iterations"], "s_per_it": row["s_per_it"],
            "fid_rc": rc.get("fid"), "kid_rc": rc.get("kid_mean"), "fid_chairs": ch.get("fid"),
            "kid_chairs": ch.get("kid_mean"), "precision_chairs": ch.get("precision"), "recall_chairs": ch.get("recall"),
            "semi": sil.get("fake_semi_transparent"), "nn_iou": sil.get("fake_nn_iou"), "coverage": sil.get("coverage"),
            "consistency_psnr": (rc.get("consistency") or {}).get("psnr"),
            "shape_cov": shape.get("cov"), "shape_mmd": shape.get("mmd"), "shape_nna": shape.get("nna"),
            # gan_quality's names, for its with_shape_reference
            "shape_real_cov": shape.get("real_cov"), "shape_real_mmd": shape.get("real_mmd"),
            "shape_real_nna": shape.get("real_nna"), "shape_n_real": shape.get("n_real"),
            "real_semi": sil.get("real_semi_transparent"), "real_nn_iou": sil.get("real_nn_iou"),
            "copies_sil": memo["silhouette"]["near_copy_fraction"],
            "copies_feat": (memo.get("features") or {}).get("near_copy_fraction"), "copies_both": memo.get("both")}


def real_row(rows: list[dict], refs: dict) -> dict:
    """The real-vs-real references in the rows' columns."""
    sep = refs["separation"]
    first = rows[0] if rows else {}
    shape = with_shape_reference({}, rows)
    memo = rows[0]["_memo"] if rows else None
    return {"row": "real (reference)", "fid_rc": sep["random-conv"]["fid_real_halves"],
            "kid_rc": sep["random-conv"]["kid_real_halves"], "fid_chairs": sep["chairs"]["fid_real_halves"],
            "kid_chairs": sep["chairs"]["kid_real_halves"], "semi": first.get("real_semi"),
            "nn_iou": first.get("real_nn_iou"), "coverage": refs["real"]["coverage"],
            "consistency_psnr": refs["real"]["consistency_psnr"], "shape_cov": shape.get("shape_cov"),
            "shape_mmd": shape.get("shape_mmd"), "shape_nna": shape.get("shape_nna"),
            "copies_sil": memo["silhouette"]["real_below_threshold"] if memo else None,
            "copies_feat": (memo.get("features") or {}).get("real_below_threshold") if memo else None}


COLUMNS = [("row", "row", "s"), ("iterations", "iters", "d"), ("s_per_it", "s/it", ".3f"),
           ("fid_rc", "FID rc", ".2f"), ("kid_rc", "KID rc", ".4f"), ("fid_chairs", "FID chairs", ".3g"),
           ("kid_chairs", "KID chairs", ".3g"), ("semi", "semi-transp.", ".3f"), ("nn_iou", "nn-IoU", ".3f"),
           ("coverage", "coverage", ".2f"), ("consistency_psnr", "3D cons. dB", ".1f"),
           ("shape_cov", "COV", ".2f"), ("shape_mmd", "MMD-CD x1e3", ".2f"), ("shape_nna", "1-NNA", ".2f"),
           ("copies_sil", "near-copies sil.", ".0%"), ("copies_feat", "near-copies feat.", ".0%"),
           ("copies_both", "both", ".0%")]


def fmt(v, f: str, key: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v * 1e3 if key == "shape_mmd" else v, f)


def table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(c[1] for c in COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(fmt(r.get(k), f, k) for k, _, f in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def plain_statement(r: dict, real: dict) -> str:
    """One sentence per row: fog, shape match, spread and copying against the real references."""
    def get(k):
        v = r.get(k)
        return v if isinstance(v, (int, float)) and math.isfinite(v) else None

    parts = [f"`{r['row']}` ({r['iterations']} iterations):"]
    semi, rsemi = get("semi"), real.get("semi")
    if semi is not None and rsemi is not None:
        parts.append(f"{semi:.0%} of the samples' pixels are semi-transparent against {rsemi:.0%} of the real masks'"
                     + (" -- foggy, not solid" if semi > 3 * max(rsemi, 0.01) else " -- about as solid as the real chairs"))
    iou, riou = get("nn_iou"), real.get("nn_iou")
    if iou is not None and riou is not None:
        parts.append(f"their silhouettes overlap the closest real chair's with IoU {iou:.2f} (real chairs with each "
                     f"other: {riou:.2f})")
    cov, rcov = get("coverage"), real.get("coverage")
    if cov is not None and rcov is not None:
        parts.append(f"they are nearest to {cov:.0%} of the real chairs (the real set itself: {rcov:.0%})")
    fid, rfid = get("fid_chairs"), real.get("fid_chairs")
    if fid is not None and rfid is not None:
        parts.append(f"FID in the chairs space {fid:.3g} against {rfid:.3g} between real halves")
    c = get("copies_sil")
    if c is not None:
        parts.append(f"{c:.0%} are near-copies of a training chair by silhouette"
                     + (f" and {r['copies_both']:.0%} by silhouette and features both" if get("copies_both") is not None
                        else "") + f" (real chairs among themselves: {real.get('copies_sil') or 0:.0%})")
    return parts[0] + " " + "; ".join(parts[1:]) + "."


def real_picture(data: Path, res: int, path: Path, count: int = 24) -> None:
    import numpy as np
    import torch

    from anerf.io import atomic_save_image
    from anerf.viz.image_grid import image_grid

    images, owner = object_images(data, res)
    first = torch.stack([torch.nonzero(owner == o)[0, 0] for o in range(int(owner.max()) + 1)])[:count]
    grid = image_grid(images[first].permute(0, 2, 3, 1).numpy(), cols=8)
    atomic_save_image(path, (np.clip(grid, 0, 1) * 255 + 0.5).astype(np.uint8))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[10.0, 30.0], help="training budgets, one row each")
    p.add_argument("--meshes", type=Path, default=None,
                   help="an anerf import-meshes folder (default: the shared BlendSwap-CC-0 seats, imported into WORK)")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "real_chairs",
                   help="collections, runs and caches (reused; one per --meshes folder)")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "real_chairs")
    p.add_argument("--res", type=int, choices=[32, 64], default=32, help="image size (64: the triplane64 settings)")
    p.add_argument("--views", type=int, default=12, help="views per chair")
    p.add_argument("--chair-features", type=Path, default=None,
                   help="chairs feature-space weights (default out/chair_features.pt when it exists, else "
                        "WORK/chair_features.pt, trained when missing: 3-5 min)")
    p.add_argument("--chair-feature-chairs", type=int, default=4000, help="procedural chairs when training them")
    p.add_argument("--chair-feature-epochs", type=int, default=14, help="epochs when training them")
    p.add_argument("--eval-n", type=int, default=256, help="samples of anerf eval")
    p.add_argument("--memo-n", type=int, default=64, help="samples of the memorisation measurement (>= 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    if any(m <= 0 for m in args.minutes):
        p.error("--minutes must be positive")
    t_start = time.time()
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    if "PYOPENGL_PLATFORM" not in os.environ:
        from anerf.data.render.gl_platform import ensure_gl_platform

        ensure_gl_platform()
    meshes = args.meshes or import_default_meshes(work, args.quiet)
    if not (meshes / "index.json").is_file():
        p.error(f"--meshes {meshes}: no index.json (not an anerf import-meshes folder)")
    data = work / f"chairs_{args.res}"
    index = prepare_real(meshes, data, args)
    procedural = work / f"procedural_{args.res}"
    prepare_procedural(len(index["objects"]), procedural, args)
    weights = chair_weights(args)

    refs_path = work / f"references_{args.res}.json"
    stat = weights.stat()
    weights_id = {"path": str(weights.resolve()), "bytes": stat.st_size, "mtime": stat.st_mtime}
    refs = json.loads(refs_path.read_text()) if refs_path.is_file() else {}
    if refs.get("chair_weights") != weights_id:  # the references of other weights are stale
        from anerf.eval.model_metrics import feature_extractor

        spaces = {"random-conv": feature_extractor("random-conv"), "chairs": feature_extractor("chairs", str(weights))}
        refs = {"multiview": multiview(data, args.seed), "separation": separation(data, procedural, args, spaces),
                "real": real_reference(data, work, args.eval_n, resolution=args.res, seed=args.seed),
                "chair_weights": weights_id}
        write_json(refs_path, refs)

    memo_cache: list = []

    def memo_setup():
        if not memo_cache:
            memo_cache.append(MemorisationSetup(data, args.res, args.seed, weights))
        return memo_cache[0]

    rows = []
    for minutes in args.minutes:
        name = row_name(minutes, args.res)
        run = work / "runs" / name
        if (run / "row.json").is_file():
            log(f"{name}: finished earlier, reused ({run / 'row.json'})")
            row = json.loads((run / "row.json").read_text())
        else:
            train_row(data, run, minutes, args)
            row = finish_row(name, run, data, args, weights, memo_setup)
        rows.append(row)

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    flat = []
    for row in rows:
        f = flat_row(row)
        f["_memo"] = row["memorisation"]
        flat.append(f)
        for pic in ("identities", "depth", "real_poses", "swap", "orbit_strip", "interpolation", "nearest",
                    "memorisation"):
            src = work / "runs" / row["row"] / "pictures" / f"{pic}.png"
            if src.is_file():
                shutil.copyfile(src, out / f"{row['row']}_{pic}.png")
        gif = work / "runs" / row["row"] / "pictures" / "orbits.gif"
        if gif.is_file():
            shutil.copyfile(gif, out / f"{row['row']}_orbits.gif")
    real = real_row(flat, refs)
    for f in flat:
        f.pop("_memo")
    real_picture(data, args.res, out / "real_chairs.png")
    if (data / "CREDITS.md").is_file():
        shutil.copyfile(data / "CREDITS.md", out / "CREDITS.md")
    md = table(flat + [real])
    sep, mv = refs["separation"], refs["multiview"]
    command = "python bench/real_chairs.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write_json(out / "real_chairs.json", {"command": command, "meshes": str(meshes), "data": str(data),
                                          "rows": rows, "table": flat + [real], "references": refs})
    (out / "real_chairs.md").write_text(md + "\n")
    readme = [
        "# The demo's generator on real CAD chairs (`bench/real_chairs.py`)", "",
        f"- date: {datetime.date.today()}; machine: {platform.machine()}, {os.cpu_count()} cores, CPU; wall time "
        f"of this invocation {(time.time() - t_start) / 60:.1f} min (rows reused from earlier invocations excluded)",
        f"- command: `{command}`",
        f"- chairs: {len(index['objects'])} real seats from `{meshes}` ({len(index['failed'])} failed to prepare), "
        f"{args.views} views each at {args.res} px from the 3D Chairs viewpoint prior (continuous, radius {RADIUS}); "
        "the creators and licences in [CREDITS.md](CREDITS.md)",
        f"- multiview check: median {fmt(mv['median_px'], '.2e')} px, depth {fmt(mv['median_depth_rel'], '.2e')} of "
        f"the scene scale over {mv['count']} points of {mv['objects']} objects: "
        f"{'passed' if mv['passed'] else 'FAILED'}; failed objects: {mv['failed_objects'] or 'none'}; untested: "
        + ("; ".join(f"`{k}` ({v})" for k, v in mv["untested"].items()) or "none"),
        f"- generator: `{PRESET}`" + (f" with `{' '.join(SETS_64)}`" if args.res == 64 else "")
        + f", trained by the library's `train()` for each budget (seed {args.seed}); evaluation excluded from it",
        f"- metrics: `anerf eval` with {args.eval_n} EMA samples (random-conv `rc` and chairs feature spaces; "
        "silhouettes at 8 shared views, masks ray-cast from the meshes; 3D consistency; shapes COV / MMD / 1-NNA "
        "by Chamfer distance)", "",
        md, "",
        "The `real (reference)` row: FID / KID between two object-disjoint halves of the real chairs; semi-"
        "transparency and nn-IoU of the real masks (leave-one-out); coverage with as many samples and the 3D "
        "consistency of the meshes' renders (`bench/gan_quality.py`'s real row); shapes from two halves of the "
        "real meshes; near-copies: the fraction of real chairs whose nearest *other* real chair is within the "
        "threshold (the level of a generator that draws new chairs of the real distribution).", "",
        "## Memorisation", "",
        f"For each of {args.memo_n} samples, its nearest training chair over {SHARED_VIEWS} shared real views: by "
        "silhouettes (1 - mean IoU of opacity > 0.5 against the ray-cast masks) and by the chairs features of the "
        "renders (the real chairs rendered at those views as the training images were). A sample is a near-copy "
        "when it is at most as far from its nearest training chair as the 5th percentile of the real chairs' "
        "distances to their nearest other real chair (`anerf/eval/memorisation.py`).", "",
        "| row | threshold sil. | samples: median nearest sil. | real: median nearest-other sil. | near-copies sil. "
        "| threshold feat. | samples: median nearest feat. | real: median nearest-other feat. | near-copies feat. "
        "| distinct nearest chairs |", "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s, f = row["memorisation"]["silhouette"], row["memorisation"]["features"] or {}
        readme.append(
            f"| {row['row']} | {s['threshold']:.3f} | {s['sample_quantiles']['p50']:.3f} | "
            f"{s['real_quantiles']['p50']:.3f} | {s['near_copy_fraction']:.0%} | {fmt(f.get('threshold'), '.3g')} | "
            f"{fmt((f.get('sample_quantiles') or {}).get('p50'), '.3g')} | "
            f"{fmt((f.get('real_quantiles') or {}).get('p50'), '.3g')} | {fmt(f.get('near_copy_fraction'), '.0%')} | "
            f"{s['distinct_nearest']} of {s['objects']} |")
    readme += [
        "", "## Does the chairs feature space separate real chairs?", "",
        f"FID between two object-disjoint halves of the real chairs ({sep['half_a_images']} and "
        f"{sep['half_b_images']} images) against FID between the first half and {sep['procedural_images']} "
        "images of as many procedural chairs, prepared the same way:", "",
        "| feature space | FID real / real | FID real / procedural | ratio | KID real / real | KID real / procedural |",
        "|---|---|---|---|---|---|",
        *[f"| {k} | {sep[k]['fid_real_halves']:.3g} | {sep[k]['fid_real_procedural']:.3g} | "
          f"{fmt(sep[k]['fid_ratio'], '.2f')} | {sep[k]['kid_real_halves']:.3g} | {sep[k]['kid_real_procedural']:.3g} |"
          for k in ("random-conv", "chairs")],
        "", "## Pictures", "", "Real chairs (first view of each): ![](real_chairs.png)", "",
    ]
    for row in rows:
        n = row["row"]
        readme += [f"### {n}", "",
                   "| identities | depth | real view / sample at its pose | shape x appearance swap |",
                   "|---|---|---|---|",
                   f"| ![]({n}_identities.png) | ![]({n}_depth.png) | ![]({n}_real_poses.png) | ![]({n}_swap.png) |",
                   "", f"Orbits ![]({n}_orbit_strip.png) ([GIF]({n}_orbits.gif)); interpolation between two shape "
                   f"codes in 8 steps (one appearance code per row): ![]({n}_interpolation.png)", "",
                   f"Samples next to their nearest training chair (by silhouettes, first shared view): "
                   f"![]({n}_nearest.png)", "", f"![]({n}_memorisation.png)", ""]
    readme += ["## What the samples look like next to the real chairs", "",
               "From the numbers (each row against the `real (reference)` row):", ""]
    readme += [f"- {plain_statement(f, real)}" for f in flat]
    readme += ["", "From the pictures (looked at by hand, kept in `NOTES.md` beside this file):", ""]
    notes = out / "NOTES.md"
    if notes.is_file():  # the hand-written observations survive a rerun
        readme.append(notes.read_text())
    else:
        readme.append("(none yet: look at the pictures, write what you see into `NOTES.md` here and rerun the same "
                      "command; the finished rows are reused, so it takes a minute)")
    (out / "README.md").write_text("\n".join(readme) + "\n")
    print(md)
    log(f"-> {out / 'README.md'} ({(time.time() - t_start) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
