"""Ray for the evaluations and the perception runner (issue 12 §4): connect once, run a list of
remote calls with retries and a progress bar, results in order.

Addresses: ``"auto"`` attaches to the Ray instance this process is already connected to, else to a
running local one (``ray start --head``), else starts a local one for the run (the caller shuts it
down when :func:`connect` says it started it); anything else is passed to :func:`ray.init` as the
cluster address (``ray://HOST:10001`` or ``HOST:6379``). Ray is imported only here and only when
called: without ``--ray`` nothing imports it (``tests/test_light_core.py``).
"""

from __future__ import annotations

from typing import Callable, Sequence

from mdjax.validate import fail


def ray_module(field: str = "--ray"):
    """The ``ray`` package, or an error naming ``field`` when it is not installed."""
    try:
        import ray
    except ImportError:
        ray = None
    if ray is None:
        fail(field, "the ray package (pip install 'mdjax[ray]')", "not installed")
    return ray


def connect(address: str, *, field: str = "--ray") -> bool:
    """Connects this process to Ray (module docstring); returns True when it started a local instance."""
    if not isinstance(address, str) or not address.strip():
        fail(field, "'auto' or a Ray cluster address (ray://HOST:10001, HOST:6379)", repr(address))
    ray = ray_module(field)
    if ray.is_initialized():
        return False
    from mdjax.devices import one_device_env

    # Ray runs a worker per core: one JAX host device each (mdjax.devices)
    env = {"env_vars": one_device_env()}
    if address == "auto":
        try:
            ray.init(address="auto", include_dashboard=False, log_to_driver=False, runtime_env=env)
            return False
        except ConnectionError:
            ray.init(include_dashboard=False, log_to_driver=False, runtime_env=env)
            return True
    try:
        ray.init(address=address, log_to_driver=False, runtime_env=env)
    except (ConnectionError, ValueError, RuntimeError) as e:
        fail(field, "the address of a running Ray cluster", f"{address!r} ({e})")
    return False


def run_remote(address: str, fn: Callable, calls: Sequence[tuple], *, shared: Sequence = (), desc: str,
               progress: bool = True, max_retries: int = 3, field: str = "--ray") -> list:
    """``[fn(*call, *shared) for call in calls]`` as Ray tasks (each retried up to ``max_retries`` times on
    a lost worker), in the order of ``calls``; ``shared`` values are put in the object store once. A
    ``ValueError`` raised inside a task is raised again here as a ``ValueError``. A local instance this
    call started is shut down at the end."""
    from tqdm.auto import tqdm

    started = connect(address, field=field)
    ray = ray_module(field)
    try:
        remote = ray.remote(max_retries=max_retries)(fn)
        refs_shared = [ray.put(v) for v in shared]
        refs = [remote.remote(*call, *refs_shared) for call in calls]
        pending, bar = list(refs), tqdm(total=len(refs), desc=desc, unit="task", disable=not progress)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            bar.update(len(done))
        bar.close()
        try:
            return ray.get(refs)
        except ray.exceptions.RayTaskError as e:
            raise ValueError(str(e.cause) if isinstance(e.cause, ValueError) else str(e)) from None
    finally:
        if started:
            ray.shutdown()
