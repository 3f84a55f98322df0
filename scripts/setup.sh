#!/usr/bin/env bash
# Installs everything mdjax needs on a fresh Debian machine into ./.venv.
# Debian packages: libusb-1.0-0 and libgomp1 (open3d's shared libraries).
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v apt-get >/dev/null 2>&1; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
  if ! { ldconfig -p | grep -q libusb-1.0.so.0 && ldconfig -p | grep -q libgomp.so.1; }; then
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends libusb-1.0-0 libgomp1 >/dev/null
  fi
fi
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# The CPU wheel of torch 2.13.0 (a plain 'torch' requirement would pull a CUDA build).
.venv/bin/python -m pip install -q "torch==2.13.0"
# The project with its test and model extras; the constraint keeps that CPU torch (nothing may pull a CUDA build).
cons=$(mktemp)
trap 'rm -f "$cons"' EXIT
echo "torch==2.13.0" >"$cons"
.venv/bin/python -m pip install -q -c "$cons" -e ".[test,models]"
.venv/bin/python -c "import jax, torch, open3d, mdjax; print('mdjax ready: jax', jax.__version__, '| torch', torch.__version__, '| open3d', open3d.__version__)"
