"""Train a 3D-aware generator (ANeRF) or the 2D-GAN baseline adversarially on an image collection.

DATA is a prepared dataset (``anerf prepare``), a 3D Chairs ``rendered_chairs`` folder, or an
image folder (CelebA style: centre-cropped and resized). Examples::

    anerf train data/chairs --preset chairs-tiny --out runs/chairs --minutes 10
    anerf train data/rendered_chairs --preset chairs64 --out runs/chairs64 --device cuda
    anerf train data/celeba --preset celeba64 --out runs/celeba
    anerf train data/chairs --preset chairs-tiny --model gan2d --out runs/chairs_2d --minutes 10
    anerf train data/chairs --preset chairs-tiny-mlp --out runs/chairs_mlp --minutes 10   # the GRAF-like MLP
    anerf train data/chairs --model platonicgan --out runs/chairs_platonic --minutes 10   # its own recipe
    anerf train data/chairs --model hologan --out runs/chairs_hologan --minutes 10
    anerf train data/chairs --preset chairs-tiny --set full_frames=false --set patch_size=16 --out runs/abl

A rerun with the same options resumes from ``RUN/checkpoints/latest.pt`` (a larger ``--iters`` /
``--minutes`` extends a finished run; other options or other data are refused, exit 2); Ctrl-C
(SIGINT) or SIGTERM writes a checkpoint before stopping and exits 130 / 143.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import device_arg, nonnegative_int, positive_float, positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", type=Path, help="prepared dataset, rendered_chairs folder, or image folder")
    parser.add_argument("--preset", default=None,
                        help="chairs-tiny (tri-planes, D sees the silhouette, CPU minutes; the default; needs masks), "
                             "chairs-tiny-rgb (the same, D sees RGB only: image folders), chairs-tiny-mlp (GRAF-like "
                             "MLP, CPU), chairs64 (GRAF, GPU), chairs64-triplane (GPU), celeba64; the baselines' recipes "
                             "chairs-tiny-platonicgan / chairs-tiny-hologan (CPU), chairs64-platonicgan / "
                             "chairs64-hologan (GPU) -- the default for --model platonicgan / hologan")
    parser.add_argument("--out", type=Path, required=True, help="run folder")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="YAML or JSON with the keys of RUN/config.json (a whole config.json, or its 'config' "
                             "section, complete or partial); --set and flags override it")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--iters", type=positive_int, help="training iterations (default: the preset's; a rerun "
                        "with more extends a finished run)")
    budget.add_argument("--minutes", type=positive_float, help="wall-clock training budget (in all, over resumes)")
    from anerf.config import canonical_model
    from anerf.models.gan.registry import available_models

    parser.add_argument("--model", type=canonical_model, choices=available_models(), default=None,
                        help="generator: triplane (EG3D-style planes), mlp (GRAF-style MLP; 'anerf' is its old name), "
                             "gan2d (2D baseline), platonicgan (voxel-grid baseline), hologan (rotated feature "
                             "volume baseline)")
    parser.add_argument("--batch-size", type=positive_int, default=None,
                        help="images per step, the global batch under torchrun (default: the preset's)")
    parser.add_argument("--resolution", type=positive_int, default=None, help="training image size")
    parser.add_argument("--max-images", type=positive_int, default=None, help="use at most this many real images")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default=None,
                        help="bf16: autocast of the field's matmuls (compositing, losses, optimiser fp32)")
    parser.add_argument("--compile", action="store_true", default=None,
                        help="torch.compile the field (pays on GPUs; measured slower on the 2-core CPU)")
    parser.add_argument("--no-positional-encoding", action="store_true", help="ablation: raw xyz into the field")
    parser.add_argument("--no-latent", action="store_true", help="ablation: one shared field, no latent code")
    parser.add_argument("--no-adversarial", action="store_true",
                        help="ablation (posed data): no discriminator, MSE to real views rendered at their poses")
    parser.add_argument("--eval-every", type=nonnegative_int, default=None, help="KID / MMD every N steps (0: never)")
    parser.add_argument("--features", default="random-conv", help="feature space of the training-time KID")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override a config value, e.g. --set triplane.solid_start=false --set blur_sigma=0 "
                             "(repeatable; keys as in RUN/config.json)")
    parser.add_argument("--device", type=device_arg, default="cpu",
                        help="cpu, cuda, cuda:1, ..., or auto (cuda when present, else cpu) (default: cpu)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--tensorboard", action=argparse.BooleanOptionalAction, default=None,
                        help="TensorBoard event files in the run folder beside metrics.jsonl (default: on when the "
                             "tensorboard package is installed; --tensorboard without it is an error)")


def config_from_args(args: argparse.Namespace):
    """The run's :class:`~anerf.config.GanConfig`: preset < ``--config`` file < ``--set`` < flags, then
    what the model implies (its registry spec's ``normalize``), checked (``ValueError`` naming the setting)."""
    from anerf.config import MODEL_PRESETS, apply_overrides, canonical_model, gan_config_from_dict, gan_preset
    from anerf.models.gan.registry import model_spec

    file_config = None
    if getattr(args, "config", None) is not None:
        from anerf.commands.config_file import read_config_file

        file_config = read_config_file(args.config, "gan")
    model = canonical_model(getattr(args, "model", None) or (file_config or {}).get("model") or "")
    preset = args.preset or (file_config or {}).get("preset") or MODEL_PRESETS.get(model, "chairs-tiny")
    config = gan_preset(preset)
    if file_config is not None:
        from anerf.commands.config_file import merge_config_file

        file_config = {k: v for k, v in file_config.items() if k != "preset"}  # chosen above
        config = merge_config_file(config, file_config, gan_config_from_dict, args.config)
    apply_overrides(config, list(getattr(args, "overrides", None) or []))
    if args.minutes is not None:
        config.minutes = args.minutes
        config.iters = None  # the time budget ends the run (unless --iters bounds it too)
    if args.iters is not None:
        config.iters = args.iters
    for flag, key in (("model", "model"), ("batch_size", "batch_size"), ("resolution", "resolution"),
                      ("max_images", "max_images"), ("precision", "precision"), ("compile", "compile"), ("eval_every", "eval_every"),
                      ("seed", "seed")):
        value = getattr(args, flag, None)
        if value is not None:
            setattr(config, key, value)
    if args.resolution is not None and config.patch_size > config.resolution:
        config.patch_size = config.resolution
    if args.no_positional_encoding:
        config.use_positional_encoding = False
    if args.no_latent:
        config.use_latent = False
    if getattr(args, "no_adversarial", False):
        config.adversarial = False
    config.model = canonical_model(config.model)  # --set model=anerf: the MLP's old name
    model_spec(config.model).normalize(config)
    if config.full_frames:
        config.patch_size = config.resolution
        config.min_scale = config.max_scale = 1.0
    return config.validate(min_iters=1)  # a command-line run trains at least one step, as --iters


def run(args: argparse.Namespace) -> int:
    from anerf.commands.fit import interrupted_exit_code
    from anerf.io import dumps_strict
    from anerf.train.adversarial import train

    try:
        config = config_from_args(args)
        summary = train(args.data, args.out, config, progress=not args.quiet, device=args.device,
                        feature_space=args.features, tensorboard=args.tensorboard)
    except (ValueError, OSError) as exc:  # DatasetError, RunFolderError, UnwritableOutput, FileNotFoundError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C: stopped without a checkpoint
        print("interrupted", file=sys.stderr)
        return 130
    print(dumps_strict({k: v for k, v in summary.items() if not isinstance(v, dict)}))
    if summary.get("interrupted"):
        print(f"interrupted by {summary['signal']}: checkpoint written; rerun the same command to resume",
              file=sys.stderr)
        return interrupted_exit_code(summary["signal"])
    return 0
