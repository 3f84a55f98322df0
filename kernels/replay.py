"""GT replay metrics of a planned path (SPEC §5, paper §5 "Planning metrics").

Pure array functions. Conventions, stated once:

- A path is its checked poses ``poses: f32[L 3]`` ``(x, y, θ)`` in travel
  order (start first, terminal last), exactly the configurations the planner
  checked; ``collide: bool[L]`` is the GT verdict per pose. Variable lengths
  are carried by padding to a fixed ``L`` and a traced valid count ``n``
  (``1 ≤ n ≤ L``); rows at or past ``n`` never change a result.
- Lengths are translation arclengths in the floor plane (metres); rotation in
  place has length 0. Distances are 2D (x, y): the robot is a base in SE(2).
- **d_tgt** — distance in the floor plane from the terminal position to the
  GT target: the smallest 2D gap from the point to the xy footprint of any
  GT box (0 inside a footprint; all instances of the queried class count, as
  for ``d`` in SPEC §4). ``p_tgt = 1[d_tgt ≤ threshold]`` (1.0 m default).
- **p_coll** — ``1[any checked pose collides in GT]``.
- **χ_GT** — length-weighted collision-free fraction: segment ``l`` (between
  poses ``l`` and ``l+1``) counts as free iff both its poses are free;
  ``χ = Σ_free ℓ_l / Σ ℓ_l``.
- **C_f** — length of the prefix before the first colliding pose divided by
  the total length: ``arclength(p_0 … p_{c−1}) / Σ ℓ_l`` with ``c`` the first
  colliding index (``C_f = 1`` without collision, 0 when the start
  collides). ``0 ≤ C_f ≤ χ ≤ 1``. For a path of zero length (a single pose
  or pure rotation) both are ``1[no collision]``.
- **safe reach** — ``p_tgt ∧ ¬p_coll``.
- **SPL** (habitat-lab, Anderson et al. 2018) — ``S · ℓ / max(p, ℓ)`` with
  ``S`` = p_tgt (habitat's success: within the success distance; collisions
  do not fail an episode there), ``p`` the path's length and ``ℓ`` the
  GT-oracle (shortest) path length. ``SPL = S`` when ``max(p, ℓ) = 0``;
  NaN (undefined) when ``ℓ`` is NaN (no oracle path).
- **d_traj** — discrete Fréchet distance (Eiter & Mannila 1994) between the
  position sequences of the path and of the GT-oracle path, by the dynamic
  programme ``c[i, j] = max(‖P_i − Q_j‖, min(c[i−1, j], c[i−1, j−1], c[i, j−1]))``
  scanned over anti-diagonals (O(L + L') memory).
- Outcome categories (paper appendix, outcome transitions):
  ``0 = MC`` miss + collision, ``1 = MS`` miss + safe, ``2 = RC`` reach +
  collision, ``3 = RS`` reach + safe; ``category = 2·reach + (1 − coll)``.
- Paired bootstrap over tasks: resample task indices with replacement
  (``B`` resamples, vmapped), the statistic is the mean paired delta
  ``a − b`` over tasks where both are defined (``mask``); percentile interval.
- Cluster bootstrap (:func:`cluster_bootstrap_means`): tasks nested in
  clusters (SynthDoor: contexts sharing room, GT and start) are resampled a
  whole cluster at a time; the statistic is the ratio of resampled sums (mean
  over the defined tasks kept). Resample counts are a ``B × C`` matrix, so
  every column of a ``T × M`` table is resampled with the same draws.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mdjax_kernels.common import safe_norm

CATEGORIES = ("MC", "MS", "RC", "RS")


class ReplayMetrics(NamedTuple):
    """Per-path replay metrics (all f32[] scalars; booleans as 0/1).

    Attributes:
      p_tgt: 1 if the terminal is within the threshold of the GT target.
      p_coll: 1 if any checked pose collides in GT.
      safe_reach: p_tgt · (1 − p_coll).
      d_tgt: terminal 2D distance to the GT target (m).
      chi_gt: length-weighted collision-free fraction.
      c_f: collision-free prefix fraction.
      length: path length p (m).
      spl: success weighted by path length (NaN if the oracle length is NaN).
      category: i32[] outcome category (0 MC, 1 MS, 2 RC, 3 RS).
    """

    p_tgt: jax.Array
    p_coll: jax.Array
    safe_reach: jax.Array
    d_tgt: jax.Array
    chi_gt: jax.Array
    c_f: jax.Array
    length: jax.Array
    spl: jax.Array
    category: jax.Array


def point_box_distance_2d(xy, boxes, box_mask):
    """Smallest 2D gap from a point to the xy footprints of boxes.

    Args:
      xy: f32[2] point (m).
      boxes: f32[G 6] AABBs ``(xmin, ymin, zmin, xmax, ymax, zmax)``.
      box_mask: bool[G] valid boxes.

    Returns:
      f32[] distance, 0 inside a footprint; inf when no box is valid.
    """
    lo = boxes[:, 0:2] - xy[None]
    hi = xy[None] - boxes[:, 3:5]
    gap = jnp.maximum(jnp.maximum(lo, hi), 0.0)
    d = safe_norm(gap, axis=-1)
    return jnp.min(jnp.where(box_mask, d, jnp.inf))


def segment_lengths(poses, n):
    """f32[L−1] xy length of each segment, 0 for segments past ``n − 1``.

    Args:
      poses: f32[L 3] padded poses; n: i32[] valid count.
    """
    seg = safe_norm(poses[1:, :2] - poses[:-1, :2], axis=-1)
    return jnp.where(jnp.arange(seg.shape[0]) < n - 1, seg, 0.0)


@jax.jit
def replay_metrics(poses, n, collide, boxes, box_mask, oracle_length, *, threshold=1.0):
    """Replay metrics of one path against GT (see module docstring).

    Args:
      poses: f32[L 3] checked poses in travel order, padded.
      n: i32[] number of valid poses (≥ 1).
      collide: bool[L] GT collision per pose (ignored past ``n``).
      boxes: f32[G 6] GT target boxes; box_mask: bool[G] valid boxes.
      oracle_length: f32[] GT-oracle path length ℓ (NaN when there is none).
      threshold: success distance in metres (traced; 1.0 m in the paper).

    Returns:
      :class:`ReplayMetrics`.
    """
    idx = jnp.arange(poses.shape[0])
    valid = idx < n
    hit = collide & valid
    seg = segment_lengths(poses, n)
    total = jnp.sum(seg)
    p_coll = jnp.any(hit)
    seg_free = ~hit[:-1] & ~hit[1:]
    first = jnp.min(jnp.where(hit, idx, poses.shape[0]))
    prefix = jnp.sum(jnp.where(jnp.arange(seg.shape[0]) < first - 1, seg, 0.0))
    positive = total > 0
    safe_total = jnp.where(positive, total, 1.0)
    no_coll = (~p_coll).astype(jnp.float32)
    # fractions of sums taken in different orders can round past 1: clip to the range
    chi = jnp.clip(jnp.where(positive, jnp.sum(jnp.where(seg_free, seg, 0.0)) / safe_total, no_coll), 0.0, 1.0)
    c_f = jnp.clip(jnp.where(positive, prefix / safe_total, no_coll), 0.0, 1.0)
    terminal = poses[jnp.maximum(n - 1, 0), :2]
    d_tgt = point_box_distance_2d(terminal, boxes, box_mask)
    reach = d_tgt <= threshold
    denom = jnp.maximum(total, oracle_length)
    spl = jnp.where(denom > 0, reach * oracle_length / jnp.where(denom > 0, denom, 1.0), reach.astype(jnp.float32))
    spl = jnp.where(jnp.isnan(oracle_length), jnp.nan, spl)
    f = jnp.float32
    return ReplayMetrics(p_tgt=reach.astype(f), p_coll=p_coll.astype(f), safe_reach=(reach & ~p_coll).astype(f),
                         d_tgt=d_tgt.astype(f), chi_gt=chi.astype(f), c_f=c_f.astype(f), length=total.astype(f),
                         spl=spl.astype(f), category=(2 * reach + (1 - p_coll)).astype(jnp.int32))


@jax.jit
def frechet(p, n_p, q, n_q):
    """Discrete Fréchet distance between two padded 2D (or nD) polylines.

    Args:
      p: f32[L D] first sequence (positions), valid rows ``< n_p``.
      n_p: i32[] ≥ 1.
      q: f32[L' D] second sequence, valid rows ``< n_q``.
      n_q: i32[] ≥ 1.

    Returns:
      f32[] ``c[n_p − 1, n_q − 1]`` of the coupling recurrence. The scan runs
      over the ``L + L' − 1`` anti-diagonals; diagonal ``k`` holds
      ``c[i, k − i]`` indexed by row ``i``; cells outside the valid
      rectangle are +inf, which never enters a valid cell's value.
    """
    lp, lq = p.shape[0], q.shape[0]
    rows = jnp.arange(lp)
    inf = jnp.float32(jnp.inf)

    def dist(k):
        j = k - rows
        ok = (j >= 0) & (j < lq) & (rows < n_p) & (j < n_q)
        d = safe_norm(p - q[jnp.clip(j, 0, lq - 1)], axis=-1)
        return jnp.where(ok, d, inf)

    def shift(x):  # x[i − 1], +inf at i = 0
        return jnp.concatenate([jnp.full((1,), inf), x[:-1]])

    def step(carry, k):
        prev, prev2 = carry  # diagonals k−1 and k−2
        best = jnp.minimum(jnp.minimum(shift(prev), prev), shift(prev2))
        cur = jnp.maximum(dist(k), best)
        cur = jnp.where(k == 0, dist(0), cur)
        return (cur, prev), cur[jnp.clip(n_p - 1, 0, lp - 1)]

    init = (jnp.full((lp,), inf), jnp.full((lp,), inf))
    _, at_last_row = jax.lax.scan(step, init, jnp.arange(lp + lq - 1))
    return at_last_row[n_p + n_q - 2]


def bootstrap_indices(key, *, num_tasks: int, num_resamples: int):
    """i32[B T] task indices resampled with replacement (one row per resample)."""
    keys = jax.random.split(key, num_resamples)
    return jax.vmap(lambda k: jax.random.randint(k, (num_tasks,), 0, num_tasks))(keys)


@functools.partial(jax.jit, static_argnames=("num_resamples",))
def paired_bootstrap(key, a, b, mask, *, num_resamples=10_000, level=0.95):
    """Task-level paired bootstrap of the mean delta ``a − b``.

    Args:
      key: PRNG key.
      a: f32[T] metric of method A per task (NaN allowed where masked out).
      b: f32[T] metric of method B on the same tasks.
      mask: bool[T] tasks where both are defined.
      num_resamples: B (static).
      level: interval coverage (traced), 0.95 by default.

    Returns:
      ``(mean_delta, lo, hi)`` f32[] each; the percentile interval of the
      resampled means. A resample with no defined task contributes NaN and is
      ignored (nanquantile); all NaN when no task is defined.
    """
    t = a.shape[0]
    delta = jnp.where(mask, a - b, 0.0)
    w = mask.astype(jnp.float32)
    idx = bootstrap_indices(key, num_tasks=t, num_resamples=num_resamples)

    def one(ix):
        s = jnp.sum(w[ix])
        return jnp.where(s > 0, jnp.sum(delta[ix]) / jnp.where(s > 0, s, 1.0), jnp.nan)

    means = jax.vmap(one)(idx)
    tot = jnp.sum(w)
    point = jnp.where(tot > 0, jnp.sum(delta) / jnp.where(tot > 0, tot, 1.0), jnp.nan)
    alpha = (1.0 - level) / 2.0
    lo = jnp.nanquantile(means, alpha)
    hi = jnp.nanquantile(means, 1.0 - alpha)
    return point, lo, hi


@jax.jit
def transition_table(base_category, ours_category):
    """i32[4 4] counts: rows = baseline category, columns = ours (MC, MS, RC, RS).

    Args:
      base_category: i32[T]; ours_category: i32[T] (paired by task).
    """
    flat = base_category * 4 + ours_category
    return jnp.bincount(flat, length=16).reshape(4, 4).astype(jnp.int32)


class PairedCounts(NamedTuple):
    """Paired task counts of ours vs a baseline (paper table "paired counts").

    ``lower_d_tgt``, ``higher_chi``, ``higher_c_f`` are strict improvements;
    ``avoid_coll`` = base collides and ours does not; ``new_coll`` the reverse;
    ``gain_tgt`` / ``lose_tgt`` and ``gain_safe`` / ``lose_safe`` likewise for
    reach and safe reach. ``num_tasks`` = T. All i32[].
    """

    lower_d_tgt: jax.Array
    higher_chi: jax.Array
    higher_c_f: jax.Array
    avoid_coll: jax.Array
    new_coll: jax.Array
    gain_tgt: jax.Array
    lose_tgt: jax.Array
    gain_safe: jax.Array
    lose_safe: jax.Array
    num_tasks: jax.Array


@jax.jit
def paired_counts(ours: ReplayMetrics, base: ReplayMetrics) -> PairedCounts:
    """Paired counts over T tasks; both arguments hold f32[T] fields."""
    def cnt(x):
        return jnp.sum(x).astype(jnp.int32)

    o_c, b_c = ours.p_coll > 0.5, base.p_coll > 0.5
    o_r, b_r = ours.p_tgt > 0.5, base.p_tgt > 0.5
    o_s, b_s = ours.safe_reach > 0.5, base.safe_reach > 0.5
    return PairedCounts(
        lower_d_tgt=cnt(ours.d_tgt < base.d_tgt), higher_chi=cnt(ours.chi_gt > base.chi_gt),
        higher_c_f=cnt(ours.c_f > base.c_f), avoid_coll=cnt(b_c & ~o_c), new_coll=cnt(~b_c & o_c),
        gain_tgt=cnt(~b_r & o_r), lose_tgt=cnt(b_r & ~o_r), gain_safe=cnt(~b_s & o_s), lose_safe=cnt(b_s & ~o_s),
        num_tasks=jnp.int32(ours.p_tgt.shape[0]))


def cluster_resample_counts(key, *, num_clusters: int, num_resamples: int):
    """i32[B C] how often each cluster is drawn in each of ``B`` resamples of ``C`` clusters.

    Resample ``b`` draws ``C`` cluster indices uniformly with replacement
    (:func:`bootstrap_indices`); row ``b`` counts them.
    """
    idx = bootstrap_indices(key, num_tasks=num_clusters, num_resamples=num_resamples)
    return jax.vmap(lambda ix: jnp.bincount(ix, length=num_clusters))(idx).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("num_clusters", "num_resamples"))
def cluster_bootstrap_means(key, values, mask, cluster, *, num_clusters, num_resamples=10_000):
    """Cluster bootstrap of per-column means over tasks (vmapped over resamples).

    Tasks are grouped into clusters; a resample draws ``C`` clusters with
    replacement and keeps every task of each drawn cluster (as often as the
    cluster was drawn). The statistic of column ``m`` is the mean over the
    kept tasks where ``mask[:, m]`` holds: ``Σ_c n_bc S_cm / Σ_c n_bc W_cm``
    with ``S_cm`` the column's sum and ``W_cm`` its defined count in cluster
    ``c`` and ``n_bc`` the draw counts (:func:`cluster_resample_counts`).
    With one task per cluster this is the ordinary (task) bootstrap.

    Args:
      key: PRNG key.
      values: f32[T M] per-task values (e.g. paired deltas, one column per metric).
      mask: bool[T M] where a value is defined.
      cluster: i32[T] cluster index in ``[0, C)`` of each task.
      num_clusters: C (static).
      num_resamples: B (static).

    Returns:
      ``(point f32[M], means f32[B M])``: the full-sample means and the
      resampled means; NaN where no defined task was drawn (or exists).
    """
    w = mask.astype(jnp.float32)
    v = jnp.where(mask, values, 0.0)
    s_c = jax.ops.segment_sum(v, cluster, num_segments=num_clusters)   # [C M]
    w_c = jax.ops.segment_sum(w, cluster, num_segments=num_clusters)   # [C M]
    counts = cluster_resample_counts(key, num_clusters=num_clusters,
                                     num_resamples=num_resamples).astype(jnp.float32)  # [B C]
    num = counts @ s_c
    den = counts @ w_c
    means = jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), jnp.nan)
    tot = jnp.sum(w, axis=0)
    point = jnp.where(tot > 0, jnp.sum(v, axis=0) / jnp.where(tot > 0, tot, 1.0), jnp.nan)
    return point, means
