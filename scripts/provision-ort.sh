#!/usr/bin/env bash
# Provisions ONNX Runtime 1.31.1 from the `onnxruntime` wheel on PyPI (never a CDN), plus the
# Python tools the cross-checks use (onnx, numpy, nuscenes-devkit), into .venv/, and places the shared library
# next to the binaries in target/release/ so they run from a plain shell.
# A user-supplied ORT_DYLIB_PATH (e.g. a GPU build) takes precedence at run time.
set -euo pipefail
cd "$(dirname "$0")/.."
ORT_VERSION=1.31.1
venv=.venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import onnxruntime, onnx, numpy; assert onnxruntime.__version__ == '$ORT_VERSION'" 2>/dev/null; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    "onnxruntime==$ORT_VERSION" "onnx==1.23.2" "numpy<3"
fi
# The official nuScenes devkit, for the check that generated datasets load unchanged. It pins
# numpy<2 and pulls packages its two constructors never import, hence --no-deps plus its real needs.
if ! "$venv/bin/python" -c "import nuscenes.nuscenes, nuscenes.map_expansion.map_api" 2>/dev/null; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps "nuscenes-devkit==1.2.0"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    "opencv-python-headless==5.1.0.95" "matplotlib==3.11.2" "scikit-learn==1.9.1" "pillow==13.0.0" \
    "pyquaternion==0.9.9" "tqdm==4.70.1" "descartes==1.1.0" "shapely==2.0.7" "cachetools==8.0.5"
fi
lib=$("$venv/bin/python" - <<PY
import glob, os, onnxruntime
d = os.path.join(os.path.dirname(onnxruntime.__file__), "capi")
print(sorted(glob.glob(os.path.join(d, "libonnxruntime.so.$ORT_VERSION")))[0])
PY
)
mkdir -p target/release
cp -u "$lib" "target/release/libonnxruntime.so.$ORT_VERSION"
echo "ONNX Runtime $ORT_VERSION: target/release/libonnxruntime.so.$ORT_VERSION${ORT_DYLIB_PATH:+ (ORT_DYLIB_PATH=$ORT_DYLIB_PATH takes precedence)}"
