"""The fast paths of kernels.chamfer give the results of the forms they replaced.

* ``_voxel_slots`` (one single-operand sort of the packed voxel codes and a
  binary search per row) against the previous voxeliser, kept here as
  :func:`ref_voxelise` (a sort of the codes with an index operand, sums in
  sorted order): bit for bit, on both sort branches and on overflow.
* ``_split_order`` / ``_gap_order`` (packed ``uint32`` sort keys instead of
  float argsorts): permutations with the k-d / visiting properties the
  search's exactness proof needs.
* The pruned search with the CPU leaf size and the packed gap order against
  the all-pairs search and a float64 cKDTree, per point, on uniform clouds,
  clouds of many coincident points and far-apart clusters.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from scipy.spatial import cKDTree

from mdjax_kernels import chamfer as C

BIG = np.iinfo(np.int32).max


def ref_voxelise(xyz, w, voxel, *, capacity, rep="centroid"):
    """The voxeliser before the single-operand sort (sums in key-sorted row order)."""
    voxel = jnp.asarray(voxel, xyz.dtype)
    key = C._voxel_keys(xyz, w, voxel)
    live = key[:, 0] != BIG
    lo = jnp.min(jnp.where(live[:, None], key, BIG), axis=0)
    rel = key - lo
    packable = jnp.all(jnp.where(live[:, None], rel < 1024, True))
    iota = jnp.arange(key.shape[0], dtype=jnp.int32)

    def packed(_):
        r = jnp.clip(rel, 0, 1023)
        code = jnp.where(live, (r[:, 0] << 20) | (r[:, 1] << 10) | r[:, 2], BIG)
        return lax.sort((code, iota), num_keys=1)[1]

    def lexi(_):
        return lax.sort((key[:, 0], key[:, 1], key[:, 2], iota), num_keys=3)[3]

    order = lax.cond(packable, packed, lexi, None)
    k = key[order]
    ws = w[order]
    lv = ws > 0
    new = jnp.concatenate([jnp.ones((1,), bool), jnp.any(k[1:] != k[:-1], axis=-1)]) & lv
    seg = jnp.cumsum(new) - 1
    num = jnp.sum(new).astype(jnp.int32)
    seg = jnp.where(lv & (seg < capacity), seg, capacity)
    counts = jnp.zeros(capacity + 1, ws.dtype).at[seg].add(ws)[:capacity]
    if rep == "centre":
        first = jnp.where(new, seg, capacity)
        keys = jnp.zeros((capacity + 1, 3), jnp.int32).at[first].set(k)[:capacity]
        centres = (keys.astype(xyz.dtype) + 0.5) * voxel
    else:
        sums = jnp.zeros((capacity + 1, 3), xyz.dtype).at[seg].add(xyz[order] * ws[:, None])[:capacity]
        centres = sums / jnp.maximum(counts, 1e-30)[:, None]
    centres = jnp.where((counts > 0)[:, None], centres, 0.0)
    return C.Voxels(centres, counts, num, num > capacity)


def _clouds():
    """``name → (xyz f32[M 3], w f32[M])``: room-like, dead rows, duplicates, a far outlier."""
    rng = np.random.default_rng(40)
    n = 3000
    xyz = rng.uniform(0, 1, (n, 3)) * [5.0, 4.0, 2.5]
    ax = rng.integers(0, 3, n)
    xyz[np.arange(n), ax] = np.array([5.0, 4.0, 2.5])[ax] * rng.integers(0, 2, n)
    xyz = (xyz + rng.normal(0, 0.03, xyz.shape)).astype(np.float32)
    ones = np.ones(n, np.float32)
    dead = (rng.uniform(size=n) > 0.3).astype(np.float32)
    dups = np.repeat(rng.uniform(-2, 2, (n // 10, 3)), 10, axis=0).astype(np.float32)
    far = xyz.copy()
    far[:7] += np.float32(400.0)  # > 1024 voxels: the three-key branch
    weighted = rng.integers(1, 5, n).astype(np.float32)
    return {"room": (xyz, ones), "dead_rows": (xyz, dead), "duplicates": (dups, ones),
            "far_outlier": (far, ones), "weights": (xyz, weighted)}


@pytest.mark.parametrize("name", ["room", "dead_rows", "duplicates", "far_outlier", "weights"])
@pytest.mark.parametrize("rep", ["centroid", "centre"])
def test_voxelise_bit_identical_to_previous(name, rep):
    xyz, w = (jnp.asarray(v) for v in _clouds()[name])
    for cap in (4096, 600):  # 600 overflows on every cloud but the duplicates
        kw = dict(capacity=cap, rep=rep)
        new = jax.jit(lambda x, w: C.voxelise(x, w, 0.2, **kw))(xyz, w)
        old = jax.jit(lambda x, w: ref_voxelise(x, w, 0.2, **kw))(xyz, w)
        for field, a, b in zip(C.Voxels._fields, new, old):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"{name} {cap} {field}")
        assert int(C._count_voxels(xyz, w, 0.2)) == int(old.num)


def test_split_order_is_a_median_split():
    rng = np.random.default_rng(41)
    x = jnp.asarray(rng.normal(0, [3.0, 1.0, 0.5], (4, 500, 3)).astype(np.float32))
    ws = jnp.asarray((rng.uniform(size=(4, 500)) > 0.2).astype(np.float32))
    order = np.asarray(C._split_order(x, ws))
    x, ws = np.asarray(x), np.asarray(ws)
    for s in range(4):
        assert sorted(order[s]) == list(range(500))  # a permutation
        w = ws[s][order[s]]
        nlive = int(w.sum())
        assert np.all(w[:nlive] > 0) and np.all(w[nlive:] == 0)  # dead rows last
        live = x[s][ws[s] > 0]
        axis = int(np.argmax(live.max(0) - live.min(0)))
        v = x[s][order[s][:nlive], axis]
        # Sorted along the longest axis, up to the key's quantum.
        quantum = (live[:, axis].max() - live[:, axis].min()) / 2 ** 23 * 2
        assert np.all(np.diff(v) >= -quantum)


def test_gap_order_bounds_the_unvisited_gaps():
    rng = np.random.default_rng(42)
    g2 = rng.uniform(0, 4, 300).astype(np.float32)
    g2[:40] = 0.0  # overlapping boxes
    g2[40:60] = g2[60:80] * np.float32(1 + 1e-6)  # nearly equal gaps
    g2[80] = np.inf  # an empty block
    order = np.asarray(C._gap_order(jnp.asarray(g2)))
    assert sorted(order) == list(range(300))
    s = g2[order]
    # Out of order only within the packed key's relative quantum.
    assert np.all(s[1:] >= s[:-1] * (1 - 2.0 ** -13))
    assert s[-1] == np.inf and np.all(s[:40] == 0)


@functools.partial(jax.jit, static_argnames=("leaf", "search"))
def _nn_sides(a, b, *, leaf, search):
    # Each row's index + 1 rides in its weight, so the blocked order can be undone.
    wa = C.point_weights(a) * (jnp.arange(a.shape[0], dtype=jnp.float32) + 1.0)
    A = C._make_side(a[:, :3], wa, block=leaf, search=search)
    B = C._make_side(b[:, :3], C.point_weights(b), block=leaf, search=search)
    r = C._nn_sq_dense(A, B, form="diff")[0] if search == "dense" else C._nn_sq_pruned(A, B, form="diff")
    return r, A.w


def _per_point(a, b, *, leaf, search):
    """Squared NN distances of a's valid rows to b's valid rows, in a's row order."""
    r, w = _nn_sides(jnp.asarray(a), jnp.asarray(b), leaf=leaf, search=search)
    r, w = np.asarray(r).ravel(), np.asarray(w).ravel()
    out = np.full(len(a), np.nan)
    out[np.round(w[w > 0]).astype(int) - 1] = r[w > 0]
    return out


