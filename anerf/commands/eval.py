"""Evaluate a run: generative metrics and 3D consistency (anerf train), PSNR / SSIM (anerf fit).

Examples::

    anerf eval runs/chairs --real data/chairs --n 256
    anerf eval runs/chairs --real data/chairs --features inception --inception-weights pt_inception-2015-12-05-6726825d.pth
    anerf eval runs/chair_fit

Feature spaces: ``random-conv`` (the offline default: a fixed-seed random network; its numbers
compare runs with each other, not with published FIDs), ``pixels`` (downsampled pixels), and
``inception`` (the FID network; weights from a file you supply, nothing is downloaded).
The report is printed and written to ``RUN/eval_<features>.json`` (or ``--json``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder of anerf train or anerf fit")
    parser.add_argument("--real", type=Path, default=None, help="real images (default: the run's training data)")
    parser.add_argument("--features", default="random-conv", choices=["random-conv", "pixels", "inception"])
    parser.add_argument("--inception-weights", default=None,
                        help="pt_inception-2015-12-05-6726825d.pth (or set ANERF_INCEPTION_WEIGHTS)")
    parser.add_argument("--n", type=int, default=256, help="samples (and real images) compared")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", choices=["latest", "best"], default="latest")
    parser.add_argument("--json", type=Path, default=None, help="where to write the report")


def run(args: argparse.Namespace) -> int:
    from anerf.data.parsers import DatasetError
    from anerf.eval.run_metrics import evaluate_run
    from anerf.io import atomic_write_json

    try:
        report = evaluate_run(args.run, args.real, features=args.features, n=args.n,
                              inception_weights=args.inception_weights, seed=args.seed, checkpoint=args.checkpoint)
    except (ValueError, FileNotFoundError, DatasetError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path = args.json or args.run / f"eval_{args.features}.json"
    atomic_write_json(path, report)
    print(json.dumps(report, indent=2))
    print(f"-> {path}", file=sys.stderr)
    return 0
