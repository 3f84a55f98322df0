"""The placement statistic compiled by numba: the CPU twin of :func:`mdjax_kernels.instances.placement`
on the host target buffers of :mod:`mdjax.generative` (``placement_batch`` with ``presorted=False``).

Why a second implementation: on CPU the jitted kernel steps one world at a time (``lax.map``, each
step a hashed voxel graph and a while loop of min-label propagation rounds over 26 gathered neighbours
per slot); here one world is an LSD radix sort of its voxel keys, one sweep over the sorted voxels
for the 13 forward neighbours (four monotone row pointers, a union-find), and one pass for the boxes;
the worlds of a block are shared out over the cores (nogil workers on a thread pool, world ``w`` on
thread ``w mod threads``: the results do not depend on the thread count). bench_metrics' rooms
(capacity 512, ~500 target points and ~385 voxels per non-empty world; a 2-core machine shared with
other jobs): the kernel ~375 us per world on one thread, the twin 45-53 us on one thread and 30-34 us
on two; ``eval gen``'s whole placement (target extraction included, ``bench_metrics --tasks 16
--jitted-kernel``) 194-205 -> 37-44 us per sample. A fresh numba cache compiles it in ~10 s (cached:
~0.6 s for the first call), like :mod:`mdjax_kernels.search_numba`'s ~6 s.

Same statistic, same bits (SPEC §4, :mod:`mdjax_kernels.instances`'s docstring), world by world:

* slot ``k`` holds the ``k``-th row whose rounded label (half to even, as ``jnp.round``) is the queried
  one (the kernel's prefix-sum compaction); ``count`` is their number;
* voxel ``floor(x / voxel)`` (float32 division, then floor), ``extent`` the voxels spanned per axis
  relative to the world's minimum voxel (1 per axis without a target point);
* components: voxels at Chebyshev distance <= 1 (26-connected); one AABB per component (float32
  min/max, in XLA's order of signed zeros: -0 below +0, so only a component of -0.0 coordinates alone
  has a -0 centre coordinate), ``d`` the smallest :func:`~mdjax_kernels.common.aabb_gap` to a real GT
  box, ``sqrt(fma(s2, s2, fma(s0, s0, s1 * s1)))`` of the per-axis gaps ``s``: the optimization
  barrier keeps the squares apart in the HLO, yet XLA:CPU's LLVM backend (FMA fusion allowed)
  contracts the two adds with the squares, in this order (probed on single points);
* the centre: among the components attaining ``d`` (all of them when ``d = inf``) the smallest centre
  distance to GT box 0's centre, ``sqrt(fma(e2, e2, fma(e0, e0, e1 * e1)))`` with ``e = 0.5 * (lo + hi)
  - 0.5 * (g_lo + g_hi)``: XLA:CPU contracts the norm's multiply-adds into FMAs in exactly this order
  (probed on permuted centres, whose plain sums tie), so :func:`_fma32` emits LLVM's ``fma``
  intrinsic; equal distances go to the component of the smallest label, the kernel's ``argmin`` over
  slots. The kernel's label of a component is the smallest ``rep`` of its points: the largest slot of
  a voxel for every voxel that holds its hash cell, a point's own slot for one that lost it (the loser
  list), so the smallest over the component's voxels of the voxel's largest slot, or of its smallest
  for a losing voxel. Which voxel holds a cell depends on the kernel's grid (``grid``, ``losers`` of
  :func:`placement_block`, the sizes :func:`mdjax.generative.sizes_of` gives): the twin computes the
  kernel's cells, ``(rel + 1) mod grid`` per axis, and the kernel's winner of each (the largest
  quotient ``(rel + 1) // grid`` where slot and quotient are packed in 32 bits, else the voxel of the
  cell's largest slot), only for these labels (the components themselves never depend on the grid);
* ``num_instances`` the number of components, ``detected = count > 0``; ``aliased`` where the kernel
  reports it: more than ``losers`` points lost their cell, or an extent beyond 1021 voxels on some
  axis (the host then grows the sizes and runs again, as for the kernel).

The labels matter only for exactly tied components (the same ``d``, bitwise equal centre distances,
different centres), and the grid only where some voxel lost its cell: on 1600 worlds of
bench_metrics' rooms, 250 had several components at ``d``, none an exact tie, 2 a losing voxel.

Host code, not a jit/vmap kernel: :meth:`mdjax.generative._Buffers.placement` calls it on the CPU
backend (``backend="auto"``) and keeps the jitted kernel for accelerators and ``backend="jax"``.
Element loops throughout (no slice or row assignments, no ``parallel=True``): numba compiles each of
those as its own overload, which made a fresh checkout's first call slow (:mod:`perception.outliers`).
"""

