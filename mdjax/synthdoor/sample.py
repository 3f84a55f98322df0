"""``mdjax synthdoor sample``: a registered world source (:data:`mdjax.sources.SOURCES`) over every
task of a SynthDoor benchmark, into a worlds file (``points`` f32[T N M 4], ``task_ids``).

Worlds are padded to :func:`mdjax.worlds.bucket_size` of the largest world unless ``max_points``
caps them (:func:`mdjax.sources.cap_world`: excess hypothesis rows dropped uniformly at random, the
fused visible rows never). A deterministic source (one hypothesis) writes N = 1. Memory is
T·N·M·16 bytes: choose N and ``max_points`` for the machine.
"""

from __future__ import annotations

import numpy as np

from mdjax.sources import SOURCES
from mdjax.synthdoor.sampler import load_benchmark
from mdjax.worlds import bucket_size, pad_clouds


def sample_benchmark(bench_dir, method: str, *, num_samples: int = 100, seed: int = 0, max_points: int | None = None,
                     progress: bool = True, **params):
    """Runs a registered world source (:data:`mdjax.sources.SOURCES`) over every task of a benchmark.

    Args:
      bench_dir: a directory written by :func:`mdjax.synthdoor.generator.write_benchmark`.
      method: a source name (``SOURCES.names()``: ``room_prior``, ``noisy_oracle``, the baselines,
        ``perception`` when the perception package is installed).
      num_samples: N worlds per task (>= 1); a deterministic source (one hypothesis) writes N = 1.
      seed: sampler seed (task t draws from ``SeedSequence([seed, t])``).
      max_points: optional cap M on points per world (:func:`mdjax.sources.cap_world`).
      **params: the source's own keywords (noisy oracle ``miss``, ``jitter``; room prior ``conditioned``).

    Returns:
      ``(points f32[T N M 4], task_ids list[T])``.
    """
    SOURCES.get(method)
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples: expected an int >= 1, got {num_samples!r}")
    tasks, contexts = load_benchmark(bench_dir)
    it = list(enumerate(tasks))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"synthdoor sample {method}", unit="task")
    per_task = []
    for t, task in it:
        cid = task.task_id.split("_", 1)[0]
        rec = contexts.get(cid)
        if rec is None:
            raise ValueError(f"task {task.task_id!r}: no context {cid!r} in contexts.jsonl")
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), t]))
        per_task.append(SOURCES.worlds(method, task, rec, num_samples, rng, max_points=max_points, **params))
    m = max(len(w) for ws in per_task for w in ws)
    m = max_points if max_points is not None else bucket_size(m)
    points = np.stack([pad_clouds(ws, m) for ws in per_task])
    return points, [t.task_id for t in tasks]


def write_samples(bench_dir, method: str, out, **kwargs) -> dict:
    """:func:`sample_benchmark` then an atomic worlds ``.npz`` (:func:`mdjax.io.save_worlds`)."""
    from mdjax.io import save_worlds

    points, ids = sample_benchmark(bench_dir, method, **kwargs)
    save_worlds(out, points, task_ids=ids)
    return {"worlds": str(out), "method": method, "shape": list(points.shape), "bytes": int(points.nbytes)}


__all__ = ["sample_benchmark", "write_samples"]
