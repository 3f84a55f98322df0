"""kernels.chamfer against scipy's cKDTree, plus bounds, invariances, NaN rules, retracing.

Tolerances. The reference is a float64 cKDTree on the *same* float32
coordinates, so only our arithmetic differs. The exact kernel forms squared
distances in the matmul form relative to a block-local origin; the float32
rounding of ``|a|² + |b|² − 2a·b`` is ≤ γ·(|a'|² + |b'|²), γ ≈ 8·eps32, which
moves a distance d by ≈ γ·ρ²/(2d) (ρ the block extent): for the NN distances
of generic clouds (d ≳ 1 cm, ρ ≲ 1–3 m) that is ≲ 1e-4 m per point with
random sign, and the means over ≥ 1000 points land at ≈ 1e-7 m (measured).
``EXACT_ATOL = 1e-5`` m plus ``EXACT_RTOL = 1e-5`` keeps a ~100× margin and
still catches any real bug (a wrong neighbour is off by centimetres). The one
degenerate case — exactly coincident points, where √(rounding) appears — has
its own worst-case tolerance in ``test_exact_far_from_origin_and_duplicates``.
"""

from __future__ import annotations

import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from mdjax_kernels import chamfer as C

EXACT_ATOL = 1e-5  # metres; see the module docstring
EXACT_RTOL = 1e-5
DATA = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data"
HYP = settings(max_examples=8, deadline=None, derandomize=True)
# Most tests pad to these shapes and use this grid capacity so that they share
# compiled kernels (the suite's cost is compilation, not arithmetic).
M0, P0, CAP = 256, 192, 256


def ref_cd(a, b):
    """Symmetric non-squared Chamfer by cKDTree in float64; NaN if a side is empty."""
    a = np.asarray(a, np.float64)[:, :3]
    b = np.asarray(b, np.float64)[:, :3]
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()


def cloud(rng, n, scale=3.0, label=0):
    xyz = rng.uniform(-scale, scale, (n, 3))
    return np.c_[xyz, np.full(n, label)].astype(np.float32)


def pad(points, m, rng=None):
    """Pads ``points`` to ``m`` rows with label −1 (random finite xyz if rng)."""
    k = m - len(points)
    xyz = np.zeros((k, 3)) if rng is None else rng.uniform(-50, 50, (k, 3))
    rows = np.c_[xyz, -np.ones(k)].astype(np.float32)
    return np.concatenate([points, rows])


def room(rng, n, jitter=0.01):
    """Points on the faces of a 4 × 3 × 2.5 m box with Gaussian jitter."""
    size = np.array([4.0, 3.0, 2.5])
    xyz = rng.uniform(0, 1, (n, 3)) * size
    ax = rng.integers(0, 3, n)
    xyz[np.arange(n), ax] = size[ax] * rng.integers(0, 2, n)
    xyz += rng.normal(0, jitter, xyz.shape)
    return np.c_[xyz, np.zeros(n)].astype(np.float32)


def assert_exact(ours, ref):
    assert abs(float(ours) - ref) <= EXACT_ATOL + EXACT_RTOL * abs(ref), (float(ours), ref)


# ---------------------------------------------------------------------------
# exact mode vs cKDTree
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("m,p,rows_a,rows_b,block", [(1, 1, M0, P0, 1024), (37, 150, M0, P0, 1024),
                                                      (250, 190, M0, P0, 64), (3000, 2000, 3000, 2000, 256)])
def test_exact_matches_ckdtree(m, p, rows_a, rows_b, block):
    rng = np.random.default_rng(m + p + block)
    a, b = cloud(rng, m), cloud(rng, p, scale=2.0)
    assert_exact(C.chamfer(pad(a, rows_a), pad(b, rows_b), block=block), ref_cd(a, b))


def test_exact_diff_form_matches_ckdtree():
    rng = np.random.default_rng(3)
    a, b = cloud(rng, 200), cloud(rng, 150)
    assert_exact(C.chamfer(pad(a, M0), pad(b, P0), form="diff"), ref_cd(a, b))


