"""Fit a radiance field to a dataset (supervised NeRF, the vanilla-NeRF baseline).

Examples::

    anerf fit data/chair --out runs/chair --minutes 1      # auto: the grid preset (in the scene box; LLFF: in NDC)
    anerf fit data/chair --preset fast --out runs/chair_mlp --minutes 10
    anerf fit ../shared/data/llff_fern --preset fast --out runs/fern --minutes 15
    anerf fit ../shared/data/nerf_synthetic_lego --preset vanilla --out runs/lego --iters 2000 --downscale 8

A rerun with the same options resumes from ``RUN/checkpoints/latest.pt`` (a larger ``--iters`` /
``--minutes`` extends a finished run; other options or other data are refused, exit 2). Ctrl-C
(SIGINT) or SIGTERM writes a checkpoint and exits 130 / 143.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import device_arg, nonnegative_float, positive_float, positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", type=Path, help="Blender/nerfstudio folder or transforms json, or an LLFF folder")
    parser.add_argument("--preset", default=None,
                        help="auto (default: grid), grid (multi-resolution feature grids + tiny decoder, "
                             "packed occupancy marching; in the scene box, or in NDC for forward-facing LLFF "
                             "scenes), fast (CPU-friendly MLP) or vanilla (NeRF paper defaults)")
    parser.add_argument("--out", type=Path, required=True, help="run folder")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="YAML or JSON with the keys of RUN/config.json (a whole config.json, or its 'config' "
                             "section, complete or partial); flags override it")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--iters", type=positive_int, help="training iterations (default: the preset's; a rerun "
                        "with more extends a finished run)")
    budget.add_argument("--minutes", type=positive_float, help="wall-clock training budget (in all, over resumes)")
    parser.add_argument("--downscale", type=positive_float, default=None, help="divide the Blender image size by this")
    parser.add_argument("--rays", type=positive_int, default=None, help="rays per batch")
    parser.add_argument("--train-views", type=positive_int, default=None,
                        help="fit on N of the training views, spread evenly over the list (sparse-view runs; "
                             "the test views stay as they are)")
    parser.add_argument("--eval-every", type=positive_int, default=None,
                        help="test PSNR / SSIM every N iterations (default: the preset's)")
    parser.add_argument("--eval-views", type=positive_int, default=None,
                        help="test views rendered at each evaluation (default: the preset's)")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default=None,
                        help="bf16: autocast of the field's matmuls (compositing, losses, optimiser fp32)")
    parser.add_argument("--compile", action="store_true", default=None,
                        help="torch.compile the field (pays on GPUs; measured slower on the 2-core CPU)")
    parser.add_argument("--background", choices=["auto", "white", "black", "random", "none"], default=None,
                        help="colour behind transparent pixels of RGBA images: white, black, random (per ray), "
                             "none; auto (default): white for RGBA images, none for RGB")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's)")
    parser.add_argument("--adversarial-weight", type=nonnegative_float, default=None,
                        help="weight of a patch-GAN loss on rendered vs real patches (0: plain NeRF)")
    parser.add_argument("--device", type=device_arg, default="cpu",
                        help="cpu, cuda, cuda:1, ..., or auto (cuda when present, else cpu); cuda:LOCAL_RANK under "
                             "torchrun (default: cpu)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--tensorboard", action=argparse.BooleanOptionalAction, default=None,
                        help="TensorBoard event files in the run folder beside metrics.jsonl (default: on when the "
                             "tensorboard package is installed; --tensorboard without it is an error)")


def resolve_preset(name: str, data: Path) -> str:
    """The preset ``auto`` stands for: ``grid``, in the scene box (it reached 27.9 dB in 10 s and
    38 dB in 1 min on the benchmark chair, against 45 s and 34 dB for ``fast``:
    ``bench/results/fit_grid.md``) or, for forward-facing LLFF scenes, in NDC, where the frustum is
    a box (``bench/results/real_scenes/``). Other names pass through."""
    return "grid" if name == "auto" else name


def config_from_args(args: argparse.Namespace):
    from anerf.config import config_from_dict, fit_preset

    file_config = None
    if getattr(args, "config", None) is not None:
        from anerf.commands.config_file import read_config_file

        file_config = read_config_file(args.config, "fit")
    preset = args.preset or (file_config or {}).get("preset") or "auto"
    config = fit_preset(resolve_preset(preset, args.data))
    if file_config is not None:
        from anerf.commands.config_file import merge_config_file

        file_config = {k: v for k, v in file_config.items() if k != "preset"}  # chosen above
        config = merge_config_file(config, file_config, config_from_dict, args.config)
    if args.minutes is not None:
        config.minutes = args.minutes
        config.iters = None  # the time budget ends the run (unless --iters bounds it too)
    if args.iters is not None:
        config.iters = args.iters
    for flag, key in (("downscale", "downscale"), ("rays", "rays_per_batch"), ("train_views", "train_views"),
                      ("eval_every", "eval_every"),
                      ("eval_views", "eval_views"), ("precision", "precision"), ("compile", "compile"), ("background", "background"),
                      ("seed", "seed"), ("adversarial_weight", "adversarial_weight")):
        value = getattr(args, flag, None)
        if value is not None:
            setattr(config, key, value)
    return config


def run(args: argparse.Namespace) -> int:
    from anerf.io import dumps_strict
    from anerf.train.fit import fit

    try:
        config = config_from_args(args)
        summary = fit(args.data, args.out, config, progress=not args.quiet, device=args.device,
                      tensorboard=args.tensorboard)
    except (ValueError, OSError) as exc:  # DatasetError, RunFolderError, UnwritableOutput, FileNotFoundError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C: stopped without a checkpoint
        print("interrupted", file=sys.stderr)
        return 130
    print(dumps_strict({k: v for k, v in summary.items() if not isinstance(v, dict)} | {"derived": summary["derived"]}))
    if summary.get("interrupted"):
        print(f"interrupted by {summary['signal']}: checkpoint written; rerun the same command to resume",
              file=sys.stderr)
        return interrupted_exit_code(summary["signal"])
    return 0


def interrupted_exit_code(signal_name: str | None) -> int:
    """The shell's status of a run a signal stopped: 128 + its number (SIGINT 130, SIGTERM 143)."""
    import signal

    return 128 + int(signal.Signals[signal_name]) if signal_name else 130
