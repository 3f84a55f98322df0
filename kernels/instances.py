"""Per-sample target instances and the placement distance ``d`` (SPEC §4).

For one world and a queried label:

1. The points with that label go into a fixed-capacity buffer of ``capacity``
   slots (static). When the world is label-sorted (``presorted=True``, the
   layout :class:`mdjax.Worlds` builds) this is a binary search and a slice;
   otherwise a prefix-sum compaction. The true count is returned so the host
   can detect overflow and retry with a larger buffer (as jax-md does for
   neighbour lists).
2. Each point gets the voxel index ``floor(x / voxel)`` in the world frame.
   Two points are connected when their voxels are equal or 26-neighbours
   (Chebyshev distance ≤ 1). Occupied voxels are hashed into a static local
   grid of shape ``grid`` by their index relative to the world's minimum
   voxel, modulo the grid shape; every point checks that its cell holds its
   own voxel, so any aliasing (target points spanning more voxels than the
   grid along an axis) is detected and reported, never silently merged.
   Voxels that lose their cell (far-apart instances wrapping onto the same
   cells) try three multiplicative-hash tables of the same size in turn, so
   the host's grid growth (a recompile) is needed only when a voxel loses
   all four probes.
   Components come from min-label propagation over the 26 neighbour cells
   with hooking (each node also pushes the smallest label it sees to its
   current root, as in Shiloach–Vishkin) and pointer jumping, until a fixed
   point; hooking makes the number of rounds grow like log(component size)
   in practice instead of its diameter.
3. One AABB per component. ``d`` is the smallest AABB-to-AABB Euclidean gap
   (0 when overlapping) from any component to any GT box; ``d = inf`` when the
   world has no target point. The component attaining ``d`` (ties broken by
   the smaller centre distance to the centre of GT box 0) gives the centre
   used by the placement energy.

The host wrapper (:mod:`mdjax.generative`) reads ``count`` and ``extent`` and
re-runs with a larger ``capacity`` or ``grid`` when a buffer overflowed, so
results never depend on the buffer sizes.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels.common import aabb_centre, aabb_gap, labels

_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                     if (dx, dy, dz) != (0, 0, 0)], np.int32)
_OFFSET_KEYS = (_OFFSETS[:, 0] << 20) + (_OFFSETS[:, 1] << 10) + _OFFSETS[:, 2]
_MAX_EXTENT = 1021
#: Odd multipliers of the hash tables after the local grid (Fibonacci, then two other odd constants).
_PROBE_MULTIPLIERS = (0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D)  # rel + 1 ± 1 must stay inside 10 bits
DEFAULT_GRID = (32, 32, 16)


class Placement(NamedTuple):
    """Per-sample placement statistics (leading batch axes allowed).

    Fields:
      d: f32[] smallest AABB gap to any GT box in metres (inf: no target point).
      centre: f32[3] centre of the component attaining ``d`` (NaN if none).
      detected: bool[] the world has at least one target point.
      num_instances: i32[] number of components.
      count: i32[] number of target points (overflow when > capacity).
      extent: i32[3] voxel extent of the target points.
      aliased: bool[] two occupied voxels shared a hash cell (the result is
        then invalid and the host re-runs with a larger ``grid``).
    """

    d: jax.Array
    centre: jax.Array
    detected: jax.Array
    num_instances: jax.Array
    count: jax.Array
    extent: jax.Array
    aliased: jax.Array


def _prefix_sum(x, rows: int = 128):
    """Inclusive prefix sum of ``x: i32[M]`` in two levels (cumsum within rows of
    ``rows``, then row offsets): ~2x faster than one long scan on XLA:CPU."""
    m = x.shape[0]
    blocks = jnp.pad(x, (0, (-m) % rows)).reshape(-1, rows)
    inner = jnp.cumsum(blocks, axis=1)
    offset = jnp.cumsum(inner[:, -1]) - inner[:, -1]
    return (inner + offset[:, None]).reshape(-1)[:m]


def target_slots(points, label, *, capacity: int, presorted: bool):
    """Row indices of the points with ``label``.

    Args:
      points: f32[M 4] one world.
      label: i32[] queried label.
      capacity: static number of slots P.
      presorted: static; rows are sorted by label (ascending).

    Returns:
      ``(idx i32[P], live bool[P], count i32[])``.
    """
    lab = labels(points)
    m = lab.shape[0]
    k = jnp.arange(capacity, dtype=jnp.int32)
    if presorted:
        start = jnp.searchsorted(lab, label, side="left").astype(jnp.int32)
        end = jnp.searchsorted(lab, label, side="right").astype(jnp.int32)
        count = end - start
        idx = start + k
        live = k < count
    else:
        csum = _prefix_sum((lab == label).astype(jnp.int32))
        count = csum[-1]
        # slot k holds the (k+1)-th match: a binary search in the prefix sum (no scatter)
        idx = jnp.searchsorted(csum, k + 1, side="left", method="scan").astype(jnp.int32)
        live = k < count
    return jnp.where(live, jnp.minimum(idx, m - 1), 0), live, count


def _hash2(key, size: int, mult: int = 0x9E3779B1):
    """Multiplicative hash of packed keys into ``[0, size)`` (size a power of two, ``mult`` odd)."""
    bits = int(size).bit_length() - 1
    h = key.astype(jnp.uint32) * jnp.uint32(mult)
    return (h >> jnp.uint32(32 - bits)).astype(jnp.int32)


def connected_components(xyz, live, voxel, *, grid: tuple[int, int, int] = DEFAULT_GRID):
    """26-connected components of points on a voxel grid.

    Args:
      xyz: f32[P 3] points in metres.
      live: bool[P] which slots hold points.
      voxel: f32[] voxel edge in metres (traced).
      grid: static local hash-grid shape, powers of two.

    Returns:
      ``(comp i32[P], extent i32[3], aliased bool[])``: for live slots
      ``comp[p]`` is the smallest slot index of p's component, valid unless
      ``aliased`` (two occupied voxels fell in one hash cell, which needs an
      extent larger than ``grid`` along every axis at once); ``extent`` is
      the number of voxels spanned per axis.
    """
    p = xyz.shape[0]
    ar = jnp.arange(p, dtype=jnp.int32)
    v = jnp.floor(xyz / voxel).astype(jnp.int32)
    vmin = jnp.min(jnp.where(live[:, None], v, jnp.iinfo(jnp.int32).max), axis=0)
    rel = jnp.where(live[:, None], v - vmin, 0)
    extent = jnp.max(rel, axis=0) + 1
    # packed key of (rel + 1) with 10 bits per axis; +1 keeps the -1 neighbours borrow-free
    r1 = (rel + 1) & 1023
    key = (r1[:, 0] << 20) | (r1[:, 1] << 10) | r1[:, 2]
    gx, gy, gz = grid
    ncell = gx * gy * gz

    def cell(k):  # hash cell of packed keys: the low bits of each axis (mod the grid)
        return ((((k >> 20) & (gx - 1)) * gy + ((k >> 10) & (gy - 1))) * gz) + (k & (gz - 1))

    # probe 1: the local grid (mod its shape); collision-free for compact targets
    h1 = cell(key)
    t1 = jnp.full((ncell,), -1, jnp.int32).at[jnp.where(live, h1, ncell)].max(ar, mode="drop")
    r1 = t1[h1]
    win1 = live & (key[r1] == key)
    # probes 2..: voxels that lost every earlier probe (e.g. far-apart instances that wrap onto the
    # same cells of the local grid) go to multiplicative-hash tables of the same size, one per probe,
    # with different multipliers; only a voxel that loses all of them is "aliased"
    tables = [t1]
    hashes = [cell]
    win = win1
    rep = jnp.where(win1, r1, ar)
    for mult in _PROBE_MULTIPLIERS:
        h = functools.partial(_hash2, size=ncell, mult=mult)
        lose = live & ~win
        hk = h(key)
        t = jnp.full((ncell,), -1, jnp.int32).at[jnp.where(lose, hk, ncell)].max(ar, mode="drop")
        r = t[hk]
        won = lose & (key[r] == key)
        rep = jnp.where(won, r, rep)
        win = win | won
        tables.append(t)
        hashes.append(h)
    aliased = jnp.any(live & ~win) | jnp.any(extent > _MAX_EXTENT)
    nkey = key[:, None] + jnp.asarray(_OFFSET_KEYS)[None, :]  # [P 26]
    # the neighbour voxel's canonical representative: the winner of the first probe that holds it
    nrep = jnp.full(nkey.shape, -1, jnp.int32)
    for t, h in zip(tables[::-1], hashes[::-1]):
        n = t[h(nkey)]
        ok = (n >= 0) & (key[jnp.maximum(n, 0)] == nkey)
        nrep = jnp.where(ok, n, nrep)
    nbr = jnp.where((nrep >= 0) & live[:, None], rep[jnp.maximum(nrep, 0)], rep[:, None])

    def step(state):
        lab, _ = state
        best = jnp.minimum(lab, jnp.min(lab[nbr], axis=1))  # smallest label among self and neighbours
        new = jnp.minimum(lab.at[lab].min(best), best)  # hook: push it to the current root too
        new = new[new]  # shortcut (pointer jumping)
        new = new[new]
        return new, jnp.any(new != lab)

    lab, _ = jax.lax.while_loop(lambda s: s[1], step, (rep, jnp.array(True)))
    return lab, extent, aliased


def target_extent(points, label, voxel):
    """Sizes for the buffers: ``(count i32[], extent i32[3])`` of ``label`` in one world.

    A cheap pass (one masked reduction) the host runs before
    :func:`placement` so that ``capacity`` and ``grid`` fit at the first try.
    """
    mask = labels(points) == label
    v = jnp.floor(points[:, :3] / voxel).astype(jnp.int32)
    big = jnp.iinfo(jnp.int32).max
    lo = jnp.min(jnp.where(mask[:, None], v, big), axis=0)
    hi = jnp.max(jnp.where(mask[:, None], v, -big), axis=0)
    count = jnp.sum(mask).astype(jnp.int32)
    return count, jnp.where(count > 0, hi - lo + 1, 0)


def placement(points, label, gt_boxes, gt_mask, *, voxel, capacity: int, presorted: bool = False,
              grid: tuple[int, int, int] = DEFAULT_GRID) -> Placement:
    """``d`` and the attaining centre for one world (SPEC §4).

    Args:
      points: f32[M 4] world-frame points in metres, label last; pad label -1.
      label: i32[] queried label.
      gt_boxes: f32[G 6] GT AABBs ``(xmin, ymin, zmin, xmax, ymax, zmax)``;
        box 0 is the task's instance (its centre breaks ties).
      gt_mask: bool[G] which GT boxes are real.
      voxel: f32[] instance voxel edge in metres (0.10 by default upstream).
      capacity: static target-point buffer size.
      presorted: static; ``points`` rows are sorted by label.
      grid: static hash-grid shape for the components.
    """
    idx, live, count = target_slots(points, label, capacity=capacity, presorted=presorted)
    xyz = points[idx, :3]
    comp, extent, aliased = connected_components(xyz, live, voxel, grid=grid)
    seg = jnp.where(live, comp, capacity)  # dead slots go to an extra segment
    big = jnp.float32(jnp.inf)
    lo = jax.ops.segment_min(jnp.where(live[:, None], xyz, big), seg, num_segments=capacity + 1)[:capacity]
    hi = jax.ops.segment_max(jnp.where(live[:, None], xyz, -big), seg, num_segments=capacity + 1)[:capacity]
    boxes = jnp.concatenate([lo, hi], axis=-1)
    root = live & (comp == jnp.arange(capacity))
    gap = aabb_gap(boxes[:, None, :], gt_boxes[None, :, :])  # [P G]
    gap = jnp.where(gt_mask[None, :], gap, jnp.inf)
    dcomp = jnp.where(root, jnp.min(gap, axis=1), jnp.inf)
    d = jnp.min(dcomp)
    centres = aabb_centre(boxes)
    cdist = jnp.linalg.norm(centres - aabb_centre(gt_boxes[0]), axis=-1)
    best = jnp.argmin(jnp.where(root & (dcomp == d), cdist, jnp.inf))
    detected = count > 0
    centre = jnp.where(detected, centres[best], jnp.nan)
    return Placement(d, centre, detected, jnp.sum(root).astype(jnp.int32), count, extent, aliased)


#: Worlds per step of the sequential map in :func:`placement_batch` on CPU.
CPU_MAP_BATCH = 8


def placement_batch(points, label, gt_boxes, gt_mask, *, voxel, capacity: int, presorted: bool = False,
                    grid: tuple[int, int, int] = DEFAULT_GRID, map_batch: int | None = None) -> Placement:
    """:func:`placement` over tasks and samples.

    Args:
      points: f32[T N M 4] worlds of T tasks.
      label: i32[T] queried label per task.
      gt_boxes: f32[T G 6]; gt_mask: bool[T G] (which boxes count for ``d``).
      voxel, capacity, presorted, grid: as in :func:`placement`.
      map_batch: static; the T·N worlds are visited by ``lax.map`` in groups
        of this many (each group vmapped). ``None`` picks
        :data:`CPU_MAP_BATCH` on CPU, where one vmap over every world
        batches the while loop and the scatters of the components into one
        slow program (≈ 3× slower, measured by ``experiments/bench_metrics.py``),
        and a single vmap over all worlds on accelerators. The results do not
        depend on it.

    Returns:
      :class:`Placement` with leading axes ``[T N]``.
    """
    t, n = points.shape[:2]
    if map_batch is None:
        map_batch = CPU_MAP_BATCH if jax.default_backend() == "cpu" else t * n

    def per_world(x):
        pts, lab, gb, gm = x
        return placement(pts, lab, gb, gm, voxel=voxel, capacity=capacity, presorted=presorted, grid=grid)

    rep = lambda a: jnp.repeat(a, n, axis=0)
    flat = (points.reshape(t * n, *points.shape[2:]), rep(label), rep(gt_boxes), rep(gt_mask))
    if map_batch >= t * n:
        out = jax.vmap(per_world)(flat)
    else:
        out = jax.lax.map(per_world, flat, batch_size=int(map_batch))
    return jax.tree_util.tree_map(lambda a: a.reshape((t, n) + a.shape[1:]), out)