def test_exact_far_from_origin_and_duplicates():
    # Half of B duplicates A's points exactly (NN distance 0) and the scene
    # sits 1 km from the origin: the worst case of the matmul form. Its
    # rounding of d² is ≤ γ·(|a'|² + |b'|²) with γ ≈ 8·eps32 and a', b'
    # relative to the block origin (≤ the cloud's half diagonal ρ), so a zero
    # distance can come out as ≤ √(2γ)·ρ; the directional means inherit at
    # most that. form="diff" has no cancellation and meets EXACT_ATOL.
    rng = np.random.default_rng(4)
    a = cloud(rng, M0)
    b = np.concatenate([a[:96], cloud(rng, P0 - 96)])
    a[:, :3] += 1000.0
    b[:, :3] += 1000.0
    ref = ref_cd(a.astype(np.float64), b.astype(np.float64))
    rho = math.sqrt(3.0) * 3.0
    worst = 2 * math.sqrt(2 * 8 * np.finfo(np.float32).eps) * rho
    assert abs(float(C.chamfer(a, b)) - ref) <= worst
    assert_exact(C.chamfer(a, b, form="diff"), ref)


def _real_capture():
    npz = DATA / "sunrgbd" / "lidar" / "000001.npz"
    if npz.exists():
        return np.load(npz)["pc"][:, :3].astype(np.float32)
    raw = DATA / "sunrgbd_demo" / "000017.bin"
    if raw.exists():
        return np.fromfile(raw, np.float32).reshape(-1, 6)[:, :3]
    pytest.skip(f"no real capture at {npz} or {raw}")


def test_exact_on_real_capture():
    xyz = _real_capture()
    rng = np.random.default_rng(5)
    idx = rng.permutation(len(xyz))
    a = np.c_[xyz[idx[:6000]], np.zeros(6000)].astype(np.float32)
    b = xyz[idx[6000:12000]] + rng.normal(0, 0.02, (6000, 3))
    b = np.c_[b, np.ones(6000)].astype(np.float32)
    assert_exact(C.chamfer(a, b), ref_cd(a, b))


# ---------------------------------------------------------------------------
# grid mode: bound holds, bound is not vacuous, error is small in practice
# ---------------------------------------------------------------------------


@HYP
@given(seed=st.integers(0, 2**31 - 1), voxel=st.floats(0.05, 1.0), shift=st.floats(-5.0, 5.0))
def test_grid_within_bounds(seed, voxel, shift):
    rng = np.random.default_rng(seed)
    a = cloud(rng, M0, scale=1.5)
    b = cloud(rng, P0, scale=1.0)
    a[:, :3] += shift
    exact = ref_cd(a, b)
    grid = float(C.chamfer(a, b, mode="grid", voxel=voxel, capacity=CAP))
    data_bound = float(C.grid_error_bound(a, b, None, voxel))
    assert abs(grid - exact) <= data_bound + 1e-5
    assert data_bound <= C.grid_bound(voxel) + 1e-5


def ref_grid_cd(a, b, h):
    """The grid estimator in numpy: voxel centroids weighted by counts, cKDTree NN."""

    def vox(x):
        x32 = np.asarray(x, np.float32)[:, :3]
        key = np.floor(x32 / np.float32(h)).astype(np.int64)  # float32, as the kernel
        x = x32.astype(np.float64)
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        cen = np.zeros((len(cnt), 3))
        np.add.at(cen, inv.ravel(), x)
        return cen / cnt[:, None], cnt

    (ca, wa), (cb, wb) = vox(a), vox(b)
    da = cKDTree(cb).query(ca)[0]
    db = cKDTree(ca).query(cb)[0]
    return (wa * da).sum() / wa.sum() + (wb * db).sum() / wb.sum()


@pytest.mark.parametrize("outlier", [0.0, 300.0])
def test_grid_matches_numpy_grid_estimator(outlier):
    # outlier = 300 m puts the cloud's extent over 1024 voxels: the
    # three-key sort branch instead of the packed single-key one.
    rng = np.random.default_rng(13)
    a, b = room(rng, M0, jitter=0.03), room(rng, P0)
    a[:3, :3] += outlier
    ref = ref_grid_cd(a, b, 0.2)
    assert_exact(C.chamfer(a, b, mode="grid", voxel=0.2, capacity=CAP, form="diff"), ref)
    # The matmul form with outliers in the block: the block mean sits ≈ 3.5 m
    # off the room, so γ·ρ² ≈ 1e-5 m² per distance; the mean moves ≤ ~1e-3 m.
    assert abs(float(C.chamfer(a, b, mode="grid", voxel=0.2, capacity=CAP)) - ref) <= 1e-3


