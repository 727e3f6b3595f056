"""The ``anerf`` command line: ``anerf <command> [options]``."""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module under anerf.commands, one-line help)
COMMANDS = {
    "demo": ("demo", "the main demo: pose-sampler pictures, then procedural chairs rendered and checked"),
    "prepare": ("prepare", "render meshes or procedural chairs into nerfstudio / Blender datasets"),
    "view-poses": ("view_poses", "draw the cameras of a dataset or a pose sampler (frustums, coverage)"),
    "check-multiview": ("check_multiview", "check a prepared dataset's depth and cameras for multiview consistency"),
    "fit": ("fit", "fit a radiance field to a dataset (supervised NeRF)"),
    "render": ("render", "render RGB and depth from a fitted run (orbit or poses)"),
    "train": ("train", "train a 3D-aware generator (ANeRF) or the 2D-GAN baseline on an image collection"),
    "eval": ("eval", "evaluate a run: FID / KID / MMD and 3D consistency, or PSNR / SSIM of a fit"),
    "sample": ("sample", "sample a trained generator: identity grid, orbits, depth, shape / appearance swaps"),
    "export-mesh": ("export_mesh", "export a run's surface as a coloured mesh (PLY / OBJ / GLB), or an NDC fit's point cloud"),
    "view": ("view", "interactive viewer in the browser: a fitted scene, a generator run, or a dataset's cameras"),
    "make-chair-features": ("make_chair_features", "train the 'chairs' feature space (a CNN that knows procedural chairs)"),
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Descriptions and examples kept as written (not reflowed); ``(default: X)`` added to a flag's
    help only where it says something: not when the help already names its default, not for
    ``None`` (unset: the preset decides) or an off switch."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        default = action.default
        if "default" in help_text.lower() or default is None or default is False or default == argparse.SUPPRESS \
                or (isinstance(default, list) and not default) or isinstance(action, argparse._VersionAction):
            return help_text
        return super()._get_help_string(action)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The CLI parser; with ``only``, just that command's module is imported (fast start-up)."""
    from anerf import __version__

    parser = argparse.ArgumentParser(prog="anerf", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"anerf {__version__}")
    sub = parser.add_subparsers(dest="command", required=True,
                                help="the command (anerf COMMAND --help shows its options)")
    for name, (module, help_text) in COMMANDS.items():
        if only is not None and name != only:
            continue
        mod = importlib.import_module(f"anerf.commands.{module}")
        p = sub.add_parser(name, help=help_text, description=mod.__doc__,
                           formatter_class=HelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    only = argv[0] if argv and argv[0] in COMMANDS else None
    if argv[:1] == ["--version"]:
        only = ""  # no command module needed
    args = build_parser(only).parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
