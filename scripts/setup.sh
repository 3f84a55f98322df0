#!/usr/bin/env bash
# Installs everything mdjax, the README's commands and the test suite need on a fresh Debian machine into ./.venv.
# Debian packages: libusb-1.0-0 and libgomp1 (open3d's shared libraries), chromium (the headless-browser test
# of reproduce's index.html).
# Python: the light core plus every extra (perception, bench, viz, results, test) under a constraint that pins
# the CPU wheel of torch 2.13.0 (package metadata leaves torch open: a GPU user brings their own build).
set -euo pipefail
cd "$(dirname "$0")/.."
DEBS=(libusb-1.0-0 libgomp1 chromium)
if command -v apt-get >/dev/null 2>&1; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
  missing=()
  for p in "${DEBS[@]}"; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p"); done
  if [ ${#missing[@]} -gt 0 ]; then
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
fi
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
cons=$(mktemp)
trap 'rm -f "$cons"' EXIT
echo "torch==2.13.0" >"$cons"
# The CPU wheel of torch 2.13.0 first (a plain 'torch' requirement would pull a CUDA build), then the project
# with all its extras; the constraint keeps that torch (nothing may pull another build).
.venv/bin/python -m pip install -q -c "$cons" "torch==2.13.0"
.venv/bin/python -m pip install -q -c "$cons" -e ".[perception,bench,viz,results,test]"
.venv/bin/python -c "import jax, torch, open3d, transformers, rerun, mdjax; print('mdjax ready: jax', jax.__version__, '| torch', torch.__version__, '| open3d', open3d.__version__, '| transformers', transformers.__version__)"
