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
from anerf.data.meshes.procedural_chairs import (
    BACK_STYLES,
    BASE_TYPES,
    LEG_PROFILES,
    PEDESTAL_FEET,
    SEAT_SHAPES,
    ChairParams,
    ChairPart,
    build_chair_mesh,
    build_chair_parts,
    procedural_chair,
    sample_chair_params,
)

__all__ = [
    "BACK_STYLES",
    "BASE_TYPES",
    "LEG_PROFILES",
    "PEDESTAL_FEET",
    "SEAT_SHAPES",
    "ChairParams",
    "ChairPart",
    "build_chair_mesh",
    "build_chair_parts",
    "procedural_chair",
    "sample_chair_params",
    "DEFAULT_COLOR",
    "Y_UP_TO_Z_UP",
    "MeshError",
    "MeshNormalisation",
    "load_mesh",
    "normalise_mesh",
    "rotate_y_up_to_z_up",
]