def test_grid_bound_is_not_vacuous():
    # One A point at a voxel corner; B has one point there too and K points at
    # the opposite corner, so B's centroid sits near the far corner: the A→B
    # term moves by ≈ √3·h = grid_bound / 3, and the data bound is ≈ tight.
    h, eps, k = 0.5, 1e-3, 150
    a = np.array([[eps, eps, eps, 0]], np.float32)
    b = np.array([[eps, eps, eps, 0]] + [[h - eps] * 3 + [0]] * k, np.float32)
    a, b, ref = pad(a, M0), pad(b, P0), ref_cd(a, b)
    err = abs(float(C.chamfer(a, b, mode="grid", voxel=h, capacity=CAP)) - ref)
    assert err >= 0.3 * C.grid_bound(h)
    assert err >= 0.95 * float(C.grid_error_bound(a, b, None, h))


def test_centre_bound_is_attained():
    # rep="centre": a and b at far corners of two voxels on a body diagonal;
    # each NN distance shrinks by ≈ √3·h, so the error → 2·√3·h = the bound.
    h, eps = 0.5, 1e-4
    a = np.array([[eps, eps, eps, 0]], np.float32)
    b = np.array([[2 * h - eps] * 3 + [0]], np.float32)
    a, b, ref = pad(a, M0), pad(b, P0), ref_cd(a, b)
    err = abs(float(C.chamfer(a, b, mode="grid", voxel=h, capacity=CAP, rep="centre")) - ref)
    assert 0.99 * C.grid_bound(h, rep="centre") <= err <= C.grid_bound(h, rep="centre") + 1e-5


def test_grid_error_small_on_room_clouds():
    rng = np.random.default_rng(6)
    a, b = room(rng, 3000, jitter=0.03), room(rng, 2000)
    exact = ref_cd(a, b)
    for h in (0.1, 0.2):
        grid = float(C.chamfer(a, b, mode="grid", voxel=h, capacity=3000))
        assert abs(grid - exact) <= 0.1 * h  # observed ≈ 0.02·h; bound 5.2·h


