"""Shared test fixtures.

PYOPENGL_PLATFORM must be set before anything imports OpenGL (pyrender, trimesh viewers):
EGL when libEGL loads, otherwise OSMesa.
"""

from __future__ import annotations

import ctypes.util
import os

if "PYOPENGL_PLATFORM" not in os.environ:
    os.environ["PYOPENGL_PLATFORM"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    env = os.environ.get("ANERF_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The read-only real-data folder (``../shared/data`` or ``$ANERF_SHARED_DATA``); skips when absent."""
    path = _shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"shared real data not found at {path} (set ANERF_SHARED_DATA to its folder)")
    return path
