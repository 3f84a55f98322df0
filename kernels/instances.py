"""Per-sample target instances and the placement distance ``d`` (SPEC §4).

For one world and a queried label:

1. The points with that label go into a fixed-capacity buffer of ``capacity``
   slots (static). When the world is label-sorted (``presorted=True``, the
   layout :class:`mdjax.Worlds` builds) this is a two-level search that reads
   ~M/128 + 256 rows (:func:`_label_range`) and a slice;
   otherwise a prefix-sum compaction (each match scattered to its rank). The
   true count is returned so the host can detect overflow and retry with a
   larger buffer (as jax-md does for neighbour lists).
2. Each point gets the voxel index ``floor(x / voxel)`` in the world frame.
   Two points are connected when their voxels are equal or 26-neighbours
   (Chebyshev distance ≤ 1). Occupied voxels are hashed into a static local
   grid of shape ``grid`` by their index relative to the world's minimum
   voxel, modulo the grid shape; every point checks that its cell holds its
   own voxel, so any aliasing (target points spanning more voxels than the
   grid along an axis) is detected and reported, never silently merged.
   Where slot and voxel quotient fit 32 bits the table holds both packed, so
   a neighbour lookup is one gather. Voxels that lose their cell (far-apart
   instances wrapping onto the same cells) go to a dense list of
   ``losers`` slots whose edges are Chebyshev tests against every point (no
   hashing); the host's growth (a recompile: first the list, then the grid)
   is needed only when more points than that lose their cell; the ``[P, losers]``
   tests run only in a batch of worlds where some point lost its cell (one
   ``lax.cond`` per batch; nearly every batch has none).
   Components come from min-label propagation over the 26 neighbour cells
   with hooking (each node also pushes the smallest label it sees to its
   current root, as in Shiloach–Vishkin) and pointer jumping, until a fixed
   point; hooking makes the number of rounds grow like log(component size)
   in practice instead of its diameter. The first :data:`WARM_ROUNDS` rounds
   read only :data:`WARM_WIDTH` of the 26 neighbours (a subset of the edges:
   labels stay within their component), so the full rounds that follow start
   near the fixed point; the fixed point, hence every label, is the same.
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
_MAX_EXTENT = 1021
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
        match = labels(points) == label
        csum = _prefix_sum(match.astype(jnp.int32))
        count = csum[-1]
        # slot k holds the (k+1)-th match: every match scattered to its rank (ranks past P dropped)
        idx = jnp.zeros((capacity,), jnp.int32).at[jnp.where(match, csum - 1, capacity)].set(
            jnp.arange(m, dtype=jnp.int32), mode="drop")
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
    lslot = jnp.full((losers,), p - 1, jnp.int32).at[jnp.where(lose, csum - 1, losers)].set(ar, mode="drop")
    lok = k < csum[-1]
    aliased = (csum[-1] > losers) | jnp.any(extent > _MAX_EXTENT)
    rep = jnp.where(win, own, ar)  # a voxel's winner slot; a loser is its own node
    nrep = lookup(nr)  # [P 26]
    nbr = jnp.where((nrep >= 0) & live[:, None], nrep, rep[:, None])
    return VoxelGraph(rep, nbr, rel, live, lslot, lok, csum[-1], extent, aliased)


#: Rounds of :func:`propagate` over :data:`WARM_WIDTH` neighbours per slot before the full rounds.
#: bench_metrics' rooms (capacity 512, groups of 8): ~4.5 full rounds per group before, ~1.4 after;
#: a full round costs ~22 us per world on XLA:CPU, a narrow one ~10 us (one thread; the gathers
#: dominate both), so the propagation takes ~16 % less (tests/test_instances_speed_equivalence.py).
WARM_ROUNDS = 4
WARM_WIDTH = 8


def _some_neighbours(nbr, rep, k):
    """``i32[P k]``: per slot, of each of ``k`` groups of the 26 neighbour columns, the first entry that is
    not its own ``rep`` (``rep`` if none): a subset of the slot's edges, most of them real ones."""
    out = []
    for cols in np.array_split(np.arange(nbr.shape[1]), k):
        v = rep
        for c in cols[::-1]:
            v = jnp.where(nbr[:, c] != rep, nbr[:, c], v)
        out.append(v)
    return jnp.stack(out, axis=1)


def propagate(g: VoxelGraph, *, with_losers: bool = True):
    """Component labels ``i32[P]`` of :func:`voxel_graph`'s graph: min-label propagation with hooking and
    pointer jumping until a fixed point. ``with_losers=False`` (static) leaves out the dense loser
    edges: the same labels exactly when ``g.num_losers == 0`` (every loser term is then the identity).

    The first :data:`WARM_ROUNDS` rounds pull over :func:`_some_neighbours` only (no loser edges, no
    convergence test); the while loop over every edge then runs to the fixed point from there. The
    labels are the same as from ``rep`` directly: every round keeps each label a node of its slot's
    component with ``lab[v] <= v`` for the nodes, so wherever the edges are symmetric (always, but for
    more than ``L`` losers, where the result is ``aliased`` and re-run by the host) the fixed point is
    each component's smallest ``rep``, whatever the start."""
    p = g.rep.shape[0]
    big = jnp.int32(p)
    if with_losers:
        lrel = g.rel[g.lslot]
        adj = (jnp.all(jnp.abs(g.rel[:, None, :] - lrel[None, :, :]) <= 1, axis=-1)
               & g.lok[None, :] & g.live[:, None])

    def hook(lab, best):
        new = jnp.minimum(lab.at[lab].min(best), best)  # hook: push it to the current root too
        new = new[new]  # shortcut (pointer jumping)
        return new[new]

    def step(state):
        lab, _ = state
        best = jnp.minimum(lab, jnp.min(lab[g.nbr], axis=1))
        if with_losers:
            pull = jnp.min(jnp.where(adj, lab[g.lslot][None, :], big), axis=1)   # losers -> every point
            push = jnp.min(jnp.where(adj, lab[:, None], big), axis=0)             # every point -> losers
            best = jnp.minimum(best, pull).at[g.lslot].min(jnp.where(g.lok, push, big))
        new = hook(lab, best)
        return new, jnp.any(new != lab)

    lab = g.rep
    if WARM_ROUNDS:
        sub = _some_neighbours(g.nbr, g.rep, WARM_WIDTH)
        for _ in range(WARM_ROUNDS):
            lab = hook(lab, jnp.minimum(lab, jnp.min(lab[sub], axis=1)))
    lab, _ = jax.lax.while_loop(lambda s: s[1], step, (lab, jnp.array(True)))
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


#: Worlds per step of the sequential map in :func:`placement_batch` on CPU (each step vmapped). One:
#: every world runs its own propagation loop and hash table (a group of 8 ran every world until its
#: slowest one converged, with batched gathers over 8 tables at once). bench_metrics A/B (2 host
#: devices, machine loaded by other jobs): ours_us_per_sample_placement 286 -> 220 and 298 -> 229,
#: speedup_vs_numpy 1.43 -> 1.67 and 1.43 -> 1.89; kernel alone (64 worlds, one thread) 253 -> 176 us.
CPU_MAP_GROUP = 1
#: The worlds granule :mod:`mdjax.generative` sizes its one-device placement calls by
#: (``PLACEMENT_BLOCK = 8 * CPU_MAP_BATCH``); the kernel's own groups are :data:`CPU_MAP_GROUP`.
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
        :data:`CPU_MAP_GROUP` on CPU, where one vmap over every world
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
        map_batch = CPU_MAP_GROUP if jax.default_backend() == "cpu" else t * n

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
