"""The gen stage on several processes: whole world sources spread over spawned workers.

Why processes and not threads: one jax process keeps ~1.3 of 2 cores busy on this pipeline (Python
between kernels, single-threaded XLA:CPU ops); two processes keep both busy. Why whole sources: a
source's shards run in order with a running maximum of the padded size M
(:func:`.generation.gen_method`), so every shape, and so every number, is the same whichever process
runs it and however many there are (tested: the files of a 2-worker run equal a 1-worker run's).

Each worker loads the benchmark once (``OUT/bench``), uses the parent's persistent compilation cache
(the command line's, or ``state/jax_cache``), runs the sources it is handed longest first, and reports
finished shards to the parent's one progress bar. A source registered only in the parent process (a test's toy source, a
notebook's) is sent to the workers pickled; one that cannot be pickled is refused by name before any
worker starts. A worker's error stops the stage (finished shards stay on disk; the run resumes).

Workers never outlive the run: an error or Ctrl-C in the parent terminates them at once (rather than
waiting for their running sources to finish), and each worker ends itself when its parent process ends
(killed, even by SIGKILL: :func:`_exit_with_parent`). Before, a killed ``mdjax reproduce`` left both
workers computing for minutes with nobody to read their results.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import queue as queue_mod
import threading
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Sequence

#: Memory one worker may need at the full settings (N = 100 worlds of ~10^4 points per task, a shard of
#: 8 tasks, the planner's grids, the compiled kernels): measured ~2 GB resident, doubled for safety.
WORKER_BYTES = 4 << 30

_STATE: dict = {}


def auto_workers(num_sources: int) -> int:
    """Workers for ``--workers 0``: one per CPU (at most 4), as many as memory allows, at most one per source."""
    from mdjax.resources import available_memory, usable_cpus

    return max(1, min(usable_cpus(), 4, num_sources, available_memory() // WORKER_BYTES))


def cost(cfg, method: str) -> float:
    """A rough relative cost of a source's pass, to start the longest first. Shaped on the synthdoor-3
    full run's seconds per source (perception 1156, room prior 985, an N = 100 scene source 600-900,
    uniform 565, a one-world baseline 100-500): N worlds (30 for a one-world source), replicates at
    0.3 each beyond the first (statistics only), x2 if planned on, x1.5 for the planner's source (four
    priors, three re-planned), x20 for perception (rendering and lifting each world)."""
    from mdjax.reproduce.config import PLAN_SOURCE, plans_by_sampler
    from mdjax.sources import SOURCES

    c = 30.0 if SOURCES.get(method).deterministic else float(max(1, cfg.samples_of(method)))
    c *= 1.0 + 0.3 * (len(cfg.replicates_of(method)) - 1)
    if method in plans_by_sampler(cfg):
        c *= 2.0
    if method == PLAN_SOURCE:
        c *= 1.5
    if method == "perception":
        c *= 20.0
    return c


def _import_registered(fn) -> bool:
    """Whether a fresh process registers ``fn`` by importing mdjax.sources and the entry-point group."""
    from importlib.metadata import entry_points

    from mdjax.sources import ENTRY_POINT_GROUP

    mods = {"mdjax.sources"} | {ep.module for ep in entry_points(group=ENTRY_POINT_GROUP)}
    return getattr(fn, "__module__", None) in mods


def _portable_sources(methods: Sequence[str]) -> bytes:
    """The sources of ``methods`` a worker would not register by itself, pickled (by reference), or a
    ValueError naming the one that cannot be sent."""
    from mdjax.sources import SOURCES

    out = {}
    for m in methods:
        src = SOURCES.get(m, field="methods")
        if _import_registered(src.fn):
            continue
        try:
            out[m] = pickle.dumps(src)
        except Exception as e:   # a lambda, a closure, a class defined in a function
            raise ValueError(f"workers: source {m!r} cannot be sent to a worker process ({type(e).__name__}: {e}); "
                             "register it at module level or run with --workers 1") from None
    return pickle.dumps(out)


def _exit_with_parent() -> None:
    """In a spawned process: a daemon thread that ends this process as soon as its parent process ends
    (the parent's sentinel, a pipe that reaches end of file when the parent is gone for any reason)."""
    parent = mp.parent_process()
    if parent is None:
        return

    def watch():
        from multiprocessing.connection import wait as wait_for

        wait_for([parent.sentinel])
        os._exit(1)   # nobody reads this process's results any more; finished shards are on disk

    threading.Thread(target=watch, name="mdjax-exit-with-parent", daemon=True).start()


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminates the pool's worker processes now (the parent is stopping on an error or Ctrl-C), instead
    of waiting for their running sources to finish. Finished shards are on disk; the run resumes."""
    procs = list((getattr(pool, "_processes", None) or {}).values())   # (shutdown forgets them)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()


def _init(out: str, cache_dir: str | None, min_compile_s: float, trace_dir: str | None, sources: bytes,
          progress_queue) -> None:
    _exit_with_parent()
    import jax

    from mdjax import trace_cache

    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
    trace_cache.activate(trace_dir)   # the parent's traced kernels (none: off, as in the parent)
    from mdjax.sources import SOURCES
    from mdjax.synthdoor.sampler import load_benchmark

    for name, blob in pickle.loads(sources).items():
        src = pickle.loads(blob)
        SOURCES.register(name, deterministic=src.deterministic, scene=src.scene, fuse_visible=src.fuse_visible,
                         needs_context=src.needs_context, replicated=src.replicated, replace=True)(src.fn)
    tasks, contexts = load_benchmark(Path(out) / "bench")
    _STATE.update(tasks=tasks, contexts=contexts, queue=progress_queue)


def _run_source(out: str, cfg, method: str) -> tuple[str, float]:
    from mdjax.reproduce.generation import _gen_run, gen_method

    tasks, contexts, q = _STATE["tasks"], _STATE["contexts"], _STATE["queue"]
    g = _gen_run(cfg, tasks)
    q.put((method, "start"))
    s = gen_method(Path(out), cfg, method, tasks, contexts, g, on_shard=lambda: q.put((method, "shard")))
    q.put((method, "done"))
    return method, s


def run_sources(out: Path, cfg, tasks, contexts, *, workers: int, progress: bool) -> dict:
    """The gen stage with whole sources on ``workers`` spawned processes (:func:`.generation.gen_method`
    each); in this process (:func:`.generation.stage_gen`) when ``workers`` <= 1 or at most one source
    has work left. Returns seconds per source."""
    import jax

    from mdjax import trace_cache
    from mdjax.reproduce.config import progress_bar
    from mdjax.reproduce.generation import _gen_run, _pending, stage_gen

    g = _gen_run(cfg, tasks)
    pending = {m: _pending(out / "state", cfg, m, g) for m in cfg.methods}
    methods = [m for m in cfg.methods if pending[m][0]]
    if workers <= 1 or len(methods) <= 1:
        return stage_gen(out, cfg, tasks, contexts, progress=progress)

    blob = _portable_sources(methods)
    order = sorted(methods, key=lambda m: -cost(cfg, m))
    total = sum(n for _, n in pending.values())
    done = total - sum(len(t) for t, _ in pending.values())
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    bar = progress_bar(total, f"gen ({workers} workers)", progress)
    bar.update(done)
    running: list[str] = []
    seconds: dict = {}
    cache_dir = jax.config.jax_compilation_cache_dir
    min_s = float(jax.config.jax_persistent_cache_min_compile_time_secs)
    trace_dir = None if trace_cache.directory() is None else str(trace_cache.directory())   # the workers' too

    def drain(timeout: float) -> None:
        try:
            while True:
                m, what = q.get(timeout=timeout)
                timeout = 0.0
                if what == "shard":
                    bar.update(1)
                elif what == "start":
                    running.append(m)
                elif m in running:
                    running.remove(m)
                bar.set_postfix_str(", ".join(running), refresh=True)
        except queue_mod.Empty:
            return

    from mdjax.devices import one_device_children

    # the worker processes fill the cores already: one host device each (mdjax.devices)
    init = (str(out), cache_dir, min_s, trace_dir, blob, q)
    with one_device_children(), ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init,
                                                    initargs=init) as pool:
        futures = {pool.submit(_run_source, str(out), cfg, m): m for m in order}
        left = set(futures)
        try:
            while left:
                drain(0.5)
                finished, left = wait(left, timeout=0, return_when=FIRST_EXCEPTION)
                for f in finished:
                    m, s = f.result()          # a worker's error stops here (finished shards stay on disk)
                    seconds[m] = s
        except BaseException:
            for f in left:
                f.cancel()
            _stop_workers(pool)
            raise
        finally:
            drain(0.0)
            bar.close()
    return {m: seconds.get(m, 0.0) for m in methods}
