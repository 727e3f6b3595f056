"""Evaluate a run: generative metrics and 3D consistency (anerf train), PSNR / SSIM (anerf fit).

Examples::

    anerf eval runs/chairs --real data/chairs --n 256
    anerf eval runs/chairs --real data/chairs --features inception --inception-weights pt_inception-2015-12-05-6726825d.pth
    anerf eval runs/chairs --real data/chairs --features chairs --feature-weights out/chair_features.pt
    anerf eval runs/chair_fit

Feature spaces: ``random-conv`` (the offline default: a fixed-seed random network; its numbers
compare runs with each other, not with published FIDs), ``pixels`` (downsampled pixels),
``inception`` (the FID network; weights from a file you supply, nothing is downloaded) and
``chairs`` (a small CNN that knows procedural chairs; weights made here by
``anerf make-chair-features --out PATH``).
For a GAN run the report also has ``"shape"``: COV / MMD / 1-NNA by Chamfer distance between meshes of
``--shapes`` identities (marching cubes at ``--shape-resolution``) and the real meshes of a prepared
collection, with the same numbers for two halves of the real set (``real_cov`` ...).
The report is printed and written to ``RUN/eval_<features>.json`` (or ``--json``). ``--resolution R``
renders a GAN run at R px (a generator trained at 32 px, at 64) against the real images at R px, into
``RUN/eval_<features>_<R>px.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from anerf.commands.arg_types import int_at_least


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder of anerf train or anerf fit")
    parser.add_argument("--real", type=Path, default=None, help="real images (default: the run's training data)")
    parser.add_argument("--features", default="random-conv", choices=["random-conv", "pixels", "inception", "chairs"],
                        help="feature space of FID / KID / MMD: random-conv (fixed-seed random network, offline), "
                             "pixels, inception (needs --feature-weights), chairs (anerf make-chair-features' network)")
    parser.add_argument("--feature-weights", default=None,
                        help="weights file of the feature space: inception: pt_inception-2015-12-05-6726825d.pth "
                             "(or ANERF_INCEPTION_WEIGHTS); chairs: the file of anerf make-chair-features "
                             "(or ANERF_CHAIR_FEATURES)")
    parser.add_argument("--inception-weights", default=None,
                        help="pt_inception-2015-12-05-6726825d.pth (or set ANERF_INCEPTION_WEIGHTS)")
    parser.add_argument("--n", type=int_at_least(2), default=256, help="samples (and real images) compared")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the latent codes, poses and real images drawn for the comparison")
    parser.add_argument("--checkpoint", choices=["latest", "best"], default="latest",
                        help="which checkpoint of RUN/checkpoints: latest or best (the best evaluation so far)")
    parser.add_argument("--json", type=Path, default=None, help="where to write the report")
    parser.add_argument("--shapes", type=int_at_least(0), default=64,
                        help="anerf train runs: identities meshed for the shape metrics (COV / MMD / 1-NNA by Chamfer "
                             "distance against as many real meshes of a prepared collection; 0: skip them)")
    parser.add_argument("--shape-resolution", type=int_at_least(8), default=64,
                        help="marching-cubes cells along the object box's longest side for the shape metrics")
    parser.add_argument("--resolution", type=int_at_least(4), default=None,
                        help="anerf train runs: render (and load the real images) at this many pixels instead of the "
                             "trained resolution (a radiance generator renders any size; the report goes to "
                             "RUN/eval_<features>_<R>px.json)")
    parser.add_argument("--supersample", type=int_at_least(1), default=None,
                        help="fit runs: s x s rays per pixel, averaged (default: the run's eval_supersample)")


def feature_weights(args: argparse.Namespace) -> str | None:
    """The weights file for ``--features`` from ``--feature-weights`` / ``--inception-weights``."""
    feature, inception = args.feature_weights, args.inception_weights
    if inception is not None and args.features != "inception":
        raise ValueError(f"--inception-weights is for --features inception, not {args.features!r} "
                         "(use --feature-weights)")
    if feature is not None and inception is not None and feature != inception:
        raise ValueError("--feature-weights and --inception-weights name different files; give one")
    weights = feature if feature is not None else inception
    if weights is not None and args.features not in ("inception", "chairs"):
        raise ValueError(f"the {args.features!r} feature space takes no weights file (--feature-weights)")
    return weights


def evaluate_run(run: str | Path, real: str | Path | None = None, *, features: str = "random-conv", n: int = 256,
                 weights: str | None = None, seed: int = 0, checkpoint: str = "latest",
                 supersample: int | None = None, shapes: int = 64, shape_resolution: int = 64,
                 resolution: int | None = None) -> dict[str, Any]:
    """The report of a run folder of ``anerf train`` (against ``real``, by default its own data) or
    ``anerf fit`` (its held-out test views): the run loaded through :mod:`anerf.train`, measured by
    :mod:`anerf.eval.model_metrics`. ``resolution``: a GAN run rendered and compared at that many pixels
    (default: its trained resolution)."""
    from anerf.eval.model_metrics import fit_metrics, gan_metrics

    run = Path(run)
    cfg = run / "config.json"
    if not cfg.is_file():
        raise FileNotFoundError(f"{run}: no config.json (not a run folder)")
    saved = json.loads(cfg.read_text())
    if n < 4:
        raise ValueError(f"--n must be at least 4 (the metrics need several samples), got {n}")
    if saved.get("kind", "fit") == "gan":
        from anerf.data.collections import load_collection
        from anerf.train.gan_run import load_run

        real = saved["data"] if real is None else real
        r, meta = load_run(run, checkpoint)
        size = r.set_output_resolution(resolution)
        collection = load_collection(real, size)
        res = gan_metrics(r.G_ema.eval(), collection, features=features, n=n, weights=weights, seed=seed,
                          chunk=r.config.render_chunk, shapes=shapes, shape_resolution=shape_resolution)
        res.update({"run": str(run), "kind": "gan", "model": r.config.model, "step": meta["step"], "real": str(real),
                    "resolution": size, "trained_resolution": r.config.resolution})
        return res
    if resolution is not None:
        raise ValueError(f"{run}: --resolution is for anerf train runs (a fit run is measured on its test views)")
    from anerf.train.fitted import load_fitted_run, render_views

    fitted = load_fitted_run(run, checkpoint, max_test_views=n)
    data = fitted.data
    ss = fitted.config.eval_supersample if supersample is None else supersample
    rgb, _, spr = render_views(fitted.model, data.test, data, fitted.background, fitted.config.render_chunk, ss)
    target = fitted.background.for_evaluation().composite_targets(data.test_rgb)[..., :3]
    return {"run": str(run), "kind": "fit", "step": fitted.step, "test_views": len(data.test), "supersample": ss,
            **fit_metrics(rgb, target, features=features, weights=weights, seed=seed), "samples_per_ray": spr}


def check_replaces_a_report(path: Path, what: str) -> None:
    """An existing file at ``path`` must be a report of this command (a JSON object naming its ``run`` and
    ``kind``); anything else (a checkpoint, the run's config.json, a user's file) is not written over.

    Raises:
        ValueError: naming the file.
    """
    if not path.exists():
        return
    try:  # a report is a few kB; a large file (a checkpoint) is not read
        old = json.loads(path.read_text()) if path.is_file() and path.stat().st_size < 2**20 else None
    except (OSError, UnicodeDecodeError, ValueError):
        old = None
    if not (isinstance(old, dict) and "run" in old and old.get("kind") in ("fit", "gan")):
        raise ValueError(f"{what} {path}: exists and is not a report of anerf eval; not written over (remove it, "
                         "or choose another path)")


def run(args: argparse.Namespace) -> int:
    from anerf.data.parsers import DatasetError
    from anerf.io import atomic_write_json, check_writable_file, dumps_strict, json_safe

    suffix = f"_{args.resolution}px" if args.resolution is not None else ""
    path = args.json or args.run / f"eval_{args.features}{suffix}.json"
    try:
        if not args.run.is_dir():
            raise FileNotFoundError(f"{args.run}: no such run folder")
        check_writable_file(path, what="--json" if args.json else "the report")  # before the work, not after
        check_replaces_a_report(path, "--json" if args.json else "the report")
        weights = feature_weights(args)
        report = evaluate_run(args.run, args.real, features=args.features, n=args.n, weights=weights,
                              seed=args.seed, checkpoint=args.checkpoint, supersample=args.supersample,
                              shapes=args.shapes, shape_resolution=args.shape_resolution,
                              resolution=args.resolution)
    except (ValueError, OSError, DatasetError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        atomic_write_json(path, json_safe(report))
    except OSError as exc:
        print(f"error: {path}: cannot write the report ({exc})", file=sys.stderr)
        print(dumps_strict(report, indent=2))
        return 2
    print(dumps_strict(report, indent=2))
    print(f"-> {path}", file=sys.stderr)
    return 0
