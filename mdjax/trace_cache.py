"""Traced kernels kept on disk (``jax.export``), so a new process skips tracing and lowering them.

JAX's persistent compilation cache (:mod:`mdjax.compile_cache`) stores compiled executables, but a new
process still traces every jitted kernel to Python-level jaxprs and lowers them to StableHLO before it
can look the executable up: the placement kernel takes ~0.5 s to trace and ~0.25 s to lower, against
~0.2 s to load its executable. ``mdjax reproduce --quick`` starts two worker processes that each trace
every generative and planning kernel at every bucketed shape again (py-spy, warm caches: ~73 s of the
gen stage's worker time inside jit cache misses, ~22 s of it the placement kernel).

:func:`cached` wraps a module-level jitted kernel. While a cache directory is active (:func:`active`,
which the ``mdjax`` command line and ``reproduce``'s workers open; nothing else does, so library calls
and the tests trace as before), a call

1. flattens its arguments and looks up (function, argument tree, shapes, dtypes, static arguments) in
   this process's table of loaded kernels;
2. else loads ``DIR/<key>.jaxexport`` (the :func:`jax.export.export` of the kernel at those shapes and
   the output tree), or exports and writes it (to a temporary file, then renamed);
3. runs ``jax.jit(exported.call)``: its executable goes through the persistent compilation cache
   like any other.

The key hashes the function's module and name, the text of every module of :mod:`mdjax` and
:mod:`mdjax_kernels` (any code change is a new key), the JAX and jaxlib versions, the backend and
device count, the x64 and matmul-precision settings, the argument tree (with its static metadata),
every leaf's shape, dtype and weak type, and the static arguments. A call whose tree or static
arguments print an object address (nothing stable to key on), that runs inside a trace, or whose
arrays are split over several devices, goes to the jitted kernel directly. The exported program is
the one the jitted kernel would compile (the same jaxpr, lowered once); ``tests/test_trace_cache.py``
checks the outputs are bit for bit those of the direct call, in this process and in a fresh one that
loads the file.

``MDJAX_TRACE_CACHE=off`` turns it off for the command line as well. Delete the directory to reclaim
space (~25 kB per kernel and shape: a quick reproduce writes ~50 files, ~1 MB).

Measured (one process, ``MDJAX_CPU_DEVICES=1``, ``reproduce --quick --workers 1 --no-plan --no-gate`` of 4
sources on a warm compilation cache): tracing 9.5 -> 1.3 s, lowering 5.0 -> 2.0 s, user CPU 82 -> 75 s;
on an empty compilation cache the exports cost no measurable CPU (user 140 s either way).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
from pathlib import Path

ENV = "MDJAX_TRACE_CACHE"
SUFFIX = ".jaxexport"
_OFF = {"off", "none", "0", "false", "no"}
_state: dict = {"dir": None}


def directory() -> Path | None:
    """The active cache directory, or None (every wrapped kernel then runs as its plain jitted self)."""
    return _state["dir"]


def for_compile_cache(compile_dir) -> Path | None:
    """Where traces go beside a compilation cache directory (``DIR/mdjax_traces``), or None when it is
    None or ``MDJAX_TRACE_CACHE`` is off."""
    if compile_dir is None or os.environ.get(ENV, "").strip().lower() in _OFF:
        return None
    return Path(compile_dir) / "mdjax_traces"


def _usable(path) -> Path | None:
    """``path`` created, or None for None or an unwritable directory (trace as usual rather than fail)."""
    if path is None:
        return None
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return Path(path)


@contextlib.contextmanager
def active(path):
    """Turns the cache on at ``path`` (created; None: off) for the block."""
    old = _state["dir"]
    _state["dir"] = _usable(path)
    try:
        yield _state["dir"]
    finally:
        _state["dir"] = old


def activate(path) -> None:
    """Turns the cache on at ``path`` (None: off) for the rest of the process (``reproduce``'s workers)."""
    _state["dir"] = _usable(path)


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 of the text of every module of :mod:`mdjax` and :mod:`mdjax_kernels`, with the JAX versions."""
    import jax
    import jaxlib

    import mdjax
    import mdjax_kernels

    h = hashlib.sha256(f"jax {jax.__version__} jaxlib {jaxlib.__version__}".encode())
    for pkg in (mdjax, mdjax_kernels):
        root = Path(list(pkg.__path__)[0])   # mdjax_kernels is a namespace package (no __file__)
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


_TYPES: list = []


def _types() -> list:
    """``[Tracer, jax.Array, SingleDeviceSharding, (ndarray, generic), tree_flatten, tree_unflatten]``, imported
    once (jax is imported only when a cache is active; each call then skips the import machinery)."""
    if not _TYPES:
        import jax
        import numpy as np
        from jax.sharding import SingleDeviceSharding

        _TYPES.extend([jax.core.Tracer, jax.Array, SingleDeviceSharding, (np.ndarray, np.generic),
                       jax.tree_util.tree_flatten, jax.tree_util.tree_unflatten])
    return _TYPES


def _leaf_sig(x):
    """``(shape, dtype, weak type)`` of an array leaf, ``(type name,)`` of a Python scalar, None when the
    call cannot be cached. Read from the array's abstract value (``x.aval``: ~0.1 us, where ``x.dtype``
    of a jax.Array costs ~6 us and this runs for every leaf of every call)."""
    tracer, array, single, host, _, _ = _TYPES or _types()
    if isinstance(x, tracer):
        return None   # inside an outer trace
    if isinstance(x, array):
        if type(x.sharding) is not single and len(x.sharding.device_set) > 1:
            return None   # split over devices: the key holds no sharding, so such a call is not cached
        a = x.aval
        return (a.shape, a.dtype, bool(a.weak_type))
    if isinstance(x, host):
        return (x.shape, x.dtype, False)
    if isinstance(x, (bool, int, float, complex)):
        return (type(x).__name__,)
    return None   # anything else: not cacheable


class _Cached:
    """A jitted kernel that loads its traces from :func:`directory` while one is active (module docstring)."""

    def __init__(self, jitted, static_argnames: tuple[str, ...]):
        self.jitted = jitted
        self.static = frozenset(static_argnames)
        self.loaded: dict = {}
        self.name = f"{getattr(jitted, '__module__', '?')}.{getattr(jitted, '__qualname__', repr(jitted))}"
        functools.update_wrapper(self, jitted)

    def __getattr__(self, item):  # _cache_size, lower, trace, ... of the jitted kernel
        return getattr(self.jitted, item)

    def __call__(self, *args, **kwargs):
        root = _state["dir"]
        if root is None:
            return self.jitted(*args, **kwargs)
        flatten, unflatten = (_TYPES or _types())[4:]
        if kwargs:
            static = tuple(sorted((k, v) for k, v in kwargs.items() if k in self.static))
            dynamic = {k: v for k, v in kwargs.items() if k not in self.static}
        else:
            static, dynamic = (), {}
        leaves, tree = flatten((args, dynamic))
        sig = tuple(map(_leaf_sig, leaves))
        if None in sig:   # a tracer (inside an outer trace) or an unknown leaf
            return self.jitted(*args, **kwargs)
        mem = (tree, sig, static)
        try:
            hit = self.loaded.get(mem)
        except TypeError:   # an unhashable static argument
            return self.jitted(*args, **kwargs)
        if hit is None:
            hit = self._load_or_export(root, tree, sig, static, leaves)
            if hit is None:
                return self.jitted(*args, **kwargs)
            self.loaded[mem] = hit
        call, out_tree = hit
        return unflatten(out_tree, call(*leaves))

    def _load_or_export(self, root: Path, tree, sig, static, leaves):
        import jax
        from jax import export

        text = repr((self.name, str(tree), sig, static, jax.default_backend(), jax.device_count(),
                     bool(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision)))
        if " at 0x" in text:   # an object printed by address: no stable key
            return None
        key = hashlib.sha256((code_digest() + text).encode()).hexdigest()[:40]
        path = root / f"{key}{SUFFIX}"
        if path.is_file():
            try:
                blob = path.read_bytes()
                n = int.from_bytes(blob[:8], "little")
                out_tree = pickle.loads(blob[8:8 + n])
                exp = export.deserialize(bytearray(blob[8 + n:]))
                return jax.jit(exp.call), out_tree
            except Exception:   # a truncated or foreign file: export it again below
                pass
        box = {}

        def flat(*lv):
            a, kw = jax.tree_util.tree_unflatten(tree, lv)
            out = self.jitted(*a, **kw, **dict(static))
            flat_out, box["tree"] = jax.tree_util.tree_flatten(out)
            return flat_out

        try:
            exp = export.export(jax.jit(flat))(*leaves)
            out_tree = box["tree"]
            head = pickle.dumps(out_tree)
            blob = len(head).to_bytes(8, "little") + head + bytes(exp.serialize())
        except Exception:   # not exportable (an effect, a callback, a pytree pickle cannot carry)
            return None
        from mdjax.io import atomic_path

        with contextlib.suppress(OSError), atomic_path(path) as tmp:   # unwritable: used, not kept
            tmp.write_bytes(blob)
        return jax.jit(exp.call), out_tree


def cached(jitted=None, *, static_argnames: tuple[str, ...] = ()):
    """Wraps a module-level ``jax.jit`` kernel (``static_argnames`` as given to jit) with the trace cache:
    ``cached(jax.jit(f))`` or ``@cached(static_argnames=(...))`` above ``@functools.partial(jax.jit, ...)``."""
    if jitted is None:
        return lambda j: _Cached(j, tuple(static_argnames))
    return _Cached(jitted, tuple(static_argnames))
