"""Provenance of JSON outputs: which code, which settings and which inputs made a result file.

Every JSON result mdjax writes carries one ``"provenance"`` object, made here:

* ``mdjax``, ``jax``, ``jaxlib``, ``numpy``, ``python``: versions of the code that ran;
* ``command``: the command line path (``"mdjax eval gen"``) or the API entry that wrote it;
* ``settings``: the command's settings (inside a typer/click command: every parsed option, defaults
  included, so two files compare field by field);
* ``inputs``: per named input, its path, size and SHA-256 (a folder: the SHA-256 of its files' relative
  paths and digests, in sorted order);
* ``inputs_digest``: one SHA-256 over the named input digests (``name=sha256`` lines, sorted), the value
  to compare when asking "were these two results computed from the same data?".

:func:`stamp` adds that object to a result dict; :func:`record` builds it alone.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import os
import platform
from collections.abc import Mapping
from pathlib import Path

_CHUNK = 1 << 20


def mdjax_version() -> str:
    """The installed distribution's version (``pyproject.toml``), ``"unknown"`` when not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mdjax")
    except PackageNotFoundError:  # pragma: no cover - running from a tree that was never pip-installed
        return "unknown"


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes, or of a folder's sorted ``relative path, file digest`` pairs."""
    p = Path(path)
    h = hashlib.sha256()
    if p.is_dir():
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            h.update(f"{f.relative_to(p).as_posix()}\0{file_digest(f)}\n".encode())
        return h.hexdigest()
    with open(p, "rb") as fh:
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def _jsonable(v):
    if isinstance(v, enum.Enum):
        return _jsonable(v.value)
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _jsonable(dataclasses.asdict(v))
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and v != v:  # NaN is not JSON
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if hasattr(v, "tolist"):  # numpy scalars and arrays
        return _jsonable(v.tolist())
    return str(v)


def _click_context():
    """The running command's context: typer >= 0.2x vendors click as ``typer._click``; older typer uses click."""
    for name in ("typer._click.globals", "click.globals"):
        try:
            mod = __import__(name, fromlist=["get_current_context"])
        except ImportError:
            continue
        ctx = mod.get_current_context(silent=True)
        if ctx is not None:
            return ctx
    return None


def record(*, command: str | None = None, settings: Mapping | None = None,
           inputs: Mapping[str, str | os.PathLike | None] | None = None) -> dict:
    """The provenance object (module docstring).

    Args:
      command: what wrote the file; default: the running CLI command's path (``"mdjax eval plan"``), else
        ``"python"``.
      settings: the settings to record; default: the running CLI command's parsed parameters.
      inputs: ``name -> path`` of the files or folders the result was computed from (``None`` values are
        skipped); a missing path is an error naming it.
    """
    import jax
    import numpy as np

    ctx = _click_context()
    if command is None:
        command = ctx.command_path if ctx is not None else "python"
    if settings is None:
        settings = dict(ctx.params) if ctx is not None else {}
    named = {}
    for name, path in sorted((inputs or {}).items()):
        if path is None:
            continue
        p = Path(path)
        if not p.exists():
            raise ValueError(f"provenance: input {name!r} does not exist: {p}")
        size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size
        named[name] = {"path": str(p), "bytes": int(size), "sha256": file_digest(p)}
    total = hashlib.sha256("".join(f"{k}={v['sha256']}\n" for k, v in named.items()).encode()).hexdigest()
    try:
        import jaxlib

        jaxlib_version = jaxlib.__version__
    except (ImportError, AttributeError):  # pragma: no cover
        jaxlib_version = None
    return {
        "mdjax": mdjax_version(), "jax": jax.__version__, "jaxlib": jaxlib_version, "numpy": np.__version__,
        "python": platform.python_version(), "command": command, "settings": _jsonable(settings),
        "inputs": named, "inputs_digest": total,
    }


def stamp(result: Mapping, **kwargs) -> dict:
    """``result`` with a ``"provenance"`` entry (:func:`record` with ``kwargs``); ``result`` is not changed."""
    if not isinstance(result, Mapping):
        raise TypeError(f"provenance: a JSON object (dict) result is needed, got {type(result).__name__}")
    return {**result, "provenance": record(**kwargs)}


__all__ = ["file_digest", "mdjax_version", "record", "stamp"]
