"""Loading transformers models from local directories only (no hub), with clear errors."""

from __future__ import annotations

import os
from pathlib import Path

from mdjax.validate import fail

WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin", "pytorch_model.bin.index.json")


def require_transformers():
    """Imports transformers or raises ``ImportError`` naming the missing extra."""
    try:
        import transformers  # noqa: F401
    except ImportError as e:
        raise ImportError("the model backends need `transformers` (pip install 'mdjax[perception]'); "
                          "the geometry stages do not") from e
    return transformers


def check_model_dir(path, *, field: str) -> Path:
    """A local ``save_pretrained`` folder: exists, has ``config.json`` and a weights file."""
    if path is None:
        fail(field, "a local model directory", None)
    p = Path(path)
    if not p.is_dir():
        fail(field, "an existing local model directory", str(p))
    missing = []
    if not (p / "config.json").is_file():
        missing.append("config.json")
    if not any((p / w).is_file() for w in WEIGHT_FILES):
        missing.append(" or ".join(WEIGHT_FILES[::2]))
    if missing:
        fail(field, f"a complete model directory (config.json and weights) at {p}", f"missing {', '.join(missing)}")
    return p


def from_pretrained_local(cls, path, *, field: str):
    """``cls.from_pretrained(path)`` offline, in eval mode."""
    p = check_model_dir(path, field=field)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        model = cls.from_pretrained(str(p), local_files_only=True)
    except (OSError, ValueError) as e:
        raise ValueError(f"{field}: could not load {cls.__name__} from {p}: {e}") from None
    return model.eval()
