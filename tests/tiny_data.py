"""Tiny prepared collections for the trainers' tests (importable: conftest puts tests/ on sys.path)."""

from __future__ import annotations

from pathlib import Path


def prepare_posed_chairs(out: Path, objects: int, views: int, resolution: int) -> Path:
    """Procedural chairs at 3D Chairs-style cameras (radius 2.5, continuous angles) into ``out``."""
    from anerf.data.prepare import PrepareOptions, procedural_sources
    from anerf.data.prepare_collection import prepare_collection

    prepare_collection(procedural_sources(objects), out, PrepareOptions(
        views=views, resolution=resolution, sampler="chairs3d", sampler_options={"radius": 2.5, "mode": "continuous"}),
        show_progress=False)
    return out
