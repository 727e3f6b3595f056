#!/usr/bin/env bash
# Install everything anerf needs, without root where the machine allows it:
#   1. a virtual environment ($VENV, default .venv) -- needs no root;
#   2. torch first, the CPU build on machines without a GPU (so pip never pulls a multi-GB CUDA
#      build there): $TORCH_INDEX_URL if set, else a local wheel (pip's find-links / wheelhouse),
#      else the CPU wheel index (no nvidia-smi, Linux) or PyPI's default wheel (GPU machines, macOS);
#   3. anerf with its test, tensorboard and viewer extras (ANERF_EXTRAS, default "test,tensorboard,viewer";
#      TensorBoard adds ~57 MB and viser, the browser viewer of anerf view, ~45 MB to a ~1.5 GB environment;
#      "test" alone leaves both out: runs log metrics.jsonl only and anerf view says what to install);
#   4. headless OpenGL for the mesh renderer (scripts/setup_gl.sh): probes EGL, then OSMesa, and
#      installs Debian packages only when neither works -- never with ANERF_SKIP_SYSTEM_PACKAGES=1.
# Idempotent: re-running skips what is already installed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
TORCH_VERSION="${TORCH_VERSION:-2.13.0}"
TORCH_INDEX_URL="${TORCH_INDEX_URL:-}"
CPU_INDEX_URL="https://download.pytorch.org/whl/cpu"
ANERF_EXTRAS="${ANERF_EXTRAS:-test,tensorboard,viewer}"

if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating virtual environment $VENV"
    "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
if ! "$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" 2>/dev/null; then
    if [ -n "$TORCH_INDEX_URL" ]; then
        echo "[setup] installing torch==$TORCH_VERSION from $TORCH_INDEX_URL"
        $PIP install -q "torch==$TORCH_VERSION" --index-url "$TORCH_INDEX_URL"
    elif $PIP install -q --no-index --no-deps "torch==$TORCH_VERSION" 2>/dev/null; then
        echo "[setup] installed torch==$TORCH_VERSION from a local wheel; its dependencies from the index"
        $PIP install -q "torch==$TORCH_VERSION"
    elif [ "$(uname -s)" = "Linux" ] && ! command -v nvidia-smi >/dev/null 2>&1; then
        echo "[setup] installing torch==$TORCH_VERSION (CPU build, $CPU_INDEX_URL: no GPU found)"
        $PIP install -q "torch==$TORCH_VERSION" --index-url "$CPU_INDEX_URL"
    else
        echo "[setup] installing torch==$TORCH_VERSION (PyPI's default build)"
        $PIP install -q "torch==$TORCH_VERSION"
    fi
fi
echo "[setup] installing anerf and its dependencies"
$PIP install -q -e ".[$ANERF_EXTRAS]"
bash scripts/setup_gl.sh "$VENV/bin/python"
echo "[setup] done: $("$VENV/bin/python" -c 'import torch, kornia; print("torch", torch.__version__, "kornia", kornia.__version__, "cuda" if torch.cuda.is_available() else "cpu")')"
