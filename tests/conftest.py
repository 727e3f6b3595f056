"""Shared test fixtures.

PYOPENGL_PLATFORM must be set before anything imports OpenGL (pyrender, trimesh viewers):
EGL when an EGL context can actually render, otherwise OSMesa -- probed in a subprocess by
:func:`anerf.data.render.ensure_gl_platform` (which does not import OpenGL itself). An
explicit PYOPENGL_PLATFORM is respected.
"""

from __future__ import annotations

import os

if "PYOPENGL_PLATFORM" not in os.environ:
    from anerf.data.render.gl_platform import ensure_gl_platform

    try:
        ensure_gl_platform()
    except RuntimeError as exc:  # no GL at all: the rendering tests fail with this message
        print(f"conftest: {exc}")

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


@pytest.fixture(scope="session")
def tiny_chairs(tmp_path_factory) -> Path:
    """Two procedural chairs x 6 views at 16 px (hemisphere cameras): the collection of the CLI tests."""
    from anerf.data.prepare import PrepareOptions, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    out = tmp_path_factory.mktemp("tiny_chairs") / "chairs"
    prepare_collection(procedural_sources(2), out, PrepareOptions(views=6, resolution=16, sampler="hemisphere",
                                                                    sampler_options={"radius": 2.5}),
                       show_progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    """One procedural chair x 6 views at 10 px (4 train, 2 test): the scene of the CLI fit tests."""
    from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object

    out = tmp_path_factory.mktemp("tiny_scene") / "chair"
    prepare_object(MeshSource("chair", chair_seed=5), out,
                   PrepareOptions(views=6, resolution=10, sampler="hemisphere", split=(0.67, 0.0, 0.33)))
    return out
