#!/usr/bin/env python
"""Multiview consistency check of a prepared dataset (a thin wrapper around ``anerf.commands.check_multiview``).

Prints one JSON line; exit status 0 when the dataset passes, 1 when it fails, 2 when it cannot be read.
"""

import argparse
import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from anerf.commands import check_multiview  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="check_multiview", description=check_multiview.__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    check_multiview.add_arguments(parser)
    return check_multiview.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
