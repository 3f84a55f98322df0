"""The CPU fast paths of :mod:`mdjax_kernels.instances` give the results of the kernel they replaced.

The kernel as it was before them (at 77ec5f4) is kept below, verbatim, as the frozen reference
(its module-level functions here; ``K.*`` is the kernel under test: the voxel graph with 26 hashed
lookups per point, min-label propagation with hooking and pointer jumping over the ``[P, 26]``
neighbour lists). The tests compare every :class:`Placement`
field bit for bit (floats by their bit patterns, NaN included) on random blobs, instances touching
at voxel boundaries, worlds with losers and aliasing (small hash grids), empty worlds, worlds at and
over capacity and bench_metrics-like rooms (aliased worlds: count, extent and the flag only), through :func:`placement`, :func:`placement_batch` (CPU
groups, one group, the accelerator layout) and :func:`connected_components`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mdjax_kernels import instances as K
from mdjax_kernels.common import aabb_centre, aabb_gap, labels
from mdjax_kernels.instances import Placement

# ---- the frozen reference (kernels/instances.py at 77ec5f4, unchanged but for the Placement import) ----

_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                     if (dx, dy, dz) != (0, 0, 0)], np.int32)
_MAX_EXTENT = 1021
DEFAULT_GRID = (32, 32, 16)


def _prefix_sum(x, rows: int = 128):
    """Inclusive prefix sum of ``x: i32[M]`` in two levels (cumsum within rows of
    ``rows``, then row offsets): ~2x faster than one long scan on XLA:CPU."""
    m = x.shape[0]
    blocks = jnp.pad(x, (0, (-m) % rows)).reshape(-1, rows)
    inner = jnp.cumsum(blocks, axis=1)
    offset = jnp.cumsum(inner[:, -1]) - inner[:, -1]
    return (inner + offset[:, None]).reshape(-1)[:m]


#: Rows per block of :func:`_label_range`'s first level.
RANGE_BLOCK = 128


def _label_range(col, value):
    """``(start, end)``: the rows of the label-sorted ``col: f32[M]`` whose rounded label equals ``value``
    (numpy's ``searchsorted(round(col), value, side="left" / "right")``), in two vectorised levels: the
    rounded labels of every :data:`RANGE_BLOCK`-th row locate each bound's block, then one block of
    rows per bound is counted. Reads ~M/128 + 256 rows whatever M (two serial binary searches, as
    before, cost ~5-10 % more of the placement on XLA:CPU)."""
    m = col.shape[0]
    s = min(RANGE_BLOCK, m)
    value = jnp.asarray(value, jnp.int32)
    sample = jnp.round(col[::s]).astype(jnp.int32)                       # rows 0, s, 2s, ... (static stride)
    bounds = []
    for right in (False, True):
        go = lambda v: (v <= value) if right else (v < value)
        b = jnp.sum(go(sample).astype(jnp.int32))      # sampled rows before the bound (labels ascend)
        rows = (b - 1) * s + 1 + jnp.arange(s - 1, dtype=jnp.int32)        # the rows between two samples
        inside = (rows < m) & (b > 0)
        v = jnp.round(col[jnp.clip(rows, 0, m - 1)]).astype(jnp.int32)
        first = jnp.where(b > 0, (b - 1) * s + 1, 0)
        bounds.append(jnp.minimum(first + jnp.sum((go(v) & inside).astype(jnp.int32)), m))
    return bounds[0], bounds[1]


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
    m = points.shape[0]
    k = jnp.arange(capacity, dtype=jnp.int32)
    label = jnp.asarray(label, jnp.int32)
    if presorted:
        # a two-level search that reads ~M/128 + 256 rows (no pass over the M labels)
        start, end = _label_range(points[:, 3], label)
        count = end - start
        idx = start + k
        live = k < count
    else:
        csum = _prefix_sum((labels(points) == label).astype(jnp.int32))
        count = csum[-1]
        # slot k holds the (k+1)-th match: a binary search in the prefix sum (no scatter)
        idx = jnp.searchsorted(csum, k + 1, side="left", method="scan").astype(jnp.int32)
        live = k < count
    return jnp.where(live, jnp.minimum(idx, m - 1), 0), live, count


#: Voxels that lose their local-grid cell and are kept in the dense fallback list.
LOSER_SLOTS = 64


def _log2(g: int) -> int:
    return int(g).bit_length() - 1


class VoxelGraph(NamedTuple):
    """The 26-neighbour graph of one world's target points (see :func:`connected_components`).

    Fields:
      rep: i32[P] the slot of each point's voxel winner (a loser is its own node): the initial labels.
      nbr: i32[P 26] the winner slot of each neighbour voxel (``rep`` where the voxel is empty or dead).
      rel: i32[P 3] voxel index relative to the world's minimum voxel.
      live: bool[P] which slots hold points.
      lslot: i32[L] the slots of the points that lost their hash cell (slot order).
      lok: bool[L] which of ``lslot`` are real.
      num_losers: i32[] how many points lost their cell.
      extent: i32[3] voxels spanned per axis.
      aliased: bool[] more than ``L`` losers, or an extent beyond the packed range.
    """

    rep: jax.Array
    nbr: jax.Array
    rel: jax.Array
    live: jax.Array
    lslot: jax.Array
    lok: jax.Array
    num_losers: jax.Array
    extent: jax.Array
    aliased: jax.Array


def voxel_graph(xyz, live, voxel, *, grid: tuple[int, int, int] = DEFAULT_GRID,
                losers: int = LOSER_SLOTS) -> VoxelGraph:
    """The hashed voxel graph of :func:`connected_components` (its arguments), before propagation."""
    p = xyz.shape[0]
    ar = jnp.arange(p, dtype=jnp.int32)
    v = jnp.floor(xyz / voxel).astype(jnp.int32)
    vmin = jnp.min(jnp.where(live[:, None], v, jnp.iinfo(jnp.int32).max), axis=0)
    rel = jnp.where(live[:, None], v - vmin, 0)
    extent = jnp.max(rel, axis=0) + 1
    r1 = (rel + 1) & 1023  # +1 keeps the -1 neighbours borrow-free
    offs = jnp.asarray(_OFFSETS)
    nr = r1[:, None, :] + offs[None]  # [P 26 3] neighbour voxels
    gx, gy, gz = grid
    bits = [_log2(g) for g in grid]
    ncell = gx * gy * gz

    def cell(r):  # [..., 3] -> cell index (low bits of each axis)
        return (((r[..., 0] & (gx - 1)) * gy + (r[..., 1] & (gy - 1))) * gz) + (r[..., 2] & (gz - 1))

    qbits = [max(10 - b, 0) for b in bits]
    sbits = int(p + 1).bit_length()
    packed = sum(qbits) + sbits <= 32

    h = cell(r1)
    if packed:  # (quotient, slot + 1) in one uint32; 0 = empty; the max wins a cell
        def quot(r):
            q = jnp.zeros(r.shape[:-1], jnp.uint32)
            for a in range(3):
                q = (q << qbits[a]) | (r[..., a] >> bits[a]).astype(jnp.uint32)
            return q

        code = (quot(r1) << sbits) | (ar + 1).astype(jnp.uint32)
        table = jnp.zeros((ncell,), jnp.uint32).at[jnp.where(live, h, ncell)].max(code, mode="drop")

        def lookup(r):  # slot of the winner voxel of r's cell if it is r, else -1
            c = table[cell(r)]
            ok = (c != 0) & ((c >> sbits) == quot(r))
            return jnp.where(ok, (c & jnp.uint32((1 << sbits) - 1)).astype(jnp.int32) - 1, -1)
    else:
        key = (r1[:, 0] << 20) | (r1[:, 1] << 10) | r1[:, 2]
        table = jnp.full((ncell,), -1, jnp.int32).at[jnp.where(live, h, ncell)].max(ar, mode="drop")

        def lookup(r):
            n = table[cell(r)]
            k = (r[..., 0] << 20) | (r[..., 1] << 10) | r[..., 2]
            return jnp.where((n >= 0) & (key[jnp.maximum(n, 0)] == k), n, -1)

    own = lookup(r1)
    win = live & (own >= 0)
    lose = live & ~win
    # the dense list of losing points (slot order); beyond `losers` of them the result is aliased
    csum = jnp.cumsum(lose.astype(jnp.int32))
    k = jnp.arange(losers, dtype=jnp.int32)
    lslot = jnp.minimum(jnp.searchsorted(csum, k + 1, side="left", method="scan").astype(jnp.int32), p - 1)
    lok = k < csum[-1]
    aliased = (csum[-1] > losers) | jnp.any(extent > _MAX_EXTENT)
    rep = jnp.where(win, own, ar)  # a voxel's winner slot; a loser is its own node
    nrep = lookup(nr)  # [P 26]
    nbr = jnp.where((nrep >= 0) & live[:, None], nrep, rep[:, None])
    return VoxelGraph(rep, nbr, rel, live, lslot, lok, csum[-1], extent, aliased)


def propagate(g: VoxelGraph, *, with_losers: bool = True):
    """Component labels ``i32[P]`` of :func:`voxel_graph`'s graph: min-label propagation with hooking and
    pointer jumping until a fixed point. ``with_losers=False`` (static) leaves out the dense loser
    edges: the same labels exactly when ``g.num_losers == 0`` (every loser term is then the identity)."""
    p = g.rep.shape[0]
    big = jnp.int32(p)
    if with_losers:
        lrel = g.rel[g.lslot]
        adj = (jnp.all(jnp.abs(g.rel[:, None, :] - lrel[None, :, :]) <= 1, axis=-1)
               & g.lok[None, :] & g.live[:, None])

    def step(state):
        lab, _ = state
        best = jnp.minimum(lab, jnp.min(lab[g.nbr], axis=1))
        if with_losers:
            pull = jnp.min(jnp.where(adj, lab[g.lslot][None, :], big), axis=1)   # losers -> every point
            push = jnp.min(jnp.where(adj, lab[:, None], big), axis=0)             # every point -> losers
            best = jnp.minimum(best, pull).at[g.lslot].min(jnp.where(g.lok, push, big))
        new = jnp.minimum(lab.at[lab].min(best), best)  # hook: push it to the current root too
        new = new[new]  # shortcut (pointer jumping)
        new = new[new]
        return new, jnp.any(new != lab)

    lab, _ = jax.lax.while_loop(lambda s: s[1], step, (g.rep, jnp.array(True)))
    return lab


def _propagate_any(g: VoxelGraph):
    """:func:`propagate`, with the dense loser edges only when some world of ``g`` (one world, or a batch
    of them: leading axes) has a loser; one ``lax.cond`` on an unbatched predicate, so the loser-free
    branch (nearly every world: losers only appear where far-apart instances wrap the grid) skips the
    ``[P, losers]`` tests of every round."""
    batch = g.rep.ndim - 1

    def run(with_losers):
        fn = functools.partial(propagate, with_losers=with_losers)
        for _ in range(batch):
            fn = jax.vmap(fn)
        return fn

    return jax.lax.cond(jnp.any(g.num_losers > 0), run(True), run(False), g)


def connected_components(xyz, live, voxel, *, grid: tuple[int, int, int] = DEFAULT_GRID,
                         losers: int = LOSER_SLOTS):
    """26-connected components of points on a voxel grid.

    Args:
      xyz: f32[P 3] points in metres.
      live: bool[P] which slots hold points.
      voxel: f32[] voxel edge in metres (traced).
      grid: static local hash-grid shape, powers of two.
      losers: static size of the dense list of voxels that lose their cell.

    Returns:
      ``(comp i32[P], extent i32[3], aliased bool[])``: for live slots
      ``comp[p]`` is a slot of p's component, the same for all its points and
      equal to its own index for exactly one point per component; valid unless
      ``aliased`` (more than ``losers`` points lost their hash cell: the host
      re-runs with a larger ``grid``); ``extent`` is the number of voxels
      spanned per axis.

    Every voxel goes to the cell ``(rel + 1) mod grid`` of one table (``rel``
    relative to the world's minimum voxel). Where the slot index and the
    quotient ``(rel + 1) // grid`` fit 32 bits together the table holds both
    packed (one gather per neighbour lookup, the quotient verifies the voxel),
    else two gathers (slot, then the slot's key). Points whose voxel lost the
    cell to another voxel (far-apart instances wrapping onto the same cells)
    go to a dense list of ``losers`` slots whose edges to every point are
    Chebyshev tests (``[P, losers]`` elementwise, no hashing), pulled and
    pushed in each round (only when there is a loser: :func:`_propagate_any`).
    Labels then follow min-label propagation with
    hooking (each node also pushes the smallest label it sees to its current
    root, as in Shiloach–Vishkin) and pointer jumping, until a fixed point.
    """
    g = voxel_graph(xyz, live, voxel, grid=grid, losers=losers)
    return _propagate_any(g), g.extent, g.aliased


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
              grid: tuple[int, int, int] = DEFAULT_GRID, losers: int = LOSER_SLOTS) -> Placement:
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
      losers: static size of the components' dense fallback list.
    """
    xyz, live, count, g = _placement_graph(points, label, voxel=voxel, capacity=capacity, presorted=presorted,
                                           grid=grid, losers=losers)
    return _placement_finish(xyz, live, count, _propagate_any(g), g, gt_boxes, gt_mask)


def _placement_graph(points, label, *, voxel, capacity, presorted, grid, losers):
    idx, live, count = target_slots(points, label, capacity=capacity, presorted=presorted)
    xyz = points[idx, :3]
    return xyz, live, count, voxel_graph(xyz, live, voxel, grid=grid, losers=losers)


def _placement_finish(xyz, live, count, comp, g: VoxelGraph, gt_boxes, gt_mask) -> Placement:
    capacity = xyz.shape[0]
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
    return Placement(d, centre, detected, jnp.sum(root).astype(jnp.int32), count, g.extent, g.aliased)


#: Worlds per step of the sequential map in :func:`placement_batch` on CPU.
CPU_MAP_BATCH = 8


def placement_batch(points, label, gt_boxes, gt_mask, *, voxel, capacity: int, presorted: bool = False,
                    grid: tuple[int, int, int] = DEFAULT_GRID, map_batch: int | None = None,
                    losers: int = LOSER_SLOTS) -> Placement:
    """:func:`placement` over tasks and samples.

    Args:
      points: f32[T N M 4] worlds of T tasks.
      label: i32[T] queried label per task.
      gt_boxes: f32[T G 6]; gt_mask: bool[T G] (which boxes count for ``d``).
      voxel, capacity, presorted, grid, losers: as in :func:`placement`.
      map_batch: static; the T·N worlds are visited by ``lax.map`` in groups
        of this many (each group vmapped). ``None`` picks
        :data:`CPU_MAP_BATCH` on CPU, where one vmap over every world
        batches the while loop and the scatters of the components into one
        slow program (≈ 3× slower, measured by ``experiments/bench_metrics.py``),
        and a single vmap over all worlds on accelerators. Each group takes the
        loser-free propagation (one ``lax.cond``) unless one of its worlds has a
        loser. The results do not depend on it.

    Returns:
      :class:`Placement` with leading axes ``[T N]``.
    """
    t, n = points.shape[:2]
    if map_batch is None:
        map_batch = CPU_MAP_BATCH if jax.default_backend() == "cpu" else t * n

    def per_group(x):  # a batch of worlds: vmapped graph, one loser cond for the batch, vmapped finish
        pts, lab, gb, gm = x
        xyz, live, count, g = jax.vmap(functools.partial(
            _placement_graph, voxel=voxel, capacity=capacity, presorted=presorted, grid=grid, losers=losers))(pts, lab)
        return jax.vmap(_placement_finish)(xyz, live, count, _propagate_any(g), g, gb, gm)

    rep = lambda a: jnp.repeat(a, n, axis=0)
    flat = (points.reshape(t * n, *points.shape[2:]), rep(label), rep(gt_boxes), rep(gt_mask))
    size = t * n
    b = int(min(map_batch, size))
    q = size // b * b
    head = jax.tree_util.tree_map(lambda a: a[:q].reshape(q // b, b, *a.shape[1:]), flat)
    out = jax.lax.map(per_group, head) if q > b else jax.tree_util.tree_map(lambda a: a[None], per_group(
        jax.tree_util.tree_map(lambda a: a[0], head)))
    out = jax.tree_util.tree_map(lambda a: a.reshape(q, *a.shape[2:]), out)
    if q < size:  # the remainder: one smaller group
        tail = per_group(jax.tree_util.tree_map(lambda a: a[q:], flat))
        out = jax.tree_util.tree_map(lambda a, r: jnp.concatenate([a, r]), out, tail)
    return jax.tree_util.tree_map(lambda a: a.reshape((t, n) + a.shape[1:]), out)


# ---- the comparisons -------------------------------------------------------------------------------

VOXEL = 0.1
PAD = np.array([0, 0, 0, -1], np.float32)


def _bits(a):
    a = np.asarray(a)
    return a.view(np.uint32) if a.dtype == np.float32 else a


def assert_same(new, ref):
    """Every field bit for bit (floats by their bit patterns: NaN == NaN, -0 != +0); where the reference is
    ``aliased`` (more losers than the dense list holds: the host discards the block and re-runs it with a
    larger grid) only ``count``, ``extent`` and ``aliased`` itself."""
    ok = ~np.asarray(ref.aliased)
    for name, a, b in zip(Placement._fields, new, ref):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        if name not in ("count", "extent", "aliased"):
            a, b = a[ok], b[ok]
        np.testing.assert_array_equal(_bits(a), _bits(b), err_msg=name)


def _world(parts, m, rng, label=3):
    """f32[m 4]: the target points of ``parts`` (label ``label``) mixed with some clutter, shuffled."""
    tgt = np.concatenate([p for p in parts if len(p)] or [np.zeros((0, 3), np.float32)]).astype(np.float32)
    k = min(len(tgt), m)
    clutter = rng.uniform(0, 4, (max(min(m - k, 64), 0), 3)).astype(np.float32)
    rows = np.concatenate([np.c_[tgt[:k], np.full(k, label, np.float32)],
                           np.c_[clutter, np.zeros(len(clutter), np.float32)]])
    rows = rows[rng.permutation(len(rows))]
    out = np.tile(PAD, (m, 1))
    out[: len(rows)] = rows
    return out


def blobs(rng, m=640, n_max=520):
    """Random Gaussian and uniform blobs of random sizes and spreads (sparse and dense)."""
    parts, left = [], int(rng.integers(0, n_max + 1))
    while left > 0:
        n = int(rng.integers(1, left + 1))
        c = rng.uniform(-3, 3, 3)
        s = rng.uniform(0.01, 0.6, 3)
        parts.append(rng.normal(c, s, (n, 3)) if rng.random() < 0.5 else rng.uniform(c - s, c + s, (n, 3)))
        left -= n
    return _world(parts, m, rng)


def touching(rng, m=640):
    """Points on voxel faces, edges and corners: boxes one voxel apart (touching) or two (not), points
    exactly on multiples of the voxel edge and just below them."""
    parts = []
    for _ in range(int(rng.integers(1, 5))):
        base = rng.integers(-20, 20, 3)
        size = rng.integers(1, 4, 3)
        g = np.stack(np.meshgrid(*[np.arange(s) for s in size], indexing="ij"), -1).reshape(-1, 3) + base
        gap = rng.integers(1, 3, 3) * (rng.random(3) < 0.5)
        for corner in (g, g + size + gap - 1):
            x = corner * np.float32(VOXEL)
            if rng.random() < 0.5:
                x = np.nextafter(x.astype(np.float32), np.float32(-np.inf))
            parts.append(x)
    return _world(parts, m, rng)


def far_apart(rng, m=640, n=400, span=60.0):
    """Small instances scattered over a wide area: they wrap small hash grids (losers, aliasing)."""
    k = int(rng.integers(1, 40))
    cs = rng.uniform(-span / 2, span / 2, (k, 3)) * np.array([1, 1, 0.2])
    parts = [rng.normal(c, 0.08, (max(n // k, 1), 3)) for c in cs]
    return _world(parts, m, rng)


def room(rng, m=640, label=3):
    """bench_metrics' worlds: 0-3 instances of ~500 points in a 4-7 m room."""
    w, d = rng.uniform(4, 7), rng.uniform(3.5, 6)
    size = rng.uniform([0.4, 0.4, 0.4], [1.6, 1.2, 1.2])
    c = np.r_[rng.uniform(1, w - 1), rng.uniform(1, d - 1), size[2] / 2]
    k = int(rng.integers(0, 4))
    parts = []
    for j in range(k):
        cj = c + np.r_[rng.normal(0, 0.8, 2), 0] if j == 0 else np.r_[rng.uniform(0.5, w - 0.5),
                                                                      rng.uniform(0.5, d - 0.5), c[2]]
        parts.append(rng.uniform(cj - size / 2, cj + size / 2, (500 // k, 3)))
    return _world(parts, m, rng, label)


GENERATORS = {"blobs": blobs, "touching": touching, "far_apart": far_apart, "room": room}


def _boxes(rng, w):
    g = int(rng.integers(1, 4))
    lo = rng.uniform(-3, 3, (g, 3))
    boxes = np.concatenate([lo, lo + rng.uniform(0.1, 1.5, (g, 3))], axis=1).astype(np.float32)
    return np.stack([boxes] * w), rng.random((w, g)) < 0.8


def _batch(kind, seed, w, m=640):
    rng = np.random.default_rng(seed)
    pts = np.stack([GENERATORS[kind](rng, m) for _ in range(w)])
    if w > 2:
        pts[1] = np.tile(PAD, (m, 1))           # an empty world
    boxes, mask = _boxes(rng, w)
    return pts, np.full(w, 3, np.int32), boxes, mask


@functools.partial(jax.jit, static_argnames=("fn", "capacity", "grid", "losers", "map_batch", "presorted"))
def _run(fn, pts, lab, boxes, mask, *, capacity, grid, losers, map_batch, presorted):
    out = fn(pts[:, None], lab, boxes, mask, voxel=jnp.float32(VOXEL), capacity=capacity, presorted=presorted,
             grid=grid, losers=losers, map_batch=map_batch)
    return jax.tree_util.tree_map(lambda a: a[:, 0], out)


def _both(pts, lab, boxes, mask, **kw):
    args = tuple(jnp.asarray(a) for a in (pts, lab, boxes, mask))
    return _run(K.placement_batch, *args, **kw), _run(placement_batch, *args, **kw)


CASES = [  # (kind, capacity, grid, losers): the bench layout, smaller and tiny grids (losers, aliasing)
    ("room", 512, (64, 64, 16), 64),
    ("blobs", 512, (64, 64, 16), 64),
    ("blobs", 256, (32, 32, 16), 64),
    ("touching", 128, (32, 32, 16), 64),
    ("touching", 128, (8, 8, 4), 16),
    ("far_apart", 512, (64, 64, 16), 64),
    ("far_apart", 512, (32, 32, 8), 64),
    ("far_apart", 256, (16, 16, 4), 32),
    ("far_apart", 256, (8, 8, 2), 8),
    ("blobs", 64, (8, 8, 4), 4),
]


@pytest.mark.parametrize("kind,capacity,grid,losers", CASES)
def test_batch_bit_identical(kind, capacity, grid, losers):
    for seed in range(2):
        pts, lab, boxes, mask = _batch(kind, 100 * seed + len(kind), 24)
        new, ref = _both(pts, lab, boxes, mask, capacity=capacity, grid=grid, losers=losers, map_batch=None,
                         presorted=False)
        assert_same(new, ref)


@pytest.mark.parametrize("map_batch", [1, 5, 24])
@pytest.mark.parametrize("kind,capacity,grid,losers", [CASES[0], CASES[4], CASES[7]])
def test_group_sizes_bit_identical(kind, capacity, grid, losers, map_batch):
    """One world per group, groups with a remainder, and one group of every world (the accelerator layout)."""
    pts, lab, boxes, mask = _batch(kind, 5, 24)
    new, ref = _both(pts, lab, boxes, mask, capacity=capacity, grid=grid, losers=losers, map_batch=map_batch,
                     presorted=False)
    assert_same(new, ref)


def test_cases_cover_losers_aliasing_and_overflow():
    """The worlds above exercise every branch: loser-free groups, groups with losers, aliased worlds,
    empty worlds, worlds over capacity and exactly at it."""
    seen = set()
    for kind, capacity, grid, losers in CASES:
        for seed in range(2):
            pts, lab, boxes, mask = _batch(kind, 100 * seed + len(kind), 24)
            args = tuple(jnp.asarray(a) for a in (pts, lab, boxes, mask))
            g = jax.vmap(functools.partial(_placement_graph, voxel=jnp.float32(VOXEL), capacity=capacity,
                                           presorted=False, grid=grid, losers=losers))(args[0], args[1])[3]
            n = np.asarray(g.num_losers)
            count = (pts[..., 3] == 3).sum(1)
            seen |= {"losers" for _ in [0] if ((n > 0) & (n <= losers)).any()}
            seen |= {"aliased" for _ in [0] if np.asarray(g.aliased).any()}
            seen |= {"empty" for _ in [0] if (count == 0).any()}
            seen |= {"over" for _ in [0] if (count > capacity).any()}
    assert seen == {"losers", "aliased", "empty", "over"}


@pytest.mark.parametrize("count", [0, 1, 63, 64, 65])
def test_at_and_over_capacity(count):
    rng = np.random.default_rng(count)
    pts = np.stack([_world([rng.uniform(0, 1.2, (count, 3))], 96, rng) for _ in range(8)])
    boxes, mask = _boxes(rng, 8)
    for map_batch in (None, 8):
        new, ref = _both(pts, np.full(8, 3, np.int32), boxes, mask, capacity=64, grid=(16, 16, 16), losers=8,
                         map_batch=map_batch, presorted=False)
        assert_same(new, ref)


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_presorted_bit_identical(kind):
    pts, lab, boxes, mask = _batch(kind, 7, 16)
    pts = np.take_along_axis(pts, np.argsort(pts[..., 3], axis=1, kind="stable")[..., None], axis=1)
    new, ref = _both(pts, lab, boxes, mask, capacity=512, grid=(32, 32, 16), losers=64, map_batch=None,
                     presorted=True)
    assert_same(new, ref)


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_single_world_and_components_bit_identical(kind):
    pts, lab, boxes, mask = _batch(kind, 11, 6)
    for grid in ((32, 32, 16), (8, 8, 4)):
        kw = dict(voxel=jnp.float32(VOXEL), capacity=512, grid=grid, losers=16)
        place_new, place_ref = (jax.jit(functools.partial(f, **kw)) for f in (K.placement, placement))
        comp_new, comp_ref = (jax.jit(functools.partial(f, grid=grid, losers=16))
                              for f in (K.connected_components, connected_components))
        for w in range(len(pts)):
            args = (jnp.asarray(pts[w]), jnp.int32(3), jnp.asarray(boxes[w]), jnp.asarray(mask[w]))
            assert_same(place_new(*args), place_ref(*args))
            idx, live, _ = target_slots(args[0], 3, capacity=512, presorted=False)
            xyz = args[0][idx, :3]
            (c_new, e_new, a_new), (c_ref, e_ref, a_ref) = comp_new(xyz, live, VOXEL), comp_ref(xyz, live, VOXEL)
            np.testing.assert_array_equal(np.asarray(e_new), np.asarray(e_ref))
            np.testing.assert_array_equal(np.asarray(a_new), np.asarray(a_ref))
            if not bool(a_ref):  # aliased: the labels are discarded (the host re-runs with a larger grid)
                np.testing.assert_array_equal(np.asarray(c_new), np.asarray(c_ref))
