"""The metric registry: add a metric as one pure function per world (or per task).

A metric is a pure JAX function returning a per-world (or per-task)
sufficient statistic, plus a declared reduction over worlds. Registered
metrics are vmapped over N and T, computed for every sample budget K of a
sweep (prefix reductions over the sample order), reported by
``mdjax eval gen``, and — when ``indicator=True`` — get an interval from
:mod:`mdjax.bounds`.

Example (also in the README and tested)::

    import jax.numpy as jnp
    from mdjax.registry import METRICS, TaskContext

    @METRICS.register("target_high", reduction="mean", indicator=True,
                      direction="higher")
    def target_high(points, task: TaskContext):
        \"\"\"1[some target point lies above 1 m].\"\"\"
        lab = jnp.round(points[:, 3]).astype(jnp.int32)
        return jnp.any((lab == task.label) & (points[:, 2] > 1.0))

Per-world functions take ``(points f32[M 4], task)``; per-task functions
(``level="task"``) take ``(points f32[N M 4], task)`` and return the task's
value directly (no K sweep, no interval).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp

from mdjax_kernels.common import label_mask
from mdjax_kernels.coverage import joint_hit
from mdjax_kernels.events import detected, detected_in_prism

REDUCTIONS = ("mean", "sum", "min", "max")
LEVELS = ("world", "task")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TaskContext:
    """What a metric may read about its task (one task; leading axes under vmap).

    Attributes:
      label: i32[] queried label.
      gt_boxes: f32[G 6] GT AABBs (box 0 = the task's instance).
      gt_mask: bool[G] real GT boxes.
      score_region: f32[6] Chamfer region (infinite box when none).
      polygon: f32[P 2] search polygon, CCW, padded by repeating the last
        vertex (a huge square when the task has no search volume).
      z: f32[2] search z range.
      has_volume: bool[] the task has a search volume.
      floor_label: i32[] floor label of the vocabulary.
    """

    label: jax.Array
    gt_boxes: jax.Array
    gt_mask: jax.Array
    score_region: jax.Array
    polygon: jax.Array
    z: jax.Array
    has_volume: jax.Array
    floor_label: jax.Array


@dataclasses.dataclass(frozen=True)
class Metric:
    """A registered metric (hashable, so it can be a static jit argument).

    Attributes:
      name: key in reports.
      fn: the pure per-world (or per-task) function.
      reduction: over worlds: ``mean`` | ``sum`` | ``min`` | ``max``.
      level: ``world`` (vmapped over N, swept over K) or ``task``.
      indicator: values are 0/1, so estimates get intervals.
      direction: ``higher`` or ``lower`` is better (for tables).
      requires: task fields the metric needs (e.g. ``("search_volume",)``).
      doc: one line for tables (defaults to the function's docstring).
    """

    name: str
    fn: Callable
    reduction: str = "mean"
    level: str = "world"
    indicator: bool = False
    direction: str = "higher"
    requires: tuple[str, ...] = ()
    doc: str = ""


class MetricRegistry:
    """An ordered name → :class:`Metric` table. ``METRICS`` is the default one;
    build your own to evaluate a different set."""

    def __init__(self, metrics: tuple[Metric, ...] = ()):
        self._metrics: dict[str, Metric] = {}
        for m in metrics:
            self.add(m)

    def add(self, metric: Metric) -> Metric:
        if not metric.name or not isinstance(metric.name, str):
            raise ValueError(f"metric.name: expected a non-empty string, got {metric.name!r}")
        if metric.name in self._metrics:
            raise ValueError(f"metric.name: {metric.name!r} is already registered")
        if metric.reduction not in REDUCTIONS:
            raise ValueError(f"metric {metric.name!r}.reduction: expected one of {REDUCTIONS}, got {metric.reduction!r}")
        if metric.level not in LEVELS:
            raise ValueError(f"metric {metric.name!r}.level: expected one of {LEVELS}, got {metric.level!r}")
        if metric.direction not in ("higher", "lower"):
            raise ValueError(f"metric {metric.name!r}.direction: expected 'higher' or 'lower', got {metric.direction!r}")
        if metric.indicator and (metric.level != "world" or metric.reduction != "mean"):
            raise ValueError(f"metric {metric.name!r}: an indicator must be a world-level mean")
        self._metrics[metric.name] = metric
        return metric

    def register(self, name: str, *, reduction: str = "mean", level: str = "world", indicator: bool = False,
                 direction: str = "higher", requires: tuple[str, ...] = (), doc: str | None = None):
        """Decorator: registers ``fn`` under ``name`` and returns ``fn`` unchanged."""

        def deco(fn):
            text = doc if doc is not None else (fn.__doc__ or "").strip().splitlines()[0:1]
            text = text if isinstance(text, str) else (text[0] if text else "")
            self.add(Metric(name, fn, reduction, level, indicator, direction, tuple(requires), text))
            return fn

        return deco

    def remove(self, name: str) -> None:
        self._metrics.pop(name)

    def __getitem__(self, name: str) -> Metric:
        try:
            return self._metrics[name]
        except KeyError:
            raise ValueError(f"metric {name!r} is not registered; known: {list(self._metrics)}") from None

    def __iter__(self):
        return iter(self._metrics.values())

    def __len__(self):
        return len(self._metrics)

    def names(self) -> list[str]:
        return list(self._metrics)

    def select(self, names) -> tuple[Metric, ...]:
        return tuple(self[n] for n in names)


@functools.partial(jax.jit, static_argnames=("metrics",))
def metric_values(points, task: TaskContext, *, metrics: tuple[Metric, ...]):
    """The sufficient statistics of all ``metrics`` on a batch of tasks, in one jitted call.

    Reductions over worlds (full and per budget K) are applied by the caller
    to these statistics (:func:`mdjax.generative.summarise`), so chunks and
    checkpoints store only the raw per-world values.

    Args:
      points: f32[T N M 4] worlds.
      task: :class:`TaskContext` with leading axis T.
      metrics: static tuple of :class:`Metric`.

    Returns:
      ``{name: f32[T N]}`` for world-level metrics, ``{name: f32[T]}`` for task-level ones.
    """
    out = {}
    for m in metrics:
        if m.level == "world":
            out[m.name] = jax.vmap(jax.vmap(m.fn, in_axes=(0, None)), in_axes=(0, 0))(points, task).astype(jnp.float32)
        else:
            out[m.name] = jax.vmap(m.fn, in_axes=(0, 0))(points, task).astype(jnp.float32)
    return out


# -- built-in metrics -----------------------------------------------------------

METRICS = MetricRegistry()


@METRICS.register("p_det", indicator=True, direction="higher")
def _p_det(points, task: TaskContext):
    """1[the queried class appears anywhere] (SPEC §3)."""
    return detected(points, task.label)


@METRICS.register("p_det_search_volume", indicator=True, direction="higher", requires=("search_volume",))
def _p_det_volume(points, task: TaskContext):
    """1[the queried class appears inside the search volume]."""
    return detected_in_prism(points, task.label, task.polygon, task.z)


@METRICS.register("joint_hit", indicator=True, direction="higher", requires=("search_volume",))
def _joint_hit(points, task: TaskContext):
    """1[target in the search volume and free floor in its polygon] (first-hit coverage)."""
    return joint_hit(points, task.label, task.polygon, task.z, floor_label=task.floor_label)


@METRICS.register("target_points", reduction="mean", direction="higher")
def _target_points(points, task: TaskContext):
    """Mean number of points with the queried label per sample."""
    return jnp.sum(label_mask(points, task.label))
