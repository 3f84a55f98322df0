"""The ``perception`` world source's registration, without importing torch or open3d.

The ``mdjax.sources`` entry point names this module: every process that looks a source up (the
``mdjax reproduce`` parent, each of its gen workers, the report's side process) imports the
entry-point group, and importing :mod:`perception.synthdoor_sampler` there cost ~5 s of torch,
open3d and the chain's modules in each process, perception or not. :func:`perception_source`
imports that module on its first call instead. As before, the source is absent when the
``perception`` extra (torch, open3d) is not installed: this module raises ImportError, which the
registry skips.
"""

from __future__ import annotations

import importlib.util

from mdjax.sources import SOURCES

for _dep in ("torch", "open3d"):
    if importlib.util.find_spec(_dep) is None:
        raise ImportError(f"the perception source needs {_dep} (pip install 'mdjax[perception]')")


@SOURCES.register("perception", scene=True, fuse_visible=True)
def perception_source(task, context, num_worlds, rng, **params):
    """Render-backed perception chain (outpaint, depth, segmentation, lifting) on the room prior.

    The observation is the benchmark's stored image when the record knows its directory
    (``context["bench_dir"]``, set by :func:`mdjax.synthdoor.sampler.load_benchmark`), else
    re-rendered (identical depth and labels: ray casting is deterministic)."""
    from perception.synthdoor_sampler import perception_batch

    params.setdefault("bench_dir", context.get("bench_dir"))
    return perception_batch(context, task.object, num_worlds, rng, **params).lifted


__all__ = ["perception_source"]
