"""The staged shard runner on Ray (issue 12 §4 "Beyond one machine").

One Ray *actor* per worker holds the stage backends; each shard is one
method call on an actor, which runs :func:`perception.runner.run_shard` on
that shard's own directory — so every file is written by the runner itself,
atomically, exactly as without Ray, and each shard directory keeps its own
manifest and lock. A backend is loaded the first time a worker needs it and
stays loaded across every shard that worker runs (released when the run
ends): a worker holds every stage's model at once, so give it the memory of
all of them (``num_gpus`` per worker for the GPU ones).

Failures: an actor whose process dies (a killed worker, a lost node, an OOM
kill) is restarted up to ``max_retries`` times and the call it was running is
retried on the restarted actor. The retry runs ``run_shard`` on the same
directory again, which skips every stage output already on disk (the runner's
resume guarantee: a finished stage of a query is never recomputed, a half
written one never exists). An exception raised by a backend is not retried:
it ends the run with that error, as without Ray.

Addresses: ``"auto"`` attaches to the Ray instance this process is already
connected to, else to a running local one (``ray start --head``), else
starts a local one for the run (and shuts it down after); anything else is
passed to :func:`ray.init` as the cluster address (``ray://HOST:10001`` or
``HOST:6379``). Ray is imported only here and only when called: without
``--ray`` nothing imports it.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Sequence

from mdjax.raytools import connect, ray_module
from mdjax.validate import fail


@dataclasses.dataclass
class Shard:
    """One unit of work: ``queries`` run into ``out`` (a runner shard directory)."""

    name: str
    out: Path
    queries: list
    input_digests: dict | None = None


def _ray(field: str = "--ray"):
    return ray_module(field)


class Resident:
    """A backend loaded once per worker: ``load`` loads it the first time only, ``release`` keeps it;
    :meth:`close` releases it. Same ``name``/``config()`` as the wrapped backend (the shard's settings hash
    is the same as without Ray)."""

    def __init__(self, inner):
        self.inner, self.name, self.loaded = inner, inner.name, False

    @property
    def shared_outputs(self):
        return tuple(getattr(self.inner, "shared_outputs", ()))

    def config(self) -> dict:
        return self.inner.config()

    def load(self) -> None:
        if not self.loaded:
            self.inner.load()
            self.loaded = True

    def release(self) -> None:
        pass

    def run(self, query, inputs):
        return self.inner.run(query, inputs)

    def close(self) -> None:
        if self.loaded:
            self.inner.release()
            self.loaded = False


class ShardWorker:
    """The actor: holds the stages (as :class:`Resident`) and runs shards with them."""

    def __init__(self, stages):
        self.stages = [Resident(s) for s in stages]

    def run(self, shard: Shard, settings, stop):
        from perception.runner import run_shard

        m = run_shard(shard.queries, shard.out, self.stages, settings=settings, progress=False,
                      input_digests=shard.input_digests, stop=stop)
        return shard.name, m, os.getpid()

    def close(self) -> None:
        for s in self.stages:
            s.close()


def check_options(*, workers=None, num_cpus=1.0, num_gpus=0.0, max_retries=3) -> None:
    """The Ray options of :func:`run_shards`, each refused by its flag name (callers check them before any work)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        fail("--ray-workers", "an integer >= 1", workers)
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        fail("--ray-retries", "an integer >= 0", max_retries)
    for f, v in (("--ray-cpus", num_cpus), ("--ray-gpus", num_gpus)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            fail(f, "a number >= 0", v)


def run_shards(shards: Sequence[Shard], stages, *, address: str = "auto", workers: int | None = None,
               num_cpus: float = 1.0, num_gpus: float = 0.0, max_retries: int = 3, settings: dict | None = None,
               stop=None, progress: bool = True) -> dict[str, dict]:
    """Runs every shard on Ray, one actor call per shard, and returns ``{shard name: manifest}``.

    Args:
      shards: the shards (names and directories unique).
      stages: the backends, unloaded (each worker gets its own copy).
      address: ``"auto"`` or a cluster address (module docstring).
      workers: actors (default: as many as the cluster's CPUs allow at ``num_cpus`` each, at most one per shard).
      num_cpus, num_gpus: resources of one actor.
      max_retries: restarts of a dead actor, and retries of the shard it was running.
      settings, stop: as :func:`perception.runner.run_shard`.
      progress: a tqdm bar over the shards.

    Raises:
      ValueError: a bad argument (named), before Ray starts; or a shard's own error.
    """
    names = [s.name for s in shards]
    if not shards:
        fail("shards", "at least one shard", 0)
    if len(set(names)) != len(names) or len({str(Path(s.out).resolve()) for s in shards}) != len(shards):
        fail("shards", "unique names and directories", names)
    check_options(workers=workers, num_cpus=num_cpus, num_gpus=num_gpus, max_retries=max_retries)
    started = connect(address)
    ray = _ray()
    from ray.util import ActorPool

    try:
        if workers is None:
            cpus = float(ray.cluster_resources().get("CPU", 1.0))
            workers = max(1, min(len(shards), int(cpus // num_cpus) if num_cpus > 0 else len(shards)))
        actor = ray.remote(ShardWorker).options(max_restarts=max_retries, max_task_retries=max_retries,
                                                num_cpus=num_cpus, num_gpus=num_gpus)
        # the stages by value (small, unloaded): a restarted actor rebuilds from them (no object-store argument
        # that could be gone by then)
        actors = [actor.remote(list(stages)) for _ in range(workers)]
        pool = ActorPool(actors)
        it = pool.map_unordered(lambda a, sh: a.run.remote(sh, settings, stop), list(shards))
        if progress:
            from tqdm import tqdm

            it = tqdm(it, total=len(shards), desc="shards (ray)", unit="shard")
        out = {}
        try:
            for name, manifest, _pid in it:
                out[name] = manifest
        finally:
            for a in actors:
                try:
                    ray.get(a.close.remote())
                except Exception:  # noqa: BLE001 - a dead actor has nothing to release
                    pass
                ray.kill(a)
        return {n: out[n] for n in names}
    finally:
        if started:
            ray.shutdown()
