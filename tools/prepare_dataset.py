#!/usr/bin/env python
"""Dataset preparation tool: meshes or procedural chairs -> nerfstudio / Blender datasets.

A thin wrapper around ``anerf prepare`` (see ``anerf.commands.prepare``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anerf.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["prepare", *sys.argv[1:]]))
