"""The ``anerf`` command line: ``anerf <command> [options]``."""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module under anerf.commands, one-line help)
COMMANDS = {
    "demo": ("demo", "run the main demo job (currently: sample camera poses and draw the sanity pictures)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="anerf", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in COMMANDS.items():
        mod = importlib.import_module(f"anerf.commands.{module}")
        p = sub.add_parser(name, help=help_text, description=mod.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
