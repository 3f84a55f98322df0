"""mdjax's kernels (import name `mdjax_kernels`) and the Hugging Face `kernels` package live in one process.

Runs a fresh interpreter twice, from the repository root and from an unrelated directory, because the
clash it guards against depends on the working directory (sys.path[0]).
"""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import importlib.util, json, sys
sys.path.insert(0, '')
import mdjax, mdjax_kernels.common
out = {"ours": mdjax_kernels.common.__file__}
spec = importlib.util.find_spec("kernels")
out["kernels"] = None if spec is None else spec.origin
if spec is not None and spec.origin is not None:
    import kernels
    out["hub_has_get_kernel"] = hasattr(kernels, "get_kernel")
try:
    from transformers import SegformerConfig, SegformerForSemanticSegmentation  # noqa: F401
    out["transformers"] = True
except ImportError as exc:
    out["transformers"] = repr(exc)
print(json.dumps(out))
"""


@pytest.mark.parametrize("where", ["root", "elsewhere"])
def test_mdjax_kernels_and_hub_kernels_coexist(where, tmp_path):
    pytest.importorskip("transformers")
    cwd = ROOT if where == "root" else tmp_path
    res = subprocess.run([sys.executable, "-c", PROBE], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    import json

    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert Path(out["ours"]).resolve() == (ROOT / "kernels" / "common.py").resolve()
    assert out["transformers"] is True
    # The hub package (a dependency of transformers 5.x) must be the one `import kernels` finds, not our folder.
    assert out["kernels"] is not None and "site-packages" in out["kernels"], out
    assert out["hub_has_get_kernel"] is True


def test_kernels_folder_is_not_a_regular_package():
    assert not (ROOT / "kernels" / "__init__.py").exists()
