"""Shared array helpers: the one validity mask, labels, AABB geometry."""

from __future__ import annotations

import importlib
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp

PAD_LABEL = -1


def bucket_size(m: int, *, minimum: int = 256) -> int:
    """Host helper: rounds a count up to the next size in {2^k, 1.5·2^k}.

    Padding static buffers to these sizes bounds the number of distinct
    shapes (and so jit recompiles) to about two per octave, with at most 50 %
    slack.
    """
    if m <= minimum:
        return minimum
    p = 1 << (int(m) - 1).bit_length()  # next power of two >= m
    return (3 * p) // 4 if (3 * p) // 4 >= m else p


def labels(points):
    """Integer labels of ``points: f32[... M 4]`` -> ``i32[... M]``."""
    return jnp.round(points[..., 3]).astype(jnp.int32)


def valid_mask(points):
    """The validity mask: ``points: f32[... M 4]`` -> ``bool[... M]``.

    A row is valid iff its label is not the padding label (-1). This is the
    only place in the project that decides what padding is.
    """
    return labels(points) != PAD_LABEL


def label_mask(points, label):
    """``bool[... M]``: valid rows whose label equals ``label`` (traced int)."""
    return labels(points) == jnp.asarray(label, jnp.int32)


def aabb_gap(a, b):
    """Euclidean gap between axis-aligned boxes; 0 when they overlap.

    Args:
      a: f32[... 6] box ``(xmin, ymin, zmin, xmax, ymax, zmax)`` in metres.
      b: f32[... 6] box, broadcast against ``a``.

    Returns:
      f32[...] ``‖max(0, a_min − b_max, b_min − a_max)‖₂`` per axis.
    """
    lo = jnp.maximum(a[..., :3] - b[..., 3:], b[..., :3] - a[..., 3:])
    gap = jnp.maximum(lo, 0.0)
    # The barrier keeps XLA from contracting the squares into FMAs differently in
    # differently partitioned programs, so sharded and unsharded runs agree bit for bit.
    sq = jax.lax.optimization_barrier(gap * gap)
    return jnp.sqrt(sq[..., 0] + sq[..., 1] + sq[..., 2])


def aabb_centre(box):
    """``f32[... 6]`` box -> ``f32[... 3]`` centre."""
    return 0.5 * (box[..., :3] + box[..., 3:])


def safe_norm(x, *, axis=-1):
    """Euclidean norm with a finite gradient at 0 (the "double where")."""
    sq = jnp.sum(x * x, axis=axis)
    nz = sq > 0
    return jnp.where(nz, jnp.sqrt(jnp.where(nz, sq, 1.0)), 0.0)


#: Values of a ``backend`` argument that picks between a jitted kernel and its compiled host twin (numba):
#: ``"auto"`` the twin on the CPU backend when numba is installed, else the kernel; ``"jax"`` always the
#: kernel; ``"numba"`` always the twin. Both give the same bits (each twin's tests).
TWIN_BACKENDS = ("auto", "jax", "numba")


def host_twin(backend: str, *, module: str):
    """Host helper: the twin module ``mdjax_kernels.<module>`` when ``backend`` resolves to it, else None (a
    ValueError names a bad value; ``"numba"`` without numba raises the ImportError)."""
    if backend not in TWIN_BACKENDS:
        raise ValueError(f"backend: one of {TWIN_BACKENDS}, got {backend!r}")
    if backend == "jax" or (backend == "auto" and jax.default_backend() != "cpu"):
        return None
    try:
        return importlib.import_module(f"mdjax_kernels.{module}")
    except ImportError:
        if backend == "numba":
            raise
        return None


#: ``[pid, ThreadPoolExecutor | None, its threads]``: :func:`on_threads`' process-wide pool.
_POOL = [0, None, 0]
_POOL_LOCK = threading.Lock()


def _pool(size: int) -> ThreadPoolExecutor:
    """A thread pool of at least ``size`` threads, made again after a fork (a forked child has none of its
    parent's threads) or when more threads are needed."""
    with _POOL_LOCK:
        pid, pool, most = _POOL
        if pool is None or pid != os.getpid() or most < size:
            if pool is not None and pid == os.getpid():
                pool.shutdown(wait=False)
            pool = ThreadPoolExecutor(max_workers=size, thread_name_prefix="mdjax-host")
            _POOL[:] = [os.getpid(), pool, size]
        return pool


def on_threads(worker, args, *, threads: int) -> None:
    """Host helper: ``worker(*args, w, threads)`` for every ``w < threads``, ``w = 0`` on the calling thread
    and the others on a process-wide pool (for nogil numba workers writing disjoint outputs, as the
    placement twin and the perception kernels do); returns when all are done, re-raising a worker's error."""
    if threads <= 1:
        worker(*args, 0, 1)
        return
    futures = [_pool(threads - 1).submit(worker, *args, w, threads) for w in range(1, threads)]
    try:
        worker(*args, 0, threads)
    finally:
        for f in futures:
            f.result()
