"""Planner-facing first-hit coverage ``C_K`` (SPEC §4, paper appendix tables
"Sample-count coverage for planner-facing joint hits").

Joint hit (a choice, written down here). The paper's hit is "the generated
target is detected and the sample passes the search-volume occupancy check"
("object appears and region has free space"). We define, for one world w,
a queried label o and a search volume V = polygon × [z0, z1]::

    hit(w) = 1[∃ valid point of label o inside V]                  (target in the volume)
           ∧ 1[∃ valid floor-labelled point whose xy is inside the polygon]
                                                                    (free floor in the region)

The floor test ignores z (floor points sit at z ≈ 0, which a search volume's
z range need not include).

Coverage over tasks t = 1..T with per-sample hits ``h_{t,i}`` (sample order
i = 1..N)::

    first_t = min{i : h_{t,i}}  (1-based; 0 here when task t has no hit)
    C_K     = (1/T) Σ_t 1[∃ i ≤ K : h_{t,i}]

computed for a whole list of K at once from the running ``any`` (a cumulative
sum over the sample axis, gathered at K − 1) — no loop over K. The median and
P90 of ``first_t`` are over tasks with a hit only, by linear interpolation
between order statistics (numpy's default ``method='linear'``, which is how
the paper's fractional P90 values such as 1.7 arise); NaN when no task has a
hit. ``mean_hits = (1/T) Σ_t Σ_i h_{t,i}`` over all tasks.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mdjax_kernels.common import labels as _labels
from mdjax_kernels.common import valid_mask
from mdjax_kernels.events import detected_in_prism, in_convex_polygon

FLOOR_LABEL = 11


def floor_in_region(points, polygon, *, floor_label=FLOOR_LABEL):
    """``1[∃ valid floor point with xy inside the polygon]`` (z ignored).

    Args:
      points: f32[M 4] one world.
      polygon: f32[P 2] counter-clockwise convex polygon (padded by repeating
        its last vertex).
      floor_label: the floor label (default 11; traced).

    Returns:
      bool[].
    """
    floor = valid_mask(points) & (_labels(points) == jnp.asarray(floor_label, jnp.int32))
    return jnp.any(floor & in_convex_polygon(points[:, :2], polygon))


def joint_hit(points, label, polygon, z, *, floor_label=FLOOR_LABEL):
    """The joint hit of one world (module docstring).

    Args:
      points: f32[M 4] one world.
      label: i32[] queried class label.
      polygon: f32[P 2] search polygon (CCW, convex, vertex-repeat padded).
      z: f32[2] search z range.
      floor_label: floor label (default 11).

    Returns:
      bool[].
    """
    return detected_in_prism(points, label, polygon, z) & floor_in_region(points, polygon, floor_label=floor_label)


def joint_hits(points, label, polygon, z, *, floor_label=FLOOR_LABEL):
    """:func:`joint_hit` for every world of one task: ``f32[N M 4] -> bool[N]``."""
    def one(w):
        return joint_hit(w, label, polygon, z, floor_label=floor_label)

    return jax.vmap(one)(points)


def first_hit_index(hits):
    """1-based index of the first hit along the last axis; 0 when there is none.

    Args:
      hits: bool[... N].

    Returns:
      i32[...].
    """
    any_hit = jnp.any(hits, axis=-1)
    return jnp.where(any_hit, jnp.argmax(hits, axis=-1) + 1, 0).astype(jnp.int32)


class Coverage(NamedTuple):
    """First-hit coverage summary.

    Attributes:
      coverage: f32[L] ``C_K`` for each requested K.
      first: i32[T] first-hit index per task (1-based; 0 = no hit).
      median_first: f32[] median of ``first`` over tasks with a hit (NaN if none).
      p90_first: f32[] 90th percentile, numpy 'linear' (NaN if none).
      mean_hits: f32[] mean number of hits per task (all tasks).
      num_with_hit: i32[] tasks with at least one hit.
    """

    coverage: jax.Array
    first: jax.Array
    median_first: jax.Array
    p90_first: jax.Array
    mean_hits: jax.Array
    num_with_hit: jax.Array


def first_hit_coverage(hits, ks):
    """``C_K`` for all K at once, plus first-hit statistics.

    Args:
      hits: bool[T N] joint hits per task and sample, in sample order.
      ks: i32[L] sample budgets, each in [1, N] (validated by the caller).

    Returns:
      :class:`Coverage`.
    """
    hit_by = jnp.cumsum(hits.astype(jnp.int32), axis=-1) > 0          # [T N]: any hit among first i+1
    coverage = jnp.mean(hit_by[:, jnp.asarray(ks, jnp.int32) - 1].astype(jnp.float32), axis=0)  # [L]
    first = first_hit_index(hits)
    with_hit = first > 0
    f = jnp.where(with_hit, first.astype(jnp.float32), jnp.nan)
    median = jnp.nanpercentile(f, 50.0, method="linear")
    p90 = jnp.nanpercentile(f, 90.0, method="linear")
    mean_hits = jnp.mean(jnp.sum(hits.astype(jnp.float32), axis=-1))
    return Coverage(coverage, first, median, p90, mean_hits, jnp.sum(with_hit.astype(jnp.int32)))
