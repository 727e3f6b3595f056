"""Choose the headless OpenGL platform (EGL, else OSMesa) before OpenGL is imported.

PyOpenGL reads ``PYOPENGL_PLATFORM`` once, on the first ``import OpenGL``; unset, it looks for
a display and fails on a headless machine. After that import the platform cannot change in
this process, so candidate platforms are probed in *subprocesses* (each creates and renders
with a tiny pyrender ``OffscreenRenderer``) and the first that works is written to
``os.environ`` -- where child processes (DataLoader workers) inherit it -- and cached.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Sequence

__all__ = ["ensure_gl_platform", "probe_gl_platform", "APT_PACKAGES"]

APT_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
_DEFAULT_CANDIDATES = ("egl", "osmesa")
_cached: str | None = None

# Runs in a fresh interpreter: the platform is set before anything imports OpenGL.
_PROBE = """
import os, sys
os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
import numpy as np
import pyrender
r = pyrender.OffscreenRenderer(8, 8)
s = pyrender.Scene()
s.add(pyrender.IntrinsicsCamera(8.0, 8.0, 4.0, 4.0), pose=np.eye(4))
color, depth = r.render(s)
assert color.shape[:2] == (8, 8) and depth.shape == (8, 8)
r.delete()
"""


def probe_gl_platform(platform: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Try an 8 x 8 offscreen render with ``PYOPENGL_PLATFORM=platform`` in a subprocess.

    Returns:
        ``(ok, message)``; ``message`` is the tail of the subprocess's stderr on failure.
    """
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE, platform], env=env, capture_output=True,
                              text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timed out after {timeout:.0f} s"
    if proc.returncode == 0:
        return True, ""
    lines = (proc.stderr or proc.stdout).strip().splitlines()
    return False, lines[-1] if lines else f"exit status {proc.returncode}"


def ensure_gl_platform(candidates: Sequence[str] = _DEFAULT_CANDIDATES) -> str:
    """Make sure ``PYOPENGL_PLATFORM`` names a working headless platform and return it.

    * An explicit ``PYOPENGL_PLATFORM`` (set by the user, a test conftest, or an earlier call)
      is respected without probing: it may already be in use by an imported OpenGL.
    * Otherwise, if OpenGL is not imported yet, each of ``candidates`` (EGL, then OSMesa) is
      probed in a subprocess and the first that renders is set in ``os.environ``.
    * The answer is cached for the process.

    Raises:
        RuntimeError: OpenGL was imported before a platform was chosen, or no candidate works
            (the message names what was tried, why it failed, and the apt packages to install).
    """
    global _cached
    env = os.environ.get("PYOPENGL_PLATFORM")
    if env:
        _cached = env
        return env
    if _cached is not None:  # someone removed the variable after we chose; put it back
        os.environ["PYOPENGL_PLATFORM"] = _cached
        return _cached
    if "OpenGL" in sys.modules:
        raise RuntimeError(
            "OpenGL was imported before PYOPENGL_PLATFORM was set, so it is bound to a display "
            "platform; call anerf.data.render.ensure_gl_platform() (or set PYOPENGL_PLATFORM=egl / "
            "osmesa) before importing pyrender, trimesh's viewer or OpenGL.")
    failures = []
    for platform in candidates:
        ok, why = probe_gl_platform(platform)
        if ok:
            os.environ["PYOPENGL_PLATFORM"] = platform
            _cached = platform
            return platform
        failures.append(f"{platform}: {why}")
    raise RuntimeError(
        "no headless OpenGL platform works; tried " + "; ".join(failures)
        + f". Install the system libraries: apt-get install -y {APT_PACKAGES}")
