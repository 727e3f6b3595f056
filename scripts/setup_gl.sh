#!/usr/bin/env bash
# Headless OpenGL for pyrender (only `anerf prepare`, `anerf make-chair-features` and the mesh
# renderer need it; training and fitting on existing data never import GL).
#
#   scripts/setup_gl.sh [PYTHON]      PYTHON: an interpreter with anerf installed (default .venv/bin/python)
#
# 1. Probe: render 8x8 pixels with PYOPENGL_PLATFORM=egl, then osmesa (anerf.data.render.gl_platform),
#    whatever provides the libraries (the distribution, a GPU driver's EGL, conda-forge mesalib).
# 2. Only when neither works and ANERF_SKIP_SYSTEM_PACKAGES is not 1: install the Debian packages with
#    apt-get (as root, or through sudo when it needs no password), then probe again.
# 3. Still nothing: print the routes without root and exit 0 -- the rest of anerf works without GL
#    (set ANERF_REQUIRE_GL=1 to make this an error instead).
set -uo pipefail
PY="${1:-.venv/bin/python}"
SYSTEM_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"

probe() {
    "$PY" - <<'EOF'
import sys
from anerf.data.render.gl_platform import probe_gl_platform
for platform in ("egl", "osmesa"):
    ok, why = probe_gl_platform(platform)
    if ok:
        print(platform)
        sys.exit(0)
    print(f"[setup] headless GL: {platform} does not render ({why})", file=sys.stderr)
sys.exit(1)
EOF
}

if platform=$(probe); then
    echo "[setup] headless GL works: PYOPENGL_PLATFORM=$platform"
    exit 0
fi

if [ "${ANERF_SKIP_SYSTEM_PACKAGES:-0}" != "1" ] && command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
            SUDO="sudo -n"
        else
            SUDO="none"
        fi
    fi
    if [ "$SUDO" != "none" ]; then
        echo "[setup] installing system packages: $SYSTEM_PACKAGES"
        $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $SYSTEM_PACKAGES
        if platform=$(probe); then
            echo "[setup] headless GL works: PYOPENGL_PLATFORM=$platform"
            exit 0
        fi
    else
        echo "[setup] not root and sudo needs a password: system packages not installed"
    fi
fi

cat <<EOF
[setup] no headless OpenGL: anerf prepare / make-chair-features (mesh rendering) will not run;
[setup] anerf fit, train, eval, sample and render on existing datasets do not need it.
[setup] Routes (README, "Install without root"):
[setup]   root:      apt-get install -y $SYSTEM_PACKAGES
[setup]   no root:   conda install -c conda-forge mesalib, then
[setup]              export LD_LIBRARY_PATH=\$CONDA_PREFIX/lib:\$LD_LIBRARY_PATH PYOPENGL_PLATFORM=osmesa
[setup]   GPU:       the NVIDIA driver's EGL works as is (PYOPENGL_PLATFORM=egl)
[setup] then run scripts/setup_gl.sh again to check.
EOF
if [ "${ANERF_REQUIRE_GL:-0}" = "1" ]; then
    exit 1
fi
exit 0
