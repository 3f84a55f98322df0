#!/usr/bin/env bash
# Installs the model-backend libraries (transformers, diffusers) into ./.venv, WITHOUT the hub `kernels` package.
#
# Why not `pip install transformers`: transformers 5.x declares `kernels>=0.19.1,<0.20` as a hard
# requirement. That distribution's top-level import name is `kernels`, the same as this project's own
# `kernels/` package (pure JAX kernels). Both ways round break (checked with kernels 0.19.1 installed):
# from the repository root (pytest, CI) transformers sees the hub version, imports `kernels` and gets ours
# ("cannot import name 'CUDAProperties' from 'kernels'", at `from transformers import <any model>`);
# elsewhere (the `mdjax` console script: setuptools' editable finder runs after the path finder) `import
# kernels` gets the hub package instead of ours. Without it, transformers only imports it behind
# `is_kernels_available()`, which
# is False here (it finds our package and reads the version of the distribution that ships it, mdjax
# 0.1.0, outside its accepted 0.19.x; the check at the end of this script fails if that ever changes).
# from_pretrained then needs `use_kernels=False` (perception/_hf.py) or USE_HUB_KERNELS=NO (set by
# perception/outpaint.py for the CLIP/T5 encoders that diffusers loads through transformers).
# So: transformers and diffusers with --no-deps, then their real runtime requirements by name.
# The installed CPU torch is pinned by a constraints file so nothing here can pull another torch build.
# Usage: scripts/install_models.sh   (PYTHON_VENV=path/to/python to target another interpreter)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON_VENV:-.venv/bin/python}
TRANSFORMERS_VERSION=5.27.1
DIFFUSERS_VERSION=0.43.0

cons=$(mktemp)
trap 'rm -f "$cons"' EXIT
"$PY" -c 'import torch; print("torch==" + torch.__version__.split("+")[0])' >"$cons"

# A hub `kernels` left by an earlier plain install would shadow the project's package: remove it.
if "$PY" -c 'import importlib.metadata as m; m.distribution("kernels")' 2>/dev/null; then
  "$PY" -m pip uninstall -q -y kernels
fi

"$PY" -m pip install -q -c "$cons" --no-deps "transformers==$TRANSFORMERS_VERSION" "diffusers==$DIFFUSERS_VERSION"
# transformers' and diffusers' Requires-Dist, less `kernels` (torch is already installed). pip then prints
# "transformers ... requires kernels ..., which is not installed": expected, and so is a failing `pip check`.
"$PY" -m pip install -q -c "$cons" \
  "huggingface-hub>=2.4.0,<3.0" "tokenizers>=0.23.1,<0.24.0" "safetensors>=0.8.0" "regex>=2025.10.22" \
  "pyyaml>=5.1" "packaging>=20.0" "numpy>=1.17" "tqdm>=4.60" typer requests importlib_metadata filelock Pillow

"$PY" - <<'EOF'
import importlib.metadata as md
import importlib.util
from pathlib import Path

try:
    md.distribution("kernels")
except md.PackageNotFoundError:
    pass
else:
    raise SystemExit("install_models: the hub `kernels` distribution is installed; it shadows the project's kernels/")
import diffusers
import transformers
from transformers.utils.import_utils import is_kernels_available

spec = importlib.util.find_spec("kernels")
if spec is None or Path(spec.origin).resolve().parent != Path("kernels").resolve():
    raise SystemExit(f"install_models: `import kernels` resolves to {spec and spec.origin}, not the project's kernels/")
if is_kernels_available():
    raise SystemExit("install_models: transformers takes the project's kernels/ for the hub package")
print("models ready: transformers", transformers.__version__, "| diffusers", diffusers.__version__)
EOF
