"""Grid- and exact-mode Chamfer of ``kernels.chamfer`` equal, bit for bit, a frozen copy of the kernel.

The reference below is ``kernels/chamfer.py`` as of commit 77ec5f4 (the kernel
path of :func:`chamfer_tasks`, docstrings dropped), kept verbatim so that
later speed work on the live kernel is checked against the exact values it
replaced: per-sample distances (compared as ``uint32`` bit patterns, NaN
included) and the overflow flag, for ``mode="grid"`` and ``mode="exact"``, on
random clouds, room-like clouds, padding rows, points on voxel boundaries,
empty worlds and an empty GT, score regions, a far outlier (the three-key
voxel sort) and capacities that overflow.

XLA:CPU contracts multiply-adds and rewrites divisions by a broadcast into
reciprocal multiplies depending on how it fuses a program, so equal source
does not by itself guarantee equal bits: these tests are what does.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from mdjax_kernels import chamfer as C
from mdjax_kernels.common import valid_mask

# ---------------------------------------------------------------------------
# frozen reference (kernels/chamfer.py at 77ec5f4)
# ---------------------------------------------------------------------------


DEFAULT_VOXEL = 0.20


def _ref_default_leaf():
    return 64 if jax.default_backend() == "cpu" else 128


DEFAULT_BLOCK = 1024


PRUNED_STEP = 2


_GAP_SLACK = 1e-5


_BIG_KEY = np.iinfo(np.int32).max


def _in_region(xyz, region):
    if region is None:
        return jnp.ones(xyz.shape[:-1], bool)
    region = jnp.asarray(region, xyz.dtype)
    return jnp.all((xyz >= region[:3]) & (xyz <= region[3:]), axis=-1)


def point_weights(points, region=None):
    xyz = points[..., :3]
    return (valid_mask(points) & _in_region(xyz, region)).astype(jnp.float32)


def _round_up(n, k):
    return -(-n // k) * k


def _block_of(n, block):
    return int(min(block, _round_up(max(n, 1), 8)))


def _pad_rows(x, n):
    pad = n - x.shape[0]
    if pad == 0:
        return x
    return jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1))


class _Side(NamedTuple):

    xyz: jax.Array
    pen: jax.Array
    w: jax.Array
    mu: jax.Array


def _spread_bits(v):
    v = v & jnp.uint32(0x3FF)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    return (v | (v << 2)) & jnp.uint32(0x09249249)


def _morton(xyz, live):
    lo = jnp.min(jnp.where(live[:, None], xyz, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(live[:, None], xyz, -jnp.inf), axis=0)
    ext = jnp.max(jnp.where(jnp.isfinite(hi - lo), hi - lo, 0.0))
    scale = 1023.0 / jnp.maximum(ext, 1e-6)
    q = jnp.clip(jnp.floor((xyz - jnp.where(jnp.isfinite(lo), lo, 0.0)) * scale), 0, 1023)
    q = q.astype(jnp.uint32)
    key = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return jnp.where(live, key, jnp.uint32(0xFFFFFFFF))


def _side(xyz, w, *, block):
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
    if form == "diff":
        return sum((a[:, k, None] - b[None, :, k]) ** 2 for k in range(3))
    ab = lax.dot_general(a, b, (((1,), (1,)), ((), ())), precision=lax.Precision.HIGHEST)
    sa = jnp.sum(a * a, axis=-1)
    sb = jnp.sum(b * b, axis=-1)
    return jnp.maximum(sa[:, None] + sb[None, :] - 2.0 * ab, 0.0)


def _nn_sq_dense(A: _Side, B: _Side, *, form):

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
    live = (side.pen == 0)[..., None]
    lo = jnp.min(jnp.where(live, side.xyz, jnp.inf), axis=1)
    hi = jnp.max(jnp.where(live, side.xyz, -jnp.inf), axis=1)
    return lo, hi


def _gap_order(g2):
    n = g2.shape[0]
    ib = max(1, (n - 1).bit_length())
    bits = lax.bitcast_convert_type(g2, jnp.uint32)
    key = lax.sort(((bits >> ib) << ib) | jnp.arange(n, dtype=jnp.uint32))
    return (key & jnp.uint32((1 << ib) - 1)).astype(jnp.int32)


def _nn_sq_pruned(Q: _Side, D: _Side, *, form, step=PRUNED_STEP):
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

    return lax.map(one, (Q.xyz, Q.pen, Q.mu, qlo, qhi))


def _make_side(xyz, w, *, block, search):
    if search == "dense":
        return _side(xyz, w, block=DEFAULT_BLOCK if block is None else block)
    return _kd_side(xyz, w, leaf=_ref_default_leaf() if block is None else block)


def _directional_mean(minsq, w):
    d = jnp.sqrt(jnp.where(w > 0, minsq, 0.0))
    return jnp.sum(w * d) / jnp.maximum(jnp.sum(w), 1e-30)


def _weighted_cd(A: _Side, B: _Side, *, form, search="pruned"):
    if search == "dense":
        ra, rb = _nn_sq_dense(A, B, form=form)
    else:
        ra, rb = _nn_sq_pruned(A, B, form=form), _nn_sq_pruned(B, A, form=form)
    cd = _directional_mean(ra, A.w) + _directional_mean(rb, B.w)
    defined = (jnp.sum(A.w) > 0) & (jnp.sum(B.w) > 0)
    return jnp.where(defined, cd, jnp.nan)


class Voxels(NamedTuple):

    centres: jax.Array
    counts: jax.Array
    num: jax.Array
    overflow: jax.Array


def _voxel_keys(xyz, w, voxel):
    key = jnp.floor(xyz / voxel).astype(jnp.int32)
    return jnp.where((w > 0)[:, None], key, _BIG_KEY)


def _voxel_slots(key):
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


def _gt_side(gt, region, *, mode, voxel, capacity, block, rep, search):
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


@functools.partial(jax.jit, static_argnames=("mode", "capacity", "block", "form", "rep", "search"))
def ref_chamfer_task(points, gt, region=None, voxel=DEFAULT_VOXEL, *, mode="exact", capacity=None,
                 block=None, form="dot", rep="centroid", search="pruned"):
    if capacity is None:
        capacity = max(points.shape[-2], gt.shape[-2])
    kw = dict(mode=mode, voxel=voxel, capacity=capacity, block=block, rep=rep, search=search)
    gside, centre, g_over = _gt_side(gt, region, **kw)
    cd, s_over = lax.map(lambda p: _sample_cd(p, gside, centre, region, form=form, **kw),
                         points)
    return cd, g_over | jnp.any(s_over)


@functools.partial(jax.jit, static_argnames=("mode", "capacity", "block", "form", "rep", "search"))
def ref_chamfer_tasks(points, gt, region=None, voxel=DEFAULT_VOXEL, *, mode="exact", capacity=None,
                  block=None, form="dot", rep="centroid", search="pruned"):
    kw = dict(mode=mode, capacity=capacity, block=block, form=form, rep=rep, search=search)
    if region is None:
        cd, over = lax.map(lambda x: ref_chamfer_task(x[0], x[1], None, voxel, **kw), (points, gt))
    else:
        region = jnp.broadcast_to(jnp.asarray(region, jnp.float32), (points.shape[0], 6))
        cd, over = lax.map(lambda x: ref_chamfer_task(x[0], x[1], x[2], voxel, **kw), (points, gt, region))
    return cd, jnp.any(over)


# ---------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------


def _room(rng, n, *, size=(6.0, 5.0, 2.7), jitter=0.01, objects=4, shift=(0.0, 0.0, 0.0)):
    """``f32[n 4]`` points on a room's faces and a few boxes (label 0), plus jitter (m)."""
    size = np.asarray(size, float)
    boxes = [(np.zeros(3), size)]
    for _ in range(objects):
        ext = rng.uniform([0.4, 0.4, 0.4], [1.5, 1.5, 1.8])
        lo = rng.uniform(0, 1, 3) * (size - ext)
        lo[2] = 0.0
        boxes.append((lo, lo + ext))
    xyz = np.empty((n, 3))
    pick = rng.integers(0, len(boxes) * 6, n)
    for i in range(len(boxes) * 6):
        lo, hi = boxes[i // 6]
        ax, side = (i % 6) // 2, i % 2
        sel = pick == i
        xyz[sel] = lo + rng.uniform(0, 1, (int(sel.sum()), 3)) * (hi - lo)
        xyz[sel, ax] = (lo, hi)[side][ax]
    xyz += rng.normal(0, jitter, xyz.shape) + np.asarray(shift)
    return np.c_[xyz, np.zeros(n)].astype(np.float32)


def _pad(x, rows, rng, frac=0.0):
    """Pads ``x: f32[n 4]`` to ``rows`` with label −1 rows (finite xyz) and marks ``frac`` of it as padding."""
    out = np.zeros((rows, 4), np.float32)
    out[:, 3] = -1.0
    out[:, :3] = rng.uniform(-1, 1, (rows, 3))
    out[: len(x)] = x
    if frac:
        out[: len(x), 3][rng.uniform(size=len(x)) < frac] = -1.0
    return out


def _case(name, seed=0):
    """``(points f32[T N M 4], gt f32[T P 4], region f32[T 6] | None)`` for a named family."""
    rng = np.random.default_rng(seed)
    T, N, M, P = 2, 3, 1536, 2048
    if name == "random":
        pts = np.c_[rng.uniform(-2, 2, (T * N * M, 3)), np.zeros(T * N * M)].astype(np.float32).reshape(T, N, M, 4)
        gt = np.c_[rng.normal(0, 1.5, (T * P, 3)), np.zeros(T * P)].astype(np.float32).reshape(T, P, 4)
        return pts, gt, None
    if name in ("rooms", "region", "padding"):
        gt = np.stack([_pad(_room(rng, P - 300 * t), P, rng) for t in range(T)])
        pts = np.stack([np.stack([_pad(_room(rng, M - 200 * i, jitter=0.03, shift=rng.normal(0, 0.3, 3)), M, rng,
                                       frac=0.3 if name == "padding" else 0.0)
                                  for i in range(N)]) for t in range(T)])
        region = None
        if name == "region":
            region = np.array([[0.0, 0.0, 0.0, 4.0, 3.5, 2.0], [-1.0, 0.5, -1.0, 9.0, 9.0, 1.5]], np.float32)
        return pts, gt, region
    if name == "boundaries":  # every coordinate a multiple of the voxel edge 0.2 (and of 0.1)
        g = (rng.integers(-15, 15, (T * P, 3)) * np.float32(0.1)).astype(np.float32)
        p = (rng.integers(-15, 15, (T * N * M, 3)) * np.float32(0.2)).astype(np.float32)
        return (np.c_[p, np.zeros(len(p))].astype(np.float32).reshape(T, N, M, 4),
                np.c_[g, np.zeros(len(g))].astype(np.float32).reshape(T, P, 4), None)
    if name == "empty":  # an empty world in task 0, an empty GT in task 1
        pts, gt, _ = _case("rooms", seed)
        pts[0, 1, :, 3] = -1.0
        gt[1, :, 3] = -1.0
        return pts, gt, None
    if name == "far_outlier":  # > 1024 voxels along x: the three-key voxel sort
        pts, gt, _ = _case("rooms", seed)
        pts[0, 0, :5, 0] += 400.0
        gt[1, :3, 0] -= 300.0
        return pts, gt, None
    raise ValueError(name)


def _bits(x):
    return np.asarray(x, np.float32).view(np.uint32)


def _check(name, seed, **kw):
    pts, gt, region = (None if a is None else jnp.asarray(a) for a in _case(name, seed))
    voxel = jnp.float32(kw.pop("voxel", 0.2))
    new = C.chamfer_tasks(pts, gt, region, voxel, **kw)  # both jitted: one compile per shape and options
    old = ref_chamfer_tasks(pts, gt, region, voxel, **kw)
    np.testing.assert_array_equal(_bits(new[0]), _bits(old[0]), err_msg=f"{name} {seed} {kw}")
    assert bool(new[1]) == bool(old[1])
    return np.asarray(new[0]), bool(new[1])


# ---------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["random", "rooms", "region", "padding", "boundaries", "empty", "far_outlier"])
def test_grid_bit_identical(name):
    cd, over = _check(name, 1, mode="grid", capacity=2048, form="diff")
    assert not over
    if name == "empty":
        assert np.isnan(cd[0, 1]) and np.all(np.isnan(cd[1])) and np.all(np.isfinite(cd[0, [0, 2]]))


def test_grid_bit_identical_other_seeds_and_forms():
    for seed in (2, 3):
        _check("rooms", seed, mode="grid", capacity=2048, form="diff")
    _check("padding", 4, mode="grid", capacity=2048, form="dot")
    _check("rooms", 5, mode="grid", capacity=2048, form="diff", rep="centre")
    _check("rooms", 6, mode="grid", capacity=2048, form="diff", voxel=0.1)


def test_grid_overflow_bit_identical():
    # 128 slots: every cloud overflows; values (wrong, flagged) and the flag must still agree.
    _, over = _check("rooms", 7, mode="grid", capacity=128, form="diff")
    assert over
    _check("rooms", 7, mode="grid", capacity=None, form="diff")  # capacity max(M, P): never overflows


@pytest.mark.parametrize("name", ["rooms", "padding", "empty"])
def test_exact_bit_identical(name):
    _check(name, 8, mode="exact", form="diff")


def test_exact_dot_and_dense_bit_identical():
    _check("region", 9, mode="exact", form="dot")
    _check("random", 10, mode="exact", form="diff", search="dense")