from __future__ import annotations

import os

import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic

from mdjax_kernels.common import on_threads

#: The kernel's ``_MAX_EXTENT``: more voxels than this along an axis is reported as ``aliased``.
MAX_EXTENT = 1021
_F0 = np.float32(0.0)
_HALF = np.float32(0.5)
_INF = np.float32(np.inf)
_NAN = np.float32(np.nan)
#: Most threads a block is shared out over (worlds ``w, w + threads, ...`` per thread; each world is
#: computed on its own, so the results do not depend on it). None: the cores this process may use.
THREADS: int | None = None
#: Fewest worlds per thread (a smaller block runs on fewer threads: a hand-off costs ~10-50 us).
MIN_WORLDS_PER_THREAD = 8


@intrinsic
def _fma32(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f32``), for float32 arguments."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):
        return builder.fma(args[0], args[1], args[2])

    return sig, codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _round_label(x):
    """``jnp.round(x).astype(int32)`` of a float32 label: round half to even."""
    f = np.floor(x)
    r = x - f  # exact in float32
    if r > _HALF or (r == _HALF and np.floor(f * _HALF) != f * _HALF):
        f = f + np.float32(1.0)
    return np.int64(f)


@numba.njit(cache=True, nogil=True, inline="always")
def _below(x, acc):
    """``x`` replaces the running minimum ``acc`` in XLA's float ``min`` (LLVM's ``minimum``: -0 < +0,
    NaN wins)."""
    return x < acc or x != x or (x == acc and np.signbit(x) and not np.signbit(acc))


@numba.njit(cache=True, nogil=True, inline="always")
def _above(x, acc):
    """``x`` replaces the running maximum ``acc`` in XLA's float ``max`` (+0 > -0, NaN wins)."""
    return x > acc or x != x or (x == acc and np.signbit(acc) and not np.signbit(x))


@numba.njit(cache=True, nogil=True)
def _radix_order(key, p, bound, a, b, cnt):
    """The slots ``0..p-1`` in ascending ``key`` order (``0 <= key < bound``): an LSD radix sort in as few
    passes of at most 11 bits as ``bound`` needs; returns whichever of the buffers ``a``, ``b`` (i64[>= p])
    holds the order; ``cnt``: i64[>= 2049]."""
    bits = 1
    while (np.int64(1) << bits) < bound:
        bits += 1
    passes = (bits + 10) // 11
    width = (bits + passes - 1) // passes
    mask = (np.int64(1) << width) - 1
    for k in range(p):
        a[k] = k
    shift = 0
    for _ in range(passes):
        for r in range(mask + 2):
            cnt[r] = 0
        for k in range(p):
            cnt[((key[a[k]] >> shift) & mask) + 1] += 1
        for r in range(1, mask + 2):
            cnt[r] += cnt[r - 1]
        for k in range(p):
            r = (key[a[k]] >> shift) & mask
            b[cnt[r]] = a[k]
            cnt[r] += 1
        a, b = b, a
        shift += width
    return a


