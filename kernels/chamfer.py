"""Symmetric, non-squared Chamfer distance between generated worlds and GT (SPEC §4).

For point sets ``A`` (one generated world) and ``B`` (the task's GT cloud),
both restricted to their *valid* rows (:func:`kernels.common.valid_mask`) and,
optionally, to a score-region AABB ``r``::

    CD(A, B) = mean_{a∈A} min_{b∈B} ‖a − b‖₂ + mean_{b∈B} min_{a∈A} ‖a − b‖₂   [m]

Plain means over points (each point weight 1), Euclidean (not squared)
distances, in metres. When ``A`` or ``B`` is empty after masking the value is
undefined and the kernels return NaN (the caller maps NaN to ``null``); it is
never 0.

Two estimators of the same quantity:

* ``mode="exact"``: exact nearest neighbours by a pruned blocked search
  (``search="pruned"``, the default). Each cloud is split into the leaves of
  a balanced k-d partition (``L`` rounds of median splits along the longest
  axis of each segment, done as batched single-operand ``uint32`` sorts of
  packed (coordinate, row) keys; ``2^L`` leaves of ``≈ leaf`` rows, see
  :func:`_kd_side`; ``leaf`` defaults to 64 rows on CPU and 128 elsewhere,
  :func:`default_leaf`), so leaves are spatially compact and their
  bounding boxes barely overlap. For each leaf ``Q`` of the query cloud the
  leaves ``D_j`` of the other cloud are ordered by the squared gap
  ``g_j = dist²(box(Q), box(D_j))`` and visited ``K`` at a time in that order
  (a ``lax.while_loop`` with static shapes), each visit lowering the running
  row minima ``m_i`` with one dense ``[|Q|, K·|D|]`` distance tile. The loop
  stops as soon as the next gap exceeds the largest running minimum of the
  leaf. (The order comes from one packed-integer sort, :func:`_gap_order`,
  which may swap gaps equal to ~2⁻¹⁵ relative; the "next gap" tested is
  therefore the minimum over all unvisited ones, a suffix minimum.)
  *Exactness*: every point ``d`` of an unvisited leaf ``D_j`` and every
  query ``q ∈ Q`` satisfy ``‖q − d‖² ≥ g_j ≥ g_next > max_i m_i ≥ m_q``
  (``q ∈ box(Q)``, ``d ∈ box(D_j)``, and ``g_next`` is the least unvisited
  gap), so no unvisited point can lower any row's minimum: the result is
  the minimum over *all* points, i.e. exactly the brute-force value. The
  float32 gaps are compared with a relative slack of 1e-5 (the loop goes on
  while ``g·(1 − 1e-5) ≤ max m``), which covers the rounding of the gap and
  of the tile's distances (both a few ulp with ``form="diff"``), so the
  returned minima equal the minima of the computed distances over every
  point. The same search runs A→B and B→A. The visited leaves are the
  near ones only, so the cost is ``O((M + P)·K·leaf·visits)`` instead of
  ``O(M·P)``; the GT side's partition is built once per task.
  ``search="dense"`` is the previous all-pairs form: both clouds Morton-sorted
  into blocks, every ``[ba, bb]`` block pair visited once by nested
  ``lax.scan`` (row and column minima from the same block), memory
  ``O(ba·bb + M + P)``. Both searches return the same minima.
  Squared distances (``form``): ``"dot"`` is ``|a|² + |b|² − 2a·b``
  (clamped at 0) in coordinates relative to the query block's mean, ≈ 3×
  faster than coordinate differences in the dense search; the local origin
  keeps the float32 cancellation error ∝ (distance to the block mean)² instead
  of (distance to the scene origin)². Against a float64 KD-tree the error is
  ≈ 1e-7 m on room-scale clouds; exactly coincident points (where √rounding
  shows) or far outliers sharing a block raise it to ~1e-4 m (see the tests).
  ``form="diff"`` has no cancellation (≈ 1e-9 m); in the pruned search the
  tiles are small and the two forms cost about the same.
* ``mode="grid"``: both clouds are quantised to a world-frame voxel grid
  ``floor(x / h)`` (the instance-splitting convention); each occupied voxel
  is replaced by one representative ``r(v)`` — by default the centroid of
  its points (``rep="centroid"``), optionally the voxel centre — with the
  voxel's point count as its weight, and the *weighted* exact Chamfer between
  the representatives is returned. This equals the exact Chamfer of the
  clouds with every point ``x`` moved to ``r(x)``.

Error bound of ``mode="grid"``. Write ``δ(x) = ‖x − r(x)‖``. For a fixed
``a``, ``min_b ‖a − b‖`` is 1-Lipschitz in ``a`` and moves by at most
``max_b δ(b)`` when every ``b`` is moved to ``r(b)`` (the nearest
representative is no farther than ``r(b*)``; and every representative lies
within ``min_{b∈v} δ(b) ≤ max_b δ(b)`` of a point of ``B``). Averaging::

    |CD_grid − CD_exact| ≤ mean_a δ(a) + max_b δ(b) + mean_b δ(b) + max_a δ(a)

(the data-dependent bound, :func:`grid_error_bound`). A priori, with
centroids: a centroid lies in its voxel, so ``δ ≤ √3·h``; and the mean
distance of a voxel's points to their centroid is at most the square root of
their total variance, ≤ ``√(3·h²/4) = √3·h/2``. Hence::

    |CD_grid − CD_exact| ≤ 3·√3·h                 (rep="centroid", grid_bound)
    |CD_grid − CD_exact| ≤ 2·√3·h                 (rep="centre": δ ≤ √3·h/2)

The voxel-centre bound is attained in the limit (two single points at far
corners of two voxels on a body diagonal). For centroids the tests build a
case reaching ``√3·h`` (a third of the bound); whether the remaining factor
can be attained is open. Centroids are nevertheless the default: a voxel's
displacements sum to zero, so the error cancels to first order wherever the
distance field is smooth, and on room-scale clouds the observed error is a
few percent of ``h`` (≈ 0.004–0.011 m at h = 0.2 m in our room and capture
tests), whereas voxel centres snap nearby surfaces onto the same centres and
bias the distance low (by 0.04–0.09 m at h = 0.2 m in the same tests).

Grid mode is fast when ``h`` is larger than the point spacing (few occupied
voxels): its cost is ``O(U_A · U_B)`` in the voxel *capacities*. The capacity
is static (a shape); the kernel reports an overflow flag when a cloud has more
occupied voxels than the capacity (the jax-md neighbour-list pattern), and the
host wrappers (:func:`chamfer`, :func:`chamfer_batch`) size it from an exact
count (:func:`grid_capacity`, bucketed to {2^k, 1.5·2^k} so recompiles stay
bounded) or, when a capacity is given and overflows, recount and retry once.
The voxel keys are grouped by one single-operand sort of packed int32 codes
(each row then finds its voxel by a binary search) when the cloud spans
< 1024 voxels per axis, else by a three-key sort (``lax.cond``); both sum a
voxel's rows in input order, so the centroids do not depend on the branch.

Per-task aggregates (:func:`chamfer_summary`): a sample's CD is defined iff it
emits geometry (≥ 1 valid point in the region) and the GT is non-empty. The
task's ``chamfer`` is the mean over its *defined* samples, ``chamfer_min`` the
minimum over them; both are NaN when no sample is defined. The count of
defined samples is returned as well so the report can say how many were used.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mdjax_kernels.common import bucket_size, valid_mask

#: Default block edge of the dense search (rows of A × rows of B per block).
DEFAULT_BLOCK = 1024
#: Default leaf size of the pruned search on accelerators (rows per k-d leaf,
#: within [leaf, 2·leaf)).
DEFAULT_LEAF = 128
#: Default leaf size on CPU, where the query leaves run one after another and
#: the cost is the distance tiles: halving the leaves halves the points
#: visited per query (≈ 1.6× faster at M = P = 20 000); on an accelerator
#: the leaves' sequential count is the cost, so it keeps :data:`DEFAULT_LEAF`.
CPU_LEAF = 64
#: Leaves of the other cloud visited per step of the pruned search.
PRUNED_STEP = 2
#: Relative slack on the squared leaf gaps of the pruned search (covers float32 rounding).
_GAP_SLACK = 1e-5
SEARCHES = ("pruned", "dense")
#: Default voxel edge (m) of the grid mode; a priori bound 3·√3·h ≈ 1.04 m,
#: observed error on room-scale clouds ≈ 0.01 m (see experiments/chamfer_timing.py).
DEFAULT_VOXEL = 0.20
#: Smallest voxel capacity chosen by the host wrappers.
MIN_CAPACITY = 256

_BIG_KEY = np.iinfo(np.int32).max


def grid_bound(voxel, *, rep="centroid"):
    """A priori bound on ``|CD_grid − CD_exact|`` for voxel edge ``h`` (m).

    ``3·√3·h`` for ``rep="centroid"``, ``2·√3·h`` for ``rep="centre"``.
    """
    return (3.0 if rep == "centroid" else 2.0) * math.sqrt(3.0) * voxel


# ---------------------------------------------------------------------------
# masks and shared preprocessing
# ---------------------------------------------------------------------------


def _in_region(xyz, region):
    """``bool[M]``: ``xyz: f32[M 3]`` inside the closed box ``region: f32[6]``."""
    if region is None:
        return jnp.ones(xyz.shape[:-1], bool)
    region = jnp.asarray(region, xyz.dtype)
    return jnp.all((xyz >= region[:3]) & (xyz <= region[3:]), axis=-1)


def point_weights(points, region=None):
    """Weights of the points that take part: valid and inside ``region``.

    Args:
      points: f32[M 4] world-frame points in metres, label last; pad label −1.
      region: optional f32[6] score-region AABB ``(xmin, ymin, zmin, xmax,
        ymax, zmax)``; an infinite box (or ``None``) means no restriction.

    Returns:
      f32[M] 1 for points that count, 0 otherwise.
    """
    xyz = points[..., :3]
    return (valid_mask(points) & _in_region(xyz, region)).astype(jnp.float32)


def _round_up(n, k):
    return -(-n // k) * k


def _block_of(n, block):
    """Static block edge: ``block`` or less for small clouds (multiple of 8)."""
    return int(min(block, _round_up(max(n, 1), 8)))


def _pad_rows(x, n):
    pad = n - x.shape[0]
    if pad == 0:
        return x
    return jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1))


# ---------------------------------------------------------------------------
# the blocked pairwise core (weighted, both directions from the same blocks)
# ---------------------------------------------------------------------------


class _Side(NamedTuple):
    """One cloud, Morton-sorted, padded and blocked for the pairwise core.

    Fields:
      xyz: f32[nb bs 3] coordinates, sorted along a Morton curve so that each
        block is spatially compact; padding rows at the end.
      pen: f32[nb bs] 0 for rows that take part, +inf for the others.
      w: f32[nb bs] weights (0 for rows that do not take part).
      mu: f32[nb 3] mean of each block's participating rows (0 if none): the
        local origin of the matmul form, which keeps its cancellation error ∝
        (distance to the block mean)² instead of (distance to the scene origin)².
    """

    xyz: jax.Array
    pen: jax.Array
    w: jax.Array
    mu: jax.Array


def _spread_bits(v):
    """Interleaves the low 10 bits of ``v: u32[...]`` with two zero bits each."""
    v = v & jnp.uint32(0x3FF)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    return (v | (v << 2)) & jnp.uint32(0x09249249)


def _morton(xyz, live):
    """``u32[M]`` 30-bit Morton keys over the live rows' bounding box (dead rows last)."""
    lo = jnp.min(jnp.where(live[:, None], xyz, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(live[:, None], xyz, -jnp.inf), axis=0)
    ext = jnp.max(jnp.where(jnp.isfinite(hi - lo), hi - lo, 0.0))
    scale = 1023.0 / jnp.maximum(ext, 1e-6)
    q = jnp.clip(jnp.floor((xyz - jnp.where(jnp.isfinite(lo), lo, 0.0)) * scale), 0, 1023)
    q = q.astype(jnp.uint32)
    key = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return jnp.where(live, key, jnp.uint32(0xFFFFFFFF))


def _side(xyz, w, *, block):
    """Builds a :class:`_Side` from ``xyz: f32[M 3]`` and weights ``w: f32[M]``."""
    n = xyz.shape[0]
    bs = _block_of(n, block)
    npad = _round_up(n, bs)
    live = w > 0
    key = _morton(xyz, live)
    _, x, y, z, w = lax.sort((key, xyz[:, 0], xyz[:, 1], xyz[:, 2], w), num_keys=1)
    xyz = jnp.stack([x, y, z], axis=-1)
    nb = npad // bs
    xyz = _pad_rows(xyz, npad).reshape(nb, bs, 3)
    w = _pad_rows(w, npad).reshape(nb, bs)
    live = (w > 0)[..., None]
    pen = jnp.where(w > 0, 0.0, jnp.inf)
    # Local origin: the mean of the block's live rows (robust to a few far
    # outliers sharing the block, unlike the box centre).
    nlive = jnp.sum(live, axis=1)
    mu = jnp.sum(jnp.where(live, xyz, 0.0), axis=1) / jnp.maximum(nlive, 1)
    return _Side(xyz, pen, w, mu)


def _sqdist(a, b, form):
    """``f32[ba bb]`` squared distances between ``a: f32[ba 3]``, ``b: f32[bb 3]``.

    ``"dot"``: ``|a|² + |b|² − 2 a·b`` clamped at 0 (float32 cancellation can
    make it negative); the caller passes coordinates relative to a local
    origin. ``"diff"``: ``Σ_k (a_k − b_k)²``, no cancellation, ≈ 3× slower on
    CPU.
    """
    if form == "diff":
        return sum((a[:, k, None] - b[None, :, k]) ** 2 for k in range(3))
    ab = lax.dot_general(a, b, (((1,), (1,)), ((), ())), precision=lax.Precision.HIGHEST)
    sa = jnp.sum(a * a, axis=-1)
    sb = jnp.sum(b * b, axis=-1)
    return jnp.maximum(sa[:, None] + sb[None, :] - 2.0 * ab, 0.0)


def _nn_sq_dense(A: _Side, B: _Side, *, form):
    """Squared NN distances both ways by visiting every block pair once.

    Returns (``f32[nA bA]`` A→B, ``f32[nB bB]`` B→A); each ``[bA, bB]`` block
    updates the running row minima and the running column minima.
    """

    def a_block(colmin, xa):
        a, pa, mu = xa
        a = a - mu

        def b_block(rowmin, xb):
            b, pb, cm = xb
            d = _sqdist(a, b - mu, form) + pa[:, None] + pb[None, :]
            return jnp.minimum(rowmin, jnp.min(d, axis=1)), jnp.minimum(cm, jnp.min(d, axis=0))

        rowmin0 = jnp.full(a.shape[0], jnp.inf, a.dtype)
        rowmin, colmin = lax.scan(b_block, rowmin0, (B.xyz, B.pen, colmin))
        return colmin, rowmin

    colmin0 = jnp.full(B.pen.shape, jnp.inf, B.xyz.dtype)
    colmin, rowmin = lax.scan(a_block, colmin0, (A.xyz, A.pen, A.mu))
    return rowmin, colmin


def _split_order(x, ws):
    """``i32[S n]``: per segment, its rows ordered along the longest live axis (dead last).

    ``x: f32[S n 3]``, ``ws: f32[S n]``. One single-operand ``uint32`` sort
    per call: each row's key packs its coordinate along the segment's longest
    axis, quantised to the ``32 − ⌈log2 n⌉`` high bits over the segment's live
    range (the top code reserved for dead rows), with its row index in the low
    bits, which is read back as the permutation. A single integer operand is
    ≈ 5× faster than a float key sorted with an index operand (argsort) on
    CPU, and no slower elsewhere. Rows whose coordinates fall in the same
    quantum (≤ 2⁻¹⁷ of the segment's extent at n ≤ 2¹⁵) are ordered by index;
    any order gives a valid k-d partition, on which the search is exact.
    """
    n = x.shape[1]
    ib = max(1, (n - 1).bit_length())
    vmax = (1 << (32 - ib)) - 1  # dead rows' code; live codes are 0 … vmax − 1
    live = (ws > 0)[..., None]
    lo = jnp.min(jnp.where(live, x, jnp.inf), axis=1)
    hi = jnp.max(jnp.where(live, x, -jnp.inf), axis=1)
    ext = jnp.where(jnp.isfinite(hi - lo), hi - lo, 0.0)
    axis = jnp.argmax(ext, axis=-1)
    v = jnp.take_along_axis(x, axis[:, None, None], axis=2)[..., 0]
    v0 = jnp.take_along_axis(jnp.where(jnp.isfinite(lo), lo, 0.0), axis[:, None], axis=1)
    e = jnp.take_along_axis(ext, axis[:, None], axis=1)
    scale = jnp.where(e > 0, (vmax - 1) / jnp.maximum(e, 1e-30), 0.0)
    q = jnp.clip(jnp.floor((v - v0) * scale), 0, vmax - 1).astype(jnp.uint32)
    q = jnp.where(ws > 0, q, jnp.uint32(vmax))
    iota = lax.broadcasted_iota(jnp.uint32, x.shape[:2], 1)
    key = lax.sort((q << ib) | iota, dimension=1)
    return (key & jnp.uint32((1 << ib) - 1)).astype(jnp.int32)


def _kd_side(xyz, w, *, leaf):
    """Builds a :class:`_Side` whose blocks are the leaves of a balanced k-d partition.

    ``L = ⌊log2(M / leaf)⌋`` rounds of median splits: at round ``l`` the rows
    form ``2^l`` equal contiguous segments; each segment is sorted along the
    longest axis of its live rows' bounding box (dead rows last;
    :func:`_split_order`), so its two
    halves are the two children. The leaves (``2^L`` blocks of ``bs =
    ⌈M / 2^L⌉`` rounded up to 8 rows, padding rows dead) are therefore
    spatially compact with nearly disjoint boxes. All shapes are static.
    """
    n = xyz.shape[0]
    levels = max(0, int(math.floor(math.log2(max(n / max(leaf, 1), 1.0)))))
    bs = _round_up(-(-n // (1 << levels)), 8)
    npad = bs << levels
    xyz = _pad_rows(xyz, npad)
    w = _pad_rows(w, npad)
    for lev in range(levels):
        seg = 1 << lev
        x = xyz.reshape(seg, npad // seg, 3)
        ws = w.reshape(seg, npad // seg)
        order = _split_order(x, ws)
        xyz = jnp.take_along_axis(x, order[..., None], axis=1).reshape(npad, 3)
        w = jnp.take_along_axis(ws, order, axis=1).reshape(npad)
    nb = 1 << levels
    xyz = xyz.reshape(nb, bs, 3)
    w = w.reshape(nb, bs)
    live = (w > 0)[..., None]
    pen = jnp.where(w > 0, 0.0, jnp.inf)
    nlive = jnp.sum(live, axis=1)
    mu = jnp.sum(jnp.where(live, xyz, 0.0), axis=1) / jnp.maximum(nlive, 1)
    return _Side(xyz, pen, w, mu)


def _boxes(side):
    """Bounding boxes ``(lo, hi): f32[nb 3]`` of each block's live rows (empty: +inf, −inf)."""
    live = (side.pen == 0)[..., None]
    lo = jnp.min(jnp.where(live, side.xyz, jnp.inf), axis=1)
    hi = jnp.max(jnp.where(live, side.xyz, -jnp.inf), axis=1)
    return lo, hi


def _gap_order(g2):
    """``i32[n]``: the blocks ordered by their squared gaps ``g2: f32[n]`` (≥ 0 or +inf).

    One single-operand ``uint32`` sort (the argsort of a float key with an
    index operand costs ≈ 4× more on CPU and was a third of the search): the
    bits of a non-negative float order like its value, so the key is the
    gap's bits with the low ``⌈log2 n⌉`` mantissa bits replaced by the block
    index. Gaps within a relative ``2^(⌈log2 n⌉ − 23)`` of each other may come
    out of order; the caller bounds the unvisited gaps by suffix minima.
    """
    n = g2.shape[0]
    ib = max(1, (n - 1).bit_length())
    bits = lax.bitcast_convert_type(g2, jnp.uint32)
    key = lax.sort(((bits >> ib) << ib) | jnp.arange(n, dtype=jnp.uint32))
    return (key & jnp.uint32((1 << ib) - 1)).astype(jnp.int32)


def _nn_sq_pruned(Q: _Side, D: _Side, *, form, step=PRUNED_STEP):
    """``f32[nQ bQ]`` exact squared NN distances from Q's rows to D (see module doc).

    Per query block: D's blocks sorted by the squared box gap, visited
    ``step`` at a time until the next gap exceeds the block's largest running
    minimum. Dead query rows get +inf.
    """
    nd, bd = D.pen.shape
    dlo, dhi = _boxes(D)
    # One extra empty block: the target of the padding indices past the end.
    dxyz = jnp.concatenate([D.xyz, jnp.zeros((1, bd, 3), D.xyz.dtype)])
    dpen = jnp.concatenate([D.pen, jnp.full((1, bd), jnp.inf, D.pen.dtype)])
    qlo, qhi = _boxes(Q)

    def one(x):
        a, pa, mu, lo, hi = x
        gap = jnp.maximum(jnp.maximum(lo[None] - dhi, dlo - hi[None]), 0.0)
        g2 = jnp.sum(gap * gap, axis=-1)
        g2 = jnp.where(jnp.isnan(g2), jnp.inf, g2)
        order = _gap_order(g2)
        # Suffix minima: the loop's test bounds every unvisited gap even where
        # the packed sort left two nearly equal gaps out of order.
        g2s = lax.cummin(jnp.concatenate([g2[order], jnp.full((step,), jnp.inf, g2.dtype)]),
                         reverse=True)
        order = jnp.concatenate([order, jnp.full((step,), nd, order.dtype)])
        live = pa == 0
        a = a - mu

        def cond(state):
            k, rowmin = state
            worst = jnp.max(jnp.where(live, rowmin, -jnp.inf))
            return (k < nd) & (g2s[k] * (1.0 - _GAP_SLACK) <= worst)

        def body(state):
            k, rowmin = state
            idx = lax.dynamic_slice_in_dim(order, k, step)
            b = dxyz[idx].reshape(step * bd, 3) - mu
            pb = dpen[idx].reshape(step * bd)
            d = _sqdist(a, b, form) + pb[None, :]
            return k + step, jnp.minimum(rowmin, jnp.min(d, axis=1))

        rowmin0 = jnp.full(a.shape[0], jnp.inf, a.dtype)
        _, rowmin = lax.while_loop(cond, body, (jnp.int32(0), rowmin0))
        return jnp.where(live, rowmin, jnp.inf)

    # Only the query blocks with a live row are searched (a block without one
    # returns +inf rows, as the loop above would): padded clouds and voxel
    # capacities leave most blocks empty. Their indices, in block order,
    # come from one small sort; a while loop visits the first ``nlive``.
    nq = Q.pen.shape[0]
    qlive = jnp.any(Q.pen == 0, axis=1)
    nlive = jnp.sum(qlive).astype(jnp.int32)
    lidx = lax.sort((jnp.where(qlive, 0, 1).astype(jnp.int32), jnp.arange(nq, dtype=jnp.int32)),
                    num_keys=1)[1]

    def visit(state):
        i, out = state
        j = lidx[i]
        row = one((Q.xyz[j], Q.pen[j], Q.mu[j], qlo[j], qhi[j]))
        return i + 1, lax.dynamic_update_index_in_dim(out, row, j, axis=0)

    out0 = jnp.full(Q.pen.shape, jnp.inf, Q.xyz.dtype)
    return lax.while_loop(lambda s: s[0] < nlive, visit, (jnp.int32(0), out0))[1]


def default_leaf():
    """Leaf size of the pruned search when none is given: :data:`CPU_LEAF` on CPU
    (read from ``jax.default_backend()`` at trace time), else :data:`DEFAULT_LEAF`."""
    return CPU_LEAF if jax.default_backend() == "cpu" else DEFAULT_LEAF


def _make_side(xyz, w, *, block, search):
    if search == "dense":
        return _side(xyz, w, block=DEFAULT_BLOCK if block is None else block)
    return _kd_side(xyz, w, leaf=default_leaf() if block is None else block)


def _directional_mean(minsq, w):
    """``Σ w·√minsq / Σ w`` over rows with ``w > 0`` (0/0 handled by the caller)."""
    d = jnp.sqrt(jnp.where(w > 0, minsq, 0.0))
    return jnp.sum(w * d) / jnp.maximum(jnp.sum(w), 1e-30)


def _weighted_cd(A: _Side, B: _Side, *, form, search="pruned"):
    if search == "dense":
        ra, rb = _nn_sq_dense(A, B, form=form)
    elif A.pen.shape == B.pen.shape:
        # Equal shapes (grid mode: both sides have the voxel capacity's rows):
        # both directions through one compiled search, mapped over the pair.
        Q = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), A, B)
        D = jax.tree_util.tree_map(lambda a, b: jnp.stack([b, a]), A, B)
        r = lax.map(lambda qd: _nn_sq_pruned(qd[0], qd[1], form=form), (Q, D))
        ra, rb = r[0], r[1]
    else:
        ra, rb = _nn_sq_pruned(A, B, form=form), _nn_sq_pruned(B, A, form=form)
    cd = _directional_mean(ra, A.w) + _directional_mean(rb, B.w)
    defined = (jnp.sum(A.w) > 0) & (jnp.sum(B.w) > 0)
    return jnp.where(defined, cd, jnp.nan)


# ---------------------------------------------------------------------------
# voxelisation (sort keys, unique, counts) with a fixed capacity
# ---------------------------------------------------------------------------


class Voxels(NamedTuple):
    """Occupied voxels of one cloud, padded to a fixed capacity.

    Fields:
      centres: f32[C 3] voxel centres ``h·(key + ½)`` in metres (0 for unused).
      counts: f32[C] number of points in each voxel (0 for unused slots).
      num: i32[] number of occupied voxels (may exceed C: then ``overflow``).
      overflow: bool[] more occupied voxels than the capacity C.
    """

    centres: jax.Array
    counts: jax.Array
    num: jax.Array
    overflow: jax.Array


def _voxel_keys(xyz, w, voxel):
    key = jnp.floor(xyz / voxel).astype(jnp.int32)
    return jnp.where((w > 0)[:, None], key, _BIG_KEY)


def _voxel_slots(key):
    """Groups voxel keys ``i32[M 3]`` (dead rows ``_BIG_KEY``) in lexicographic order.

    Returns ``(slot i32[M], skeys i32[M 3], first bool[M])``: ``slot[i]`` is
    the rank of row ``i``'s voxel among the occupied voxels in lexicographic
    key order (rows stay in their input order; dead rows get arbitrary slots
    and must be masked by the caller), ``skeys`` the keys sorted, and
    ``first`` marks the first sorted row of each occupied voxel, so
    ``skeys[first]`` are the occupied voxels in slot order.

    When every live key lies within 1024 voxels of the cloud's minimum per
    axis (204 m at h = 0.2 m) the three keys are packed into one int32 code
    and sorted alone (a single-operand sort, ≈ 7× faster on CPU than the
    code with an index operand), and each row finds its voxel's rank by a
    binary search of its code in the sorted codes; otherwise (``lax.cond``) a
    three-key sort with an index operand, its ranks scattered back to the rows.
    Both give the same slots.
    """
    m = key.shape[0]
    live = key[:, 0] != _BIG_KEY
    lo = jnp.min(jnp.where(live[:, None], key, _BIG_KEY), axis=0)
    rel = key - lo
    packable = jnp.all(jnp.where(live[:, None], rel < 1024, True))

    def firsts(sk):
        return jnp.concatenate([jnp.ones((1,), bool), jnp.any(sk[1:] != sk[:-1], axis=-1)]) & (
            sk[:, 0] != _BIG_KEY)

    def packed(_):
        r = jnp.clip(rel, 0, 1023)
        code = jnp.where(live, (r[:, 0] << 20) | (r[:, 1] << 10) | r[:, 2], _BIG_KEY)
        sc = lax.sort(code)
        sk = jnp.stack([(sc >> 20) & 1023, (sc >> 10) & 1023, sc & 1023], axis=-1) + lo
        sk = jnp.where((sc != _BIG_KEY)[:, None], sk, _BIG_KEY)
        first = firsts(sk)
        rank = jnp.cumsum(first) - 1
        pos = jnp.searchsorted(sc, code, side="left", method="scan")
        return rank[jnp.minimum(pos, m - 1)].astype(jnp.int32), sk, first

    def lexi(_):
        iota = jnp.arange(m, dtype=jnp.int32)
        order = lax.sort((key[:, 0], key[:, 1], key[:, 2], iota), num_keys=3)[3]
        sk = key[order]
        first = firsts(sk)
        rank = (jnp.cumsum(first) - 1).astype(jnp.int32)
        return jnp.zeros(m, jnp.int32).at[order].set(rank), sk, first

    return lax.cond(packable, packed, lexi, None)


def voxelise(xyz, w, voxel, *, capacity, rep="centroid"):
    """Quantises a weighted cloud to one representative point per occupied voxel.

    Args:
      xyz: f32[M 3] coordinates in metres.
      w: f32[M] weights; rows with 0 are ignored.
      voxel: f32[] voxel edge ``h`` in metres (traced).
      capacity: static number of voxel slots ``C``.
      rep: static; ``"centroid"`` (weighted mean of the voxel's points) or
        ``"centre"`` (``h·(floor(x / h) + ½)``).

    Returns:
      :class:`Voxels` with ``C`` slots (voxels in lexicographic key order;
      slots past ``C`` are dropped and flagged by ``overflow``);
      voxel ``v`` has count ``Σ_{x ∈ v} w(x)``.
    """
    voxel = jnp.asarray(voxel, xyz.dtype)
    slot, sk, first = _voxel_slots(_voxel_keys(xyz, w, voxel))
    live = w > 0
    num = jnp.sum(first).astype(jnp.int32)
    seg = jnp.where(live & (slot < capacity), slot, capacity)  # slot C = dropped
    # Rows are summed in input order (within a voxel: the order of the
    # former stable key sort, so the sums are unchanged).
    counts = jnp.zeros(capacity + 1, w.dtype).at[seg].add(w)[:capacity]
    if rep == "centre":
        rank = jnp.cumsum(first) - 1
        at = jnp.where(first & (rank < capacity), rank, capacity)
        keys = jnp.zeros((capacity + 1, 3), jnp.int32).at[at].set(sk)[:capacity]
        centres = (keys.astype(xyz.dtype) + 0.5) * voxel
    else:
        pts = xyz * w[:, None]
        sums = jnp.zeros((capacity + 1, 3), xyz.dtype).at[seg].add(pts)[:capacity]
        centres = sums / jnp.maximum(counts, 1e-30)[:, None]
    centres = jnp.where((counts > 0)[:, None], centres, 0.0)
    return Voxels(centres, counts, num, num > capacity)


def _count_voxels(xyz, w, voxel):
    """``i32[]`` number of occupied voxels of a weighted cloud (no capacity)."""
    return jnp.sum(_voxel_slots(_voxel_keys(xyz, w, jnp.asarray(voxel, xyz.dtype)))[2]).astype(jnp.int32)


# ---------------------------------------------------------------------------
# jittable kernels: one pair, and one task (N samples sharing a GT)
# ---------------------------------------------------------------------------


def _gt_side(gt, region, *, mode, voxel, capacity, block, rep, search):
    """GT-side structure, built once per task. Returns (side, centre, overflow)."""
    xyz = gt[:, :3]
    w = point_weights(gt, region)
    # Centre on the GT centroid (accuracy of the matmul form, harmless otherwise).
    centre = jnp.sum(xyz * w[:, None], axis=0) / jnp.maximum(jnp.sum(w), 1.0)
    if mode == "exact":
        return _make_side(xyz - centre, w, block=block, search=search), centre, jnp.zeros((), bool)
    vox = voxelise(xyz, w, voxel, capacity=capacity, rep=rep)
    return (_make_side(vox.centres - centre, vox.counts, block=block, search=search), centre,
            vox.overflow)


def _sample_cd(points, gside, centre, region, *, mode, voxel, capacity, block, form, rep, search):
    xyz = points[:, :3]
    w = point_weights(points, region)
    if mode == "exact":
        side = _make_side(xyz - centre, w, block=block, search=search)
        overflow = jnp.zeros((), bool)
    else:
        vox = voxelise(xyz, w, voxel, capacity=capacity, rep=rep)
        side = _make_side(vox.centres - centre, vox.counts, block=block, search=search)
        overflow = vox.overflow
    return _weighted_cd(side, gside, form=form, search=search), overflow


def _check_mode(mode, form, rep="centroid", search="pruned", block=None):
    if mode not in ("exact", "grid"):
        raise ValueError(f"mode: expected 'exact' or 'grid', got {mode!r}")
    if form not in ("diff", "dot"):
        raise ValueError(f"form: expected 'diff' or 'dot', got {form!r}")
    if rep not in ("centroid", "centre"):
        raise ValueError(f"rep: expected 'centroid' or 'centre', got {rep!r}")
    if search not in SEARCHES:
        raise ValueError(f"search: expected one of {SEARCHES}, got {search!r}")
    if block is not None and (not isinstance(block, (int, np.integer)) or block < 1):
        raise ValueError(f"block: expected a positive int or None, got {block!r}")


@functools.partial(jax.jit, static_argnames=("mode", "capacity", "block", "form", "rep", "search"))
def chamfer_task(points, gt, region=None, voxel=DEFAULT_VOXEL, *, mode="exact", capacity=None,
                 block=None, form="dot", rep="centroid", search="pruned"):
    """Chamfer distance of each of a task's N samples to the task's GT (jitted).

    The GT-side structure (centred, blocked; voxelised in grid mode) is built
    once and shared by the N samples, which are mapped with ``lax.map``.

    Args:
      points: f32[N M 4] generated worlds in metres, label last; pad label −1.
      gt: f32[P 4] GT cloud of the task (labels ignored except −1 = padding).
      region: optional f32[6] score-region AABB; ``None`` or an infinite box
        means no restriction. Points of both clouds outside are dropped.
      voxel: f32[] voxel edge ``h`` in metres for ``mode="grid"`` (traced).
      mode: ``"exact"`` or ``"grid"`` (static).
      capacity: static voxel capacity per cloud (grid mode); ``None`` means
        ``max(M, P)``, which can never overflow.
      block: static rows per block: the k-d leaf size of the pruned search
        (``None``: :func:`default_leaf`) or the block edge of the dense scan
        (``None``: :data:`DEFAULT_BLOCK`).
      form: ``"dot"`` (``|a|² + |b|² − 2a·b`` about the block mean, clamped
        at 0; default) or ``"diff"`` (coordinate differences).
      rep: grid representative, ``"centroid"`` (default) or ``"centre"``.
      search: ``"pruned"`` (exact k-d leaf search, default) or ``"dense"``
        (all pairs); both give the same nearest-neighbour minima.

    Returns:
      (cd, overflow): f32[N] Chamfer distances in metres (NaN when undefined),
      bool[] true when some cloud had more occupied voxels than ``capacity``
      (the grid values are then wrong; retry with a larger capacity).
    """
    _check_mode(mode, form, rep, search, block)
    if capacity is None:
        capacity = max(points.shape[-2], gt.shape[-2])
    kw = dict(mode=mode, voxel=voxel, capacity=capacity, block=block, rep=rep, search=search)
    gside, centre, g_over = _gt_side(gt, region, **kw)
    cd, s_over = lax.map(lambda p: _sample_cd(p, gside, centre, region, form=form, **kw),
                         points)
    return cd, g_over | jnp.any(s_over)


@functools.partial(jax.jit, static_argnames=("mode", "capacity", "block", "form", "rep", "search"))
def chamfer_tasks(points, gt, region=None, voxel=DEFAULT_VOXEL, *, mode="exact", capacity=None,
                  block=None, form="dot", rep="centroid", search="pruned"):
    """:func:`chamfer_task` over T tasks: ``points: f32[T N M 4]``, ``gt: f32[T P 4]``.

    Args (beyond :func:`chamfer_task`'s options):
      region: optional f32[6] (shared) or f32[T 6] (per task); ``None``: no region.
      voxel: f32[] grid-mode voxel edge in metres (traced).

    Returns:
      ``(f32[T N], bool[])``. Tasks are visited with ``lax.map`` so memory
      stays that of one task.
    """
    _check_mode(mode, form, rep, search, block)
    kw = dict(mode=mode, capacity=capacity, block=block, form=form, rep=rep, search=search)
    if region is None:
        cd, over = lax.map(lambda x: chamfer_task(x[0], x[1], None, voxel, **kw), (points, gt))
    else:
        region = jnp.broadcast_to(jnp.asarray(region, jnp.float32), (points.shape[0], 6))
        cd, over = lax.map(lambda x: chamfer_task(x[0], x[1], x[2], voxel, **kw), (points, gt, region))
    return cd, jnp.any(over)


# ---------------------------------------------------------------------------
# host-side wrappers (capacity sizing and overflow retry)
# ---------------------------------------------------------------------------


@jax.jit
def _max_voxels(points, region, voxel):
    """``i32[]`` largest number of occupied voxels over the clouds ``f32[... M 4]``."""
    flat = points.reshape(-1, *points.shape[-2:])
    if region is None:
        regs = None
    else:
        lead = points.shape[:-2]
        region = jnp.asarray(region, jnp.float32)
        # region is f32[6] or f32[T 6]; broadcast over the trailing batch axes.
        region = region.reshape(region.shape[:-1] + (1,) * (len(lead) - region.ndim + 1) + (6,))
        regs = jnp.broadcast_to(region, lead + (6,)).reshape(-1, 6)

    def one(x):
        p, r = x
        return _count_voxels(p[:, :3], point_weights(p, r), voxel)

    if regs is None:
        return jnp.max(lax.map(lambda p: one((p, None)), flat))
    return jnp.max(lax.map(one, (flat, regs)))


def grid_capacity(points, gt, *, region=None, voxel=DEFAULT_VOXEL):
    """Host helper: a bucketed voxel capacity that fits every cloud given.

    Args:
      points: f32[... M 4] generated worlds (any leading batch axes).
      gt: f32[... P 4] GT cloud(s).
      region: optional f32[6] or f32[T 6] score region.
      voxel: voxel edge in metres.

    Returns:
      int, ``bucket_size(max occupied voxels)``, capped at ``max(M, P)``.
    """
    gt_region = region
    n = max(int(_max_voxels(points, region, voxel)), int(_max_voxels(gt, gt_region, voxel)))
    return int(min(bucket_size(n, minimum=MIN_CAPACITY), max(points.shape[-2], gt.shape[-2])))


def chamfer_batch(points, gt, *, region=None, mode="exact", voxel=DEFAULT_VOXEL,
                  block=None, capacity=None, form="dot", rep="centroid", search="pruned"):
    """Per-sample Chamfer distances for one task or many (host entry point).

    Args:
      points: f32[N M 4] (one task) or f32[T N M 4] generated worlds in
        metres, label last; pad label −1.
      gt: f32[P 4] (one task) or f32[T P 4] GT clouds, shared by each task's
        N samples; padding rows label −1.
      region: optional score-region AABB, f32[6] or f32[T 6].
      mode: ``"exact"`` or ``"grid"``.
      voxel: voxel edge ``h`` (m) for grid mode; error ≤ :func:`grid_bound`.
      block: rows per block (k-d leaf size, or dense block edge); ``None``
        picks the search's default.
      capacity: voxel capacity; ``None`` sizes it from an exact count of the
        occupied voxels (one extra sort per cloud). When given and too small,
        the kernel's overflow flag triggers one retry with the counted
        capacity (bucketed to {2^k, 1.5·2^k}, so recompiles stay bounded).
      form: ``"dot"`` or ``"diff"`` distance evaluation (see module doc).
      rep: grid representative, ``"centroid"`` or ``"centre"``.
      search: ``"pruned"`` (default) or ``"dense"`` nearest-neighbour search.

    Returns:
      f32[N] or f32[T N] Chamfer distances in metres; NaN when undefined.
    """
    _check_mode(mode, form, rep, search, block)
    points = jnp.asarray(points, jnp.float32)
    gt = jnp.asarray(gt, jnp.float32)
    fn = {3: chamfer_task, 4: chamfer_tasks}.get(points.ndim)
    if fn is None or gt.ndim != points.ndim - 1:
        raise ValueError(f"points/gt: expected [N M 4]/[P 4] or [T N M 4]/[T P 4], got "
                         f"{points.shape}/{gt.shape}")
    if region is not None:
        region = jnp.asarray(region, jnp.float32)
    if mode == "exact":
        return fn(points, gt, region, voxel, mode=mode, block=block, form=form, rep=rep,
                  search=search)[0]
    if capacity is None:
        capacity = grid_capacity(points, gt, region=region, voxel=voxel)
    for _ in range(2):
        cd, overflow = fn(points, gt, region, voxel, mode=mode, capacity=int(capacity), block=block,
                          form=form, rep=rep, search=search)
        if not bool(overflow):
            return cd
        # Overflow: size the capacity from an exact count (one recompile).
        capacity = grid_capacity(points, gt, region=region, voxel=voxel)
    raise RuntimeError(f"chamfer_batch: voxel capacity {capacity} still overflows")


def chamfer(points, gt, *, region=None, mode="exact", voxel=DEFAULT_VOXEL, block=None,
            capacity=None, form="dot", rep="centroid", search="pruned"):
    """Chamfer distance of one generated world to its GT (host entry point).

    ``CD(A, B) = mean_a min_b ‖a − b‖ + mean_b min_a ‖a − b‖`` over valid
    points inside ``region``; see the module docstring for the estimators.

    Args:
      points: f32[M 4] generated world in metres, label last; pad label −1.
      gt: f32[P 4] GT cloud; pad label −1.
      region: optional f32[6] score-region AABB (infinite box = none).
      mode: ``"exact"`` or ``"grid"``.
      voxel: voxel edge ``h`` (m) for grid mode; error ≤ :func:`grid_bound`.
      block: rows per block; see :func:`chamfer_batch`.
      capacity: voxel capacity (grid mode); see :func:`chamfer_batch`.
      form: ``"dot"`` or ``"diff"``.
      rep: grid representative, ``"centroid"`` or ``"centre"``.
      search: ``"pruned"`` (default) or ``"dense"``.

    Returns:
      f32[] Chamfer distance in metres; NaN when either side is empty.
    """
    points = jnp.asarray(points, jnp.float32)
    return chamfer_batch(points[None], gt, region=region, mode=mode, voxel=voxel, block=block,
                         capacity=capacity, form=form, rep=rep, search=search)[0]


@jax.jit
def grid_error_bound(points, gt, region=None, voxel=DEFAULT_VOXEL):
    """Data-dependent bound on ``|CD_grid − CD_exact|`` for one pair (jitted).

    ``mean_a δ(a) + max_b δ(b) + mean_b δ(b) + max_a δ(a)`` with ``δ(x) =
    ‖x − r(x)‖`` the distance of a point to its voxel's centroid; never larger
    than :func:`grid_bound` ``= 3·√3·h``.

    Args:
      points: f32[M 4] generated world; gt: f32[P 4] GT cloud.
      region: optional f32[6] score region.
      voxel: f32[] voxel edge in metres.

    Returns:
      f32[] bound in metres; NaN when the Chamfer distance is undefined.
    """

    def disp(p):
        xyz = p[:, :3]
        w = point_weights(p, region)
        key = _voxel_keys(xyz, w, jnp.asarray(voxel, xyz.dtype))
        # The centroid of each point's voxel, by a sort and a segment sum.
        kx, ky, kz = key[:, 0], key[:, 1], key[:, 2]
        order = jnp.lexsort((kz, ky, kx))
        ks = key[order]
        new = jnp.concatenate([jnp.ones((1,), bool), jnp.any(ks[1:] != ks[:-1], axis=-1)])
        seg = jnp.cumsum(new) - 1
        ws = w[order]
        xs = xyz[order]
        n = xyz.shape[0]
        cnt = jax.ops.segment_sum(ws, seg, num_segments=n)
        cen = jax.ops.segment_sum(xs * ws[:, None], seg, num_segments=n) / jnp.maximum(cnt, 1e-30)[:, None]
        d = jnp.sqrt(jnp.sum((xs - cen[seg]) ** 2, axis=-1))
        tot = jnp.sum(ws)
        return jnp.sum(ws * d) / jnp.maximum(tot, 1.0), jnp.max(jnp.where(ws > 0, d, 0.0)), tot

    ma, xa, na = disp(points)
    mb, xb, nb = disp(gt)
    return jnp.where((na > 0) & (nb > 0), ma + xb + mb + xa, jnp.nan)


# ---------------------------------------------------------------------------
# per-task aggregates
# ---------------------------------------------------------------------------


class ChamferSummary(NamedTuple):
    """Per-task Chamfer aggregates.

    Fields:
      mean: f32[...] mean CD over the task's defined samples (NaN if none).
      min: f32[...] CD_min, the minimum over defined samples (NaN if none).
      num_defined: i32[...] number of samples with a defined CD.
    """

    mean: jax.Array
    min: jax.Array
    num_defined: jax.Array


@jax.jit
def chamfer_summary(cd):
    """Per-task mean and CD_min from per-sample distances.

    Args:
      cd: f32[... N] per-sample Chamfer distances, NaN where undefined (the
        sample emitted no geometry in the region, or the GT is empty).

    Returns:
      :class:`ChamferSummary` over the last axis: ``mean = Σ_{i∈D} cd_i /
      |D|`` and ``min = min_{i∈D} cd_i`` over the defined samples ``D``; NaN
      when ``D = ∅`` (never 0).
    """
    ok = ~jnp.isnan(cd)
    n = jnp.sum(ok, axis=-1)
    total = jnp.sum(jnp.where(ok, cd, 0.0), axis=-1)
    mean = jnp.where(n > 0, total / jnp.maximum(n, 1), jnp.nan)
    lo = jnp.where(n > 0, jnp.min(jnp.where(ok, cd, jnp.inf), axis=-1), jnp.nan)
    return ChamferSummary(mean, lo, n.astype(jnp.int32))
