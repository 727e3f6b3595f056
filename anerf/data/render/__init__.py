"""Offscreen rendering of meshes into anerf cameras (pyrender + trimesh ray casting).

Nothing here imports OpenGL at import time: :func:`ensure_gl_platform` chooses EGL or OSMesa
first, and :class:`MeshRenderer` imports pyrender after it.
"""

from anerf.data.render.gl_platform import APT_PACKAGES, ensure_gl_platform, probe_gl_platform
from anerf.data.render.raycast import as_trimesh, pixel_rays, render_depth_raycast
from anerf.data.render.renderer import (
    BACKGROUNDS,
    DEPTH_MODES,
    LightSetup,
    MeshRenderer,
    RenderOutput,
    measure_depth_sample_offset,
)

__all__ = [
    "APT_PACKAGES",
    "BACKGROUNDS",
    "DEPTH_MODES",
    "LightSetup",
    "MeshRenderer",
    "RenderOutput",
    "as_trimesh",
    "ensure_gl_platform",
    "measure_depth_sample_offset",
    "pixel_rays",
    "probe_gl_platform",
    "render_depth_raycast",
]
