#!/usr/bin/env bash
# Set up everything on a fresh Debian/Ubuntu machine: system library for Open3D, a venv,
# and the project with its dev extras (which include the interop extra: pyarrow, PyAV, and the export
# extra: onnx, onnxruntime, and the scale extra: ray). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null; then SUDO="sudo"; fi
if ! ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0"; then
  $SUDO apt-get install -y libusb-1.0-0 || { $SUDO apt-get update && $SUDO apt-get install -y libusb-1.0-0; }
fi
PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[dev]'
.venv/bin/python -c "import pybullet, open3d, ompl, pinocchio, torch, torchvision, cv2, gymnasium, pyarrow, av, onnx, onnxruntime, ray; print('set-up OK: torch', torch.__version__, '| CUDA', torch.cuda.is_available())"
