"""Make the weights of the ``chairs`` feature space: a small CNN that knows procedural chairs.

Renders N procedural chairs (seeds from --first-seed, 100000 by default: disjoint from the seeds
0 .. N-1 of ``anerf prepare --procedural N``) x V views over white with the project's renderer,
mostly from the 3D Chairs viewpoint prior (continuous, radius 2.5), holds out a tenth of the
chairs, trains the network to predict each chair's shape, style and colour parameters,
prints the held-out R^2 / accuracy per parameter group and writes the weights file atomically.
Examples::

    anerf make-chair-features --out out/chair_features.pt
    anerf eval runs/chairs --features chairs --feature-weights out/chair_features.pt

The defaults take about 3-5 minutes on 2 CPU cores. See :mod:`anerf.train.chair_features` (the training)
and :mod:`anerf.eval.chair_features` (the network and its weights file).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import int_at_least, nonnegative_int, positive_float, positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="weights file to write (e.g. out/chair_features.pt)")
    parser.add_argument("--chairs", type=int_at_least(2), default=4000, help="procedural chairs rendered (a tenth held out)")
    parser.add_argument("--views", type=positive_int, default=3, help="views per chair (many chairs generalise better "
                        "than many views)")
    parser.add_argument("--res", type=positive_int, default=64, help="render size (the network's input is 64 px)")
    parser.add_argument("--epochs", type=positive_int, default=14, help="passes over the training renders")
    parser.add_argument("--seed", type=int, default=0, help="viewpoints, lights, split and initialisation")
    parser.add_argument("--first-seed", type=nonnegative_int, default=100_000, help="first procedural chair seed")
    parser.add_argument("--workers", type=positive_int, default=2, help="rendering processes")
    parser.add_argument("--batch-size", type=int_at_least(2), default=128, help="renders per training step")
    parser.add_argument("--lr", type=positive_float, default=2e-3, help="Adam learning rate (cosine decay)")
    parser.add_argument("--precision", choices=["auto", "bf16", "fp32"], default="auto",
                        help="training arithmetic; auto: bf16 autocast where the CPU has AMX-bf16, else fp32")
    parser.add_argument("--threads", type=positive_int, default=1,
                        help="torch threads for training (1 was 2-4x faster than 2 on a shared 2-core machine)")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def print_summary(summary: dict) -> None:
    """The held-out metrics, per group and per parameter."""
    s = summary["seconds"]
    print(f"chair features -> {summary['path']}  ({summary['parameters']:,} parameters, "
          f"{summary['train_images']} training images, {summary['held_out_chairs']} held-out chairs)")
    print(f"time: render {s['render']:.0f} s, train {s['train']:.0f} s, total {s['total']:.0f} s")
    print(f"training loss: {summary['initial_loss']:.3f} before -> {summary['final_loss']:.3f} after "
          f"(epoch means {', '.join(f'{x:.3f}' for x in summary['epoch_losses'])})")
    for key, title in (("held_out", "held-out chairs"), ("held_out_32px", "held-out chairs through 32 px")):
        m = summary.get(key)
        if not m:
            continue
        g = m["groups"]
        print(f"{title} ({m['images']} images): shape R^2 {_fmt(g['shape_r2'])}, colour R^2 {_fmt(g['colour_r2'])}, "
              f"style accuracy {_fmt(g['style_accuracy'])} (majority class {_fmt(g['style_chance'])})")
    m = summary.get("held_out")
    if m:
        print("  R^2:      " + ", ".join(f"{k} {_fmt(v)}" for k, v in m["r2"].items()))
        print("  accuracy: " + ", ".join(f"{k} {_fmt(v)} (chance {_fmt(m['chance'][k])})"
                                         for k, v in m["accuracy"].items()))


def run(args: argparse.Namespace) -> int:
    from anerf.train.chair_features import train_chair_features
    from anerf.io import atomic_write_json, check_writable_file

    try:
        check_writable_file(args.out)
        if args.json is not None:
            check_writable_file(args.json, what="--json")
        summary = train_chair_features(args.out, chairs=args.chairs, views=args.views, res=args.res,
                                       epochs=args.epochs, seed=args.seed, workers=args.workers,
                                       first_seed=args.first_seed, batch_size=args.batch_size, lr=args.lr,
                                       precision=args.precision, threads=args.threads, show_progress=not args.quiet)
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_summary(summary)
    if args.json is not None:
        atomic_write_json(args.json, summary)
        print(f"summary -> {args.json}")
    return 0
