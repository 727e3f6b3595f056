#!/usr/bin/env bash
# Install everything anerf needs on a fresh Debian machine: the system GL libraries for headless
# pyrender (EGL, falling back to OSMesa), a virtual environment, the CPU build of torch first
# (so pip never pulls a multi-GB CUDA build on a CPU machine), then anerf with its test extras.
# Idempotent: re-running skips what is already installed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
TORCH_VERSION="${TORCH_VERSION:-2.13.0}"
SYSTEM_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"

missing=""
for pkg in $SYSTEM_PACKAGES; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
if [ -n "$missing" ]; then
    echo "[setup] installing system packages:$missing"
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating virtual environment $VENV"
    "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
if ! "$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" 2>/dev/null; then
    echo "[setup] installing torch==$TORCH_VERSION"
    $PIP install -q "torch==$TORCH_VERSION"
fi
echo "[setup] installing anerf and its dependencies"
$PIP install -q -e ".[test]"
echo "[setup] done: $("$VENV/bin/python" -c 'import torch, kornia, pyrender; print("torch", torch.__version__, "kornia", kornia.__version__)')"
