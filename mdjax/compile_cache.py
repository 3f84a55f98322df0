"""JAX's persistent compilation cache for the ``mdjax`` command line, on by default.

A fresh ``mdjax eval gen`` spends about half of its wall time compiling (on the real-scan
benchmark of ``experiments/bench_eval_gen.py``); with the cache, a later run of the same shapes
loads the compiled kernels from disk instead. Results do not depend on it (the cache stores
XLA executables keyed on the program, the shapes, the devices and the JAX/XLA versions).

* ``--compile-cache DIR`` or ``MDJAX_COMPILE_CACHE=DIR`` picks the directory; ``off`` turns it off.
* Default: ``$XDG_CACHE_HOME/mdjax/jax`` (``~/.cache/mdjax/jax``), without a size bound (JAX's
  least-recently-used eviction keeps access-time files that processes sharing the directory race
  on, e.g. ``reproduce``'s workers: delete the directory to reclaim the space; a run of
  ``experiments/bench_eval_gen.py`` adds a few MB). Every compiled program is stored
  (:data:`MIN_COMPILE_SECONDS` = 0): most of ``eval gen``'s ~35 programs and the planner's compile in
  well under JAX's default 1 s threshold, and together they are seconds of every cold call.
* ``mdjax reproduce`` uses the same cache (a run in a new ``OUT`` loads what an earlier one compiled);
  with the cache off it keeps one inside the run directory (``OUT/state/jax_cache``), from which it
  reloads the kernels it drops between sources.
* The command line also keeps traced kernels in ``DIR/mdjax_traces`` (:mod:`mdjax.trace_cache`): the
  persistent cache saves the compile, not the tracing and lowering that come before its lookup.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "MDJAX_COMPILE_CACHE"
MIN_COMPILE_SECONDS = 0.0
_OFF = {"off", "none", "0", "false", "no"}
_state = {"explicit": False}


def default_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mdjax" / "jax"


def configure(value: str | None) -> Path | None:
    """Turns the cache on at ``value`` (a directory, created if missing; ``off``: no cache; None: the
    default directory, unless JAX already has one configured). Returns the directory in use, or None."""
    import jax

    _state["explicit"] = value is not None
    if value is not None and value.strip().lower() in _OFF:
        return None
    if value is None and jax.config.jax_compilation_cache_dir:  # the default never replaces a set one
        return Path(jax.config.jax_compilation_cache_dir)
    path = default_dir() if value is None else Path(value).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        if _state["explicit"]:
            raise ValueError(f"--compile-cache ({ENV}): cannot create {str(path)!r}: {e}") from None
        return None  # an unwritable home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path


def explicit() -> bool:
    """Whether the user named the cache (``--compile-cache`` or ``MDJAX_COMPILE_CACHE``)."""
    return _state["explicit"]