def test_grid_voxel_is_traced_and_capacity_retry():
    rng = np.random.default_rng(7)
    pts = room(rng, M0, jitter=0.03)[None]
    gt = room(rng, P0)
    cd_auto = C.chamfer_batch(pts, gt, mode="grid", voxel=0.2)
    # Too small a capacity: the kernel flags it, the host wrapper retries.
    _, overflow = C.chamfer_task(jnp.asarray(pts), jnp.asarray(gt), None, 0.2, mode="grid", capacity=8)
    assert bool(overflow)
    cd_retry = C.chamfer_batch(pts, gt, mode="grid", voxel=0.2, capacity=8)
    np.testing.assert_allclose(cd_retry, cd_auto, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------
# invariances
# ---------------------------------------------------------------------------


@HYP
@given(seed=st.integers(0, 2**31 - 1), mode=st.sampled_from(["exact", "grid"]))
def test_padding_invariance(seed, mode):
    rng = np.random.default_rng(seed)
    a, b = cloud(rng, 80), cloud(rng, 60)
    base = float(C.chamfer(a, b, mode=mode, voxel=0.3, capacity=CAP))
    # Pad rows with arbitrary finite xyz, interleaved at random positions.
    ap = pad(a, M0, rng)[rng.permutation(M0)]
    bp = pad(b, P0, rng)[rng.permutation(P0)]
    padded = float(C.chamfer(ap, bp, mode=mode, voxel=0.3, capacity=CAP))
    assert abs(padded - base) <= 1e-6 + 1e-6 * abs(base)


@HYP
@given(seed=st.integers(0, 2**31 - 1), mode=st.sampled_from(["exact", "grid"]))
def test_permutation_invariance(seed, mode):
    rng = np.random.default_rng(seed)
    a, b = pad(cloud(rng, 200), M0), pad(cloud(rng, 150), P0)
    base = float(C.chamfer(a, b, mode=mode, voxel=0.3, capacity=CAP))
    perm = float(C.chamfer(a[rng.permutation(M0)], b[rng.permutation(P0)], mode=mode, voxel=0.3,
                           capacity=CAP))
    assert abs(perm - base) <= 1e-6 + 1e-6 * abs(base)


# ---------------------------------------------------------------------------
# region restriction and undefined cases
# ---------------------------------------------------------------------------


def test_region_matches_numpy_filter():
    rng = np.random.default_rng(8)
    a, b = cloud(rng, M0), cloud(rng, P0)
    region = np.array([-1.0, -2.0, -0.5, 2.0, 1.0, 3.0], np.float32)

    def keep(x):
        return np.all((x[:, :3] >= region[:3]) & (x[:, :3] <= region[3:]), axis=1)

    assert_exact(C.chamfer(a, b, region=region), ref_cd(a[keep(a)], b[keep(b)]))
    inf_box = np.array([-np.inf] * 3 + [np.inf] * 3, np.float32)
    assert_exact(C.chamfer(a, b, region=inf_box), ref_cd(a, b))
    grid = float(C.chamfer(a, b, region=region, mode="grid", voxel=0.2, capacity=CAP))
    bound = float(C.grid_error_bound(a, b, region, 0.2))
    assert abs(grid - ref_cd(a[keep(a)], b[keep(b)])) <= bound + 1e-5


@pytest.mark.parametrize("mode", ["exact", "grid"])
def test_undefined_is_nan_never_zero(mode):
    rng = np.random.default_rng(9)
    a, b = cloud(rng, M0), cloud(rng, P0)
    empty = pad(a[:0], M0)
    kw = dict(mode=mode, voxel=0.3, capacity=CAP)
    assert math.isnan(float(C.chamfer(empty, b, **kw)))
    assert math.isnan(float(C.chamfer(a, pad(b[:0], P0), **kw)))
    far = np.array([100, 100, 100, 101, 101, 101], np.float32)
    assert math.isnan(float(C.chamfer(a, b, region=far, **kw)))
    # A batch: only the empty sample is undefined.
    cd = np.asarray(C.chamfer_batch(np.stack([a, empty, a]), b, **kw))
    assert math.isnan(cd[1]) and np.all(np.isfinite(cd[[0, 2]]))


def test_summary_skips_undefined_samples():
    cd = jnp.array([[1.0, jnp.nan, 3.0], [jnp.nan, jnp.nan, jnp.nan], [0.5, 0.25, 2.0]])
    s = C.chamfer_summary(cd)
    mean, lo = np.asarray(s.mean), np.asarray(s.min)
    np.testing.assert_allclose(mean[[0, 2]], [2.0, 2.75 / 3], rtol=1e-6)
    np.testing.assert_allclose(lo[[0, 2]], [1.0, 0.25])
    assert math.isnan(float(s.mean[1])) and math.isnan(float(s.min[1]))
    np.testing.assert_array_equal(s.num_defined, [2, 0, 3])


# ---------------------------------------------------------------------------
# batching, jit, retracing
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["exact", "grid"])
def test_tasks_batch_equals_loop(mode):
    rng = np.random.default_rng(10)
    pts = np.stack([np.stack([pad(cloud(rng, int(rng.integers(1, M0))), M0) for _ in range(3)])
                    for _ in range(2)])
    gt = np.stack([pad(cloud(rng, int(n)), P0) for n in (P0, 90)])
    regions = np.array([[-np.inf] * 3 + [np.inf] * 3, [-2, -2, -2, 2, 2, 2]], np.float32)
    got = np.asarray(C.chamfer_batch(pts, gt, region=regions, mode=mode, voxel=0.3, capacity=CAP))
    assert got.shape == (2, 3)
    for t in range(2):
        for i in range(3):
            one = float(C.chamfer(pts[t, i], gt[t], region=regions[t], mode=mode, voxel=0.3,
                                  capacity=CAP))
            assert abs(got[t, i] - one) <= 1e-6 + 1e-6 * abs(one)
            if mode == "exact":
                keep = lambda x: (x[:, 3] != -1) & np.all(
                    (x[:, :3] >= regions[t, :3]) & (x[:, :3] <= regions[t, 3:]), axis=1)
                assert_exact(got[t, i], ref_cd(pts[t, i][keep(pts[t, i])], gt[t][keep(gt[t])]))


def test_jit_equals_eager():
    # Grid mode runs the whole pipeline (voxelise + the pairwise core that the
    # exact mode uses); eager op-by-op dispatch is slow, so one mode only.
    mode = "grid"
    rng = np.random.default_rng(11)
    pts = jnp.asarray(pad(cloud(rng, 5), 8)[None])
    gt = jnp.asarray(cloud(rng, 8))
    kw = dict(mode=mode, capacity=8, block=8)
    jitted, _ = C.chamfer_task(pts, gt, None, 0.3, **kw)
    with jax.disable_jit():
        eager, _ = C.chamfer_task(pts, gt, None, 0.3, **kw)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-6, atol=1e-6)


