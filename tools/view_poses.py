#!/usr/bin/env python
"""Pose-sampling sanity viewer (a thin wrapper around ``anerf view-poses``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anerf.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["view-poses", *sys.argv[1:]]))