@numba.njit(cache=True, nogil=True, inline="always")
def _find(parent, i):
    """The union-find root of ``i`` (path halving)."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _union(parent, a, b):
    """Joins the sets of ``a`` and ``b`` (the smaller root stays the root)."""
    ra = _find(parent, a)
    rb = _find(parent, b)
    if ra < rb:
        parent[rb] = ra
    elif rb < ra:
        parent[ra] = rb


@numba.njit(cache=True, nogil=True, inline="always")
def _sweep(ukey, parent, nv, ptr, lo_key, i):
    """Joins voxel ``i`` to the sorted voxels with keys ``lo_key .. lo_key + 2`` (one row of three
    neighbours), advancing ``ptr`` (monotone: ``lo_key`` only grows with ``i``); returns the pointer."""
    while ptr < nv and ukey[ptr] < lo_key:
        ptr += 1
    j = ptr
    while j < nv and ukey[j] <= lo_key + 2:
        _union(parent, i, j)
        j += 1
    return ptr


@numba.njit(cache=True, nogil=True)
def placement_world(targets, label, gt_boxes, gt_mask, voxel, hp, table, scratch_i, scratch_f, scratch_c, out_f,
                    out_i, w):
    """One world of :func:`placement_block`: ``targets f32[C 4]``, ``label`` int, ``gt_boxes f32[G 6]``,
    ``gt_mask bool[G]``, ``voxel`` float32; writes row ``w`` of ``out_f f32[W 4]`` (d, centre) and of
    ``out_i i32[W 6]`` (count, num_instances, extent, aliased). ``hp i64[12]``: the kernel's hash grid
    (:func:`_hash_params`); ``table i32[cells]``: all -1 (and left so); ``scratch_i i64[14 C]``,
    ``scratch_f f32[3 C]`` and ``scratch_c i64[2049]`` are work space."""
    c = targets.shape[0]
    slot_row = scratch_i[0]
    key = scratch_i[1]
    ukey = scratch_i[2]
    umax = scratch_i[3]
    parent = scratch_i[4]
    pvox = scratch_i[5]
    cid = scratch_i[6]
    clabel = scratch_i[7]
    umin = scratch_i[10]
    ucount = scratch_i[11]
    ucell = scratch_i[12]
    uscore = scratch_i[13]
    # 1. compaction (slot k = the k-th matching row) and the voxel of every slot
    p = 0
    for r in range(c):
        if _round_label(targets[r, 3]) == label:
            slot_row[p] = r
            p += 1
    vx = np.empty((p, 3), np.int64)
    vmin0 = np.int64(0)
    vmin1 = np.int64(0)
    vmin2 = np.int64(0)
    vmax0 = np.int64(0)
    vmax1 = np.int64(0)
    vmax2 = np.int64(0)
    for k in range(p):
        r = slot_row[k]
        for a in range(3):
            vx[k, a] = np.int64(np.int32(np.floor(targets[r, a] / voxel)))
        if k == 0:
            vmin0, vmin1, vmin2 = vx[0, 0], vx[0, 1], vx[0, 2]
            vmax0, vmax1, vmax2 = vx[0, 0], vx[0, 1], vx[0, 2]
        else:
            vmin0 = min(vmin0, vx[k, 0])
            vmin1 = min(vmin1, vx[k, 1])
            vmin2 = min(vmin2, vx[k, 2])
            vmax0 = max(vmax0, vx[k, 0])
            vmax1 = max(vmax1, vx[k, 1])
            vmax2 = max(vmax2, vx[k, 2])
    e0 = vmax0 - vmin0 + 1
    e1 = vmax1 - vmin1 + 1
    e2 = vmax2 - vmin2 + 1
    out_i[w, 0] = p
    out_i[w, 2] = e0
    out_i[w, 3] = e1
    out_i[w, 4] = e2
    out_i[w, 5] = 1 if (e0 > MAX_EXTENT or e1 > MAX_EXTENT or e2 > MAX_EXTENT) else 0
    if p == 0:
        out_i[w, 1] = 0
        out_f[w, 0] = _INF
        for a in range(3):
            out_f[w, 1 + a] = _NAN
        return
    # 2. voxel keys with a one-voxel margin per axis (neighbour keys never wrap), sorted
    sy = e1 + 2
    sz = e2 + 2
    for k in range(p):
        key[k] = ((vx[k, 0] - vmin0 + 1) * sy + (vx[k, 1] - vmin1 + 1)) * sz + (vx[k, 2] - vmin2 + 1)
    srt = _radix_order(key, p, (e0 + 2) * sy * sz, scratch_i[8], scratch_i[9], scratch_c)
    # 3. the occupied voxels in key order, each with its largest and smallest slot; each slot's voxel
    nv = 0
    for j in range(p):
        k = srt[j]
        if nv == 0 or key[k] != ukey[nv - 1]:
            ukey[nv] = key[k]
            umax[nv] = k
            umin[nv] = k
            ucount[nv] = 1
            parent[nv] = nv
            nv += 1
        else:
            if k > umax[nv - 1]:
                umax[nv - 1] = k
            if k < umin[nv - 1]:
                umin[nv - 1] = k
            ucount[nv - 1] += 1
        pvox[k] = nv - 1
    # 3b. the kernel's node labels: a voxel that holds its hash cell is labelled by its largest slot, the
    # points of one that lost it (the loser list) each by their own, so the voxel by its smallest slot;
    # only where some axis spans more voxels than the grid (else no two voxels share a cell)
    if hp[11] != 0 and (e0 > hp[0] or e1 > hp[1] or e2 > hp[2]):
        gx, gy, gz = hp[0], hp[1], hp[2]
        for v in range(nv):
            k = umin[v]
            r0 = (vx[k, 0] - vmin0 + 1) & 1023     # rel + 1 per axis: the kernel's r1
            r1 = (vx[k, 1] - vmin1 + 1) & 1023
            r2 = (vx[k, 2] - vmin2 + 1) & 1023
            ucell[v] = ((r0 & (gx - 1)) * gy + (r1 & (gy - 1))) * gz + (r2 & (gz - 1))
            if hp[9] != 0:   # packed (quotient, slot + 1): the largest quotient wins the cell
                uscore[v] = (((r0 >> hp[3]) << (hp[7] + hp[8])) | ((r1 >> hp[4]) << hp[8])) | (r2 >> hp[5])
            else:            # slots only: the voxel of the cell's largest slot wins it
                uscore[v] = umax[v]
            cur = table[ucell[v]]
            if cur < 0 or uscore[v] > uscore[cur]:
                table[ucell[v]] = v
        nlose = 0
        for v in range(nv):
            if table[ucell[v]] != v:
                umax[v] = umin[v]
                nlose += ucount[v]
        for v in range(nv):
            table[ucell[v]] = -1
        if nlose > hp[10]:
            out_i[w, 5] = 1
    # 4. 26-connected components: union with the 13 forward neighbours (rows of three keys)
    p1 = 0
    p2 = 0
    p3 = 0
    p4 = 0
    sxy = sy * sz
    for i in range(nv):
        kk = ukey[i]
        if i + 1 < nv and ukey[i + 1] == kk + 1:                 # (0, 0, +1)
            _union(parent, i, i + 1)
        p1 = _sweep(ukey, parent, nv, p1, kk + sz - 1, i)          # (0, +1, -1..+1)
        p2 = _sweep(ukey, parent, nv, p2, kk + sxy - sz - 1, i)    # (+1, -1, -1..+1)
        p3 = _sweep(ukey, parent, nv, p3, kk + sxy - 1, i)         # (+1, 0, -1..+1)
        p4 = _sweep(ukey, parent, nv, p4, kk + sxy + sz - 1, i)    # (+1, +1, -1..+1)
    # 5. components: their labels (the smallest label of their voxels) and boxes
    lo = scratch_f[0]
    hi = scratch_f[1]
    ncomp = 0
    for i in range(nv):
        rt = _find(parent, i)
        if rt == i:
            cid[i] = ncomp
            clabel[ncomp] = umax[i]
            ncomp += 1
        else:
            cid[i] = cid[rt]  # rt < i: already numbered
            if umax[i] < clabel[cid[i]]:
                clabel[cid[i]] = umax[i]
    box = np.empty((ncomp, 6), np.float32)
    for q in range(ncomp):
        for a in range(3):
            box[q, a] = _INF
            box[q, 3 + a] = -_INF
    for k in range(p):
        q = cid[pvox[k]]
        r = slot_row[k]
        for a in range(3):
            x = targets[r, a]
            if _below(x, box[q, a]):
                box[q, a] = x
            if _above(x, box[q, 3 + a]):
                box[q, 3 + a] = x
    # 6. d and the attaining centre
    g = gt_boxes.shape[0]
    d = _INF
    dcomp = scratch_f[2]
    for q in range(ncomp):
        dq = _INF
        for b in range(g):
            if not gt_mask[b]:
                continue
            s0 = max(max(box[q, 0] - gt_boxes[b, 3], gt_boxes[b, 0] - box[q, 3]), _F0)
            s1 = max(max(box[q, 1] - gt_boxes[b, 4], gt_boxes[b, 1] - box[q, 4]), _F0)
            s2 = max(max(box[q, 2] - gt_boxes[b, 5], gt_boxes[b, 2] - box[q, 5]), _F0)
            gap = np.sqrt(_fma32(s2, s2, _fma32(s0, s0, s1 * s1)))
            if gap < dq:
                dq = gap
        dcomp[q] = dq
        if dq < d:
            d = dq
    c0 = _HALF * (gt_boxes[0, 0] + gt_boxes[0, 3])
    c1 = _HALF * (gt_boxes[0, 1] + gt_boxes[0, 4])
    c2 = _HALF * (gt_boxes[0, 2] + gt_boxes[0, 5])
    best = -1
    best_dist = _INF
    best_label = np.int64(0)
    for q in range(ncomp):  # the kernel's argmin over slots: the smallest distance, then the smallest label
        if dcomp[q] != d:
            continue
        t0 = _HALF * (box[q, 0] + box[q, 3]) - c0
        t1 = _HALF * (box[q, 1] + box[q, 4]) - c1
        t2 = _HALF * (box[q, 2] + box[q, 5]) - c2
        dist = np.sqrt(_fma32(t2, t2, _fma32(t0, t0, t1 * t1)))
        if dist < best_dist or (best >= 0 and dist == best_dist and clabel[q] < best_label):
            best, best_dist, best_label = q, dist, clabel[q]
    out_i[w, 1] = ncomp
    out_f[w, 0] = d
    if best < 0:  # no finite distance: the kernel's argmin is slot 0, the component labelled 0 if any
        for q in range(ncomp):
            if clabel[q] == 0:
                best = q
    for a in range(3):
        out_f[w, 1 + a] = _HALF * (box[best, a] + box[best, 3 + a]) if best >= 0 else _NAN


@numba.njit(cache=True, nogil=True)
def _block_worker(targets, label, gt_boxes, gt_mask, voxel, hp, out_f, out_i, w0, step):
    """Worlds ``w0, w0 + step, ...`` of :func:`placement_block` (each world's rows of ``out_f``, ``out_i``)."""
    c = targets.shape[1]
    scratch_i = np.empty((14, c), np.int64)
    scratch_f = np.empty((3, c), np.float32)
    scratch_c = np.empty(2049, np.int64)
    cells = hp[0] * hp[1] * hp[2] if hp[11] != 0 else 1
    table = np.empty(cells, np.int32)
    for k in range(cells):
        table[k] = -1
    for w in range(w0, targets.shape[0], step):
        placement_world(targets[w], label[w], gt_boxes[w], gt_mask[w], voxel, hp, table, scratch_i, scratch_f,
                        scratch_c, out_f, out_i, w)


def _threads(num_worlds: int) -> int:
    cores = THREADS or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    return max(1, min(cores, num_worlds // MIN_WORLDS_PER_THREAD))


def _hash_params(grid, losers, capacity: int) -> np.ndarray:
    """``i64[12]``: the kernel's hash grid (:func:`mdjax_kernels.instances.voxel_graph`) for
    :func:`placement_world`: shape, log2 of each axis, quotient bits per axis, packed or not, loser slots,
    and 1 (0 for no grid: every voxel holds its cell)."""
    if grid is None:
        return np.zeros(12, np.int64)
    bits = [int(g).bit_length() - 1 for g in grid]
    if any(1 << b != int(g) for b, g in zip(bits, grid)):
        raise ValueError(f"grid: powers of two, got {grid}")
    qbits = [max(10 - b, 0) for b in bits]
    packed = sum(qbits) + int(capacity + 1).bit_length() <= 32
    return np.array([*grid, *bits, *qbits, int(packed), int(losers), 1], np.int64)


def placement_block(targets, label, gt_boxes, gt_mask, voxel, *, grid=None, losers: int = 0,
                    threads: int | None = None):
    """:func:`mdjax.generative._placement` on the host: the :class:`~mdjax_kernels.instances.Placement`
    fields ``[W]`` as numpy arrays.

    Args:
      targets: f32[W C 4] each world's target rows (slot k = the k-th row of its label; padding -1).
      label: i32[W] queried label per world.
      gt_boxes: f32[W G 6]; gt_mask: bool[W G] (which boxes count for ``d``).
      voxel: the instance voxel edge (rounded to float32, as the kernel sees it).
      grid, losers: the kernel's hash grid and loser slots (:func:`mdjax.generative.sizes_of`): the
        labels that order exactly tied components, and ``aliased`` where more than ``losers`` points
        lose their cell, are then the kernel's with those sizes. None: no grid (no point loses its cell;
        ``aliased`` only for an extent beyond 1021 voxels).
      threads: worlds shared out over this many threads (nogil, on a process-wide pool; None:
        :data:`THREADS`, at least :data:`MIN_WORLDS_PER_THREAD` worlds each); the same results.

    Returns:
      ``(d f32[W], centre f32[W 3], detected bool[W], num_instances i32[W], count i32[W],
      extent i32[W 3], aliased bool[W])``.
    """
    targets = np.ascontiguousarray(targets, np.float32)
    label = np.ascontiguousarray(label, np.int32)
    gt_boxes = np.ascontiguousarray(gt_boxes, np.float32)
    gt_mask = np.ascontiguousarray(gt_mask, np.bool_)
    w = targets.shape[0]
    out_f = np.empty((w, 4), np.float32)
    out_i = np.empty((w, 6), np.int32)
    args = (targets, label, gt_boxes, gt_mask, np.float32(voxel), _hash_params(grid, losers, targets.shape[1]),
            out_f, out_i)
    n = _threads(w) if threads is None else max(1, min(int(threads), w))
    on_threads(_block_worker, args, threads=n)
    return (out_f[:, 0].copy(), out_f[:, 1:4].copy(), out_i[:, 0] > 0, out_i[:, 1].copy(), out_i[:, 0].copy(),
            out_i[:, 2:5].copy(), out_i[:, 5] != 0)
