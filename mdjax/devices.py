"""Both cores on CPU: one JAX host device per core, and per-chunk kernels split over them.

XLA:CPU runs one compiled program on one thread for most of this project's
kernels (sorts, gathers, scatters and ``while`` loops are not split across
cores by the compiler). A process therefore exposes one *host device per
core* (``--xla_force_host_platform_device_count``, set by
:func:`configure_host_devices` when :mod:`mdjax` is imported, before JAX
starts its backend), and the task axis of each chunk of work is split across
them with ``shard_map`` (:func:`over_tasks`): every device runs the same
per-task kernels on its own tasks, so the results are those of one device,
bit for bit (each task's arithmetic is unchanged).

* ``MDJAX_CPU_DEVICES=n`` sets the count (``1``: one device, the old layout);
  default ``os.cpu_count()``. An ``XLA_FLAGS`` that already names a host
  device count is left alone, and so is a process whose JAX backend has
  already started (the count is then whatever it got).
* Only the CPU backend is split this way; on an accelerator :func:`task_mesh`
  returns ``None`` (and :func:`cpu_devices` ``[]``) and every kernel runs as
  before on the default device.
* Independent calls of one kernel (the roadmap's edge-check blocks) are dealt
  out round-robin over the devices (:func:`replicas`) instead of split by a mesh.
* Worker processes that themselves run beside each other (``reproduce
  --workers``, Ray workers) are started with ``MDJAX_CPU_DEVICES=1``: the
  processes already fill the cores.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import sys

ENV = "MDJAX_CPU_DEVICES"
_FLAG = "--xla_force_host_platform_device_count"


def requested_devices() -> int:
    """The host device count asked for by ``MDJAX_CPU_DEVICES`` (default: the core count)."""
    raw = os.environ.get(ENV, "").strip()
    if not raw:
        return max(1, os.cpu_count() or 1)
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"{ENV}: expected a positive integer, got {raw!r}") from None
    if n < 1:
        raise ValueError(f"{ENV}: expected a positive integer, got {raw!r}")
    return n


def _backend_started() -> bool:
    xb = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(xb, "_backends", None))


def configure_host_devices() -> int | None:
    """Adds the host device count to ``XLA_FLAGS`` unless it is set or JAX's backend already runs.

    Returns the count it set, or None when it left the flags alone.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags or _backend_started():
        return None
    n = requested_devices()
    if n <= 1:
        return None
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()
    return n


def task_mesh():
    """A 1-D ``Mesh`` (axis ``"tasks"``) over the local CPU devices, or None (one device, or an accelerator)."""
    devs = cpu_devices()
    return _mesh(tuple(devs)) if devs else None


@functools.lru_cache(maxsize=None)
def _mesh(devs):
    import numpy as np
    from jax.sharding import Mesh

    return Mesh(np.array(devs), ("tasks",))


def cpu_devices() -> list:
    """The local CPU devices when the backend is the CPU and has more than one, else ``[]``."""
    import jax

    if jax.default_backend() != "cpu":
        return []
    devs = jax.local_devices()
    return list(devs) if len(devs) > 1 else []


def replicas(tree, devs: list) -> list:
    """``tree`` placed on each of ``devs`` (``[tree]`` when ``devs`` is empty): inputs of independent
    calls dealt out round-robin, which JAX's asynchronous dispatch then runs side by side."""
    import jax

    if not devs:
        return [tree]
    return [jax.device_put(tree, d) for d in devs]


def num_devices(mesh) -> int:
    return 1 if mesh is None else int(mesh.devices.size)


def put(x, mesh):
    """``x`` (numpy or jax, leading task axis a multiple of the mesh size) placed with that axis split
    over ``mesh``'s first axis; unchanged without a mesh. Pytrees are placed leaf by leaf."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    if mesh is None:
        return jax.tree_util.tree_map(jax.numpy.asarray, x)
    sharding = NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding), x)


@functools.lru_cache(maxsize=None)
def _sharded(fn, mesh, num_mapped: int, num_shared: int, static: tuple):
    import jax
    from jax.sharding import PartitionSpec

    ax = PartitionSpec(mesh.axis_names[0])
    body = functools.partial(fn, **dict(static))
    specs = (ax,) * num_mapped + (PartitionSpec(),) * num_shared
    return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=specs, out_specs=ax, check_vma=False))


def over_tasks(fn, mesh, mapped: tuple, shared: tuple = (), **static):
    """``fn(*mapped, *shared, **static)`` with the leading (task) axis of every ``mapped`` pytree split
    over ``mesh`` (each device its own tasks) and ``shared`` replicated; every output leaf must have the
    task axis first. Without a mesh, a plain call. ``fn`` must be a module-level function and ``static``
    hashable: the sharded, jitted wrapper is cached on them (no retrace per call)."""
    if mesh is None:
        return fn(*mapped, *shared, **static)
    return _sharded(fn, mesh, len(mapped), len(shared), tuple(sorted(static.items())))(*mapped, *shared)


def one_device_env() -> dict:
    """The environment variables that give a child process one host device (for Ray's runtime_env)."""
    flags = re.sub(rf"\s*{_FLAG}=\d+", "", os.environ.get("XLA_FLAGS", "")).strip()
    return {ENV: "1", "XLA_FLAGS": flags}


@contextlib.contextmanager
def one_device_children():
    """Processes started inside get one host device each (``MDJAX_CPU_DEVICES=1``, and the host device
    count this module added to ``XLA_FLAGS`` taken out): for workers that run beside each other."""
    saved = {k: os.environ.get(k) for k in (ENV, "XLA_FLAGS")}
    env = one_device_env()
    os.environ[ENV] = env[ENV]
    if env["XLA_FLAGS"]:
        os.environ["XLA_FLAGS"] = env["XLA_FLAGS"]
    else:
        os.environ.pop("XLA_FLAGS", None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