def test_no_recompilation_on_second_call():
    rng = np.random.default_rng(12)
    mk = lambda: (jnp.asarray(cloud(rng, M0)[None]), jnp.asarray(cloud(rng, P0)))
    pts, gt = mk()
    region = jnp.array([-1.0, -1, -1, 1, 1, 1])
    C.chamfer_task(pts, gt, region, 0.3, mode="grid", capacity=CAP)
    before = C.chamfer_task._cache_size()
    pts, gt = mk()
    # New values, a new voxel size and a new region: all traced, no retrace.
    C.chamfer_task(pts, gt, region + 0.5, 0.25, mode="grid", capacity=CAP)
    assert C.chamfer_task._cache_size() == before


# ---------------------------------------------------------------------------
# the pruned k-d leaf search: exact nearest neighbours
# ---------------------------------------------------------------------------


def _nn_sq_both(a, b, *, leaf, search, form="diff"):
    """Per-point squared NN distances both ways, back in input row order."""
    wa = C.point_weights(jnp.asarray(a))
    wb = C.point_weights(jnp.asarray(b))
    # Tag each row with its index in the weight so that the sorted order can be undone.
    ia = jnp.arange(len(a), dtype=jnp.float32) + 1.0
    ib = jnp.arange(len(b), dtype=jnp.float32) + 1.0
    make = lambda x, w: C._make_side(jnp.asarray(x[:, :3]), w, block=leaf, search=search)
    A, B = make(a, wa * ia), make(b, wb * ib)
    if search == "dense":
        ra, rb = C._nn_sq_dense(A, B, form=form)
    else:
        ra, rb = C._nn_sq_pruned(A, B, form=form), C._nn_sq_pruned(B, A, form=form)
    out = []
    for r, side, n in ((ra, A, len(a)), (rb, B, len(b))):
        r, w = np.asarray(r).ravel(), np.asarray(side.w).ravel()
        full = np.full(n, np.nan)
        full[np.round(w[w > 0]).astype(int) - 1] = r[w > 0]
        out.append(full)
    return out


@pytest.mark.parametrize("leaf", [8, 32, 128])
def test_pruned_nn_equals_ckdtree_per_point(leaf):
    # Clustered clouds with far outliers (the leaves of the outliers' side have
    # large boxes, the queries far from everything visit most leaves).
    rng = np.random.default_rng(20 + leaf)
    a = np.concatenate([cloud(rng, 700, scale=1.0), cloud(rng, 20, scale=40.0)])
    b = np.concatenate([cloud(rng, 500, scale=1.5) + np.float32([0.5, 0, 0, 0]), cloud(rng, 5, scale=20.0)])
    ra, rb = _nn_sq_both(a, b, leaf=leaf, search="pruned")
    da = cKDTree(b[:, :3].astype(np.float64)).query(a[:, :3].astype(np.float64))[0]
    db = cKDTree(a[:, :3].astype(np.float64)).query(b[:, :3].astype(np.float64))[0]
    np.testing.assert_allclose(np.sqrt(ra), da, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.sqrt(rb), db, rtol=1e-5, atol=1e-6)


def test_pruned_equals_dense_search():
    rng = np.random.default_rng(21)
    a, b = room(rng, 900), room(rng, 700, jitter=0.05)
    pa, pb = _nn_sq_both(a, b, leaf=64, search="pruned")
    qa, qb = _nn_sq_both(a, b, leaf=256, search="dense")
    np.testing.assert_allclose(pa, qa, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(pb, qb, rtol=1e-5, atol=1e-9)


def test_pruned_exact_on_real_scan_both_forms():
    # A real capture (SUN RGB-D lidar) against a jittered, partly cropped
    # second draw of itself, at the sizes eval gen sees.
    xyz = _real_capture()
    rng = np.random.default_rng(22)
    idx = rng.permutation(len(xyz))
    a = np.c_[xyz[idx[:10000]], np.zeros(10000)].astype(np.float32)
    b = xyz[idx[10000:18000]] + rng.normal(0, 0.03, (8000, 3))
    b = b[b[:, 0] < np.quantile(b[:, 0], 0.8)]
    b = np.c_[b, np.ones(len(b))].astype(np.float32)
    ref = ref_cd(a, b)
    for form in ("diff", "dot"):
        assert_exact(C.chamfer(a, b, form=form), ref)
    assert_exact(C.chamfer(a, b, form="diff", block=32), ref)


def test_search_option_validated():
    with pytest.raises(ValueError, match="search"):
        C.chamfer(cloud(np.random.default_rng(0), 4), cloud(np.random.default_rng(1), 4), search="kd")