def _hard_pairs():
    rng = np.random.default_rng(43)

    def pts(xyz, label=0):
        return np.c_[xyz, np.full(len(xyz), label)].astype(np.float32)

    uni = pts(rng.uniform(-3, 3, (1500, 3))), pts(rng.uniform(-3, 3, (1100, 3)))
    base = rng.uniform(-1, 1, (60, 3))
    dup = pts(np.repeat(base, 20, axis=0)), pts(np.repeat(base[:30] + 0.01, 25, axis=0))
    centres = rng.uniform(-50, 50, (6, 3))
    clus = (pts(np.concatenate([c + rng.normal(0, 0.2, (200, 3)) for c in centres])),
            pts(np.concatenate([c + rng.normal(0, 0.2, (150, 3)) + 1.0 for c in centres[:4]])))
    padded = (np.concatenate([uni[0][:1000], pts(rng.uniform(-9, 9, (300, 3)), -1)]), uni[1])
    return {"uniform": uni, "duplicates": dup, "far_clusters": clus, "padded": padded}


@pytest.mark.parametrize("name", ["uniform", "duplicates", "far_clusters", "padded"])
def test_pruned_cpu_leaf_equals_dense_and_ckdtree(name):
    a, b = _hard_pairs()[name]
    va, vb = a[a[:, 3] >= 0], b[b[:, 3] >= 0]
    for q, d, vq, vd in ((a, b, va, vb), (b, a, vb, va)):
        ref = cKDTree(vd[:, :3].astype(np.float64)).query(vq[:, :3].astype(np.float64))[0]
        dense = _per_point(q, d, leaf=256, search="dense")[q[:, 3] >= 0]
        # None is default_leaf() (CPU_LEAF on CPU, DEFAULT_LEAF on accelerators); the other size explicitly,
        # so both leaf sizes and the default path are covered (tests/test_chamfer.py covers leaves 8-128).
        other = C.DEFAULT_LEAF if C.default_leaf() == C.CPU_LEAF else C.CPU_LEAF
        for leaf in (None, other):
            got = _per_point(q, d, leaf=leaf, search="pruned")[q[:, 3] >= 0]
            np.testing.assert_allclose(np.sqrt(got), ref, rtol=1e-5, atol=1e-6, err_msg=f"{name} {leaf}")
            np.testing.assert_allclose(got, dense, rtol=1e-5, atol=1e-9, err_msg=f"{name} {leaf}")


def test_default_leaf_by_backend():
    assert C.default_leaf() == (C.CPU_LEAF if jax.default_backend() == "cpu" else C.DEFAULT_LEAF)
