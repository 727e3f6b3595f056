"""Meshes: loading any trimesh-readable file, normalisation into [-1, 1]^3, procedural chairs."""

from anerf.data.meshes.loading import (
    DEFAULT_COLOR,
    Y_UP_TO_Z_UP,
    MeshError,
    MeshNormalisation,
    load_mesh,
    normalise_mesh,
    rotate_y_up_to_z_up,
)

__all__ = [
    "DEFAULT_COLOR",
    "Y_UP_TO_Z_UP",
    "MeshError",
    "MeshNormalisation",
    "load_mesh",
    "normalise_mesh",
    "rotate_y_up_to_z_up",
]
