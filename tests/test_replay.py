"""GT replay metrics: Fréchet vs a plain DP, bootstrap vs numpy, metric definitions."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mdjax_kernels import replay as R


def frechet_reference(p, q):
    """Plain Python discrete Fréchet DP (Eiter & Mannila), full matrix."""
    n, m = len(p), len(q)
    c = [[0.0] * m for _ in range(n)]
    for i in range(n):
        for j in range(m):
            d = math.dist(p[i], q[j])
            if i == 0 and j == 0:
                c[i][j] = d
            elif i == 0:
                c[i][j] = max(c[i][j - 1], d)
            elif j == 0:
                c[i][j] = max(c[i - 1][j], d)
            else:
                c[i][j] = max(min(c[i - 1][j], c[i - 1][j - 1], c[i][j - 1]), d)
    return c[n - 1][m - 1]


def pad(a, length):
    out = np.zeros((length, a.shape[1]), np.float32)
    out[: len(a)] = a
    out[len(a):] = 1e3  # far away garbage: must not matter
    return out


def test_frechet_matches_reference():
    rng = np.random.default_rng(0)
    for _ in range(60):
        n, m = (int(x) for x in rng.integers(1, 25, 2))
        p = rng.normal(size=(n, 2)).cumsum(0).astype(np.float32)
        q = rng.normal(size=(m, 2)).cumsum(0).astype(np.float32)
        ref = frechet_reference(p.tolist(), q.tolist())
        got = float(R.frechet(jnp.asarray(pad(p, 32)), n, jnp.asarray(pad(q, 32)), m))
        assert got == pytest.approx(ref, rel=1e-5, abs=1e-5)


def test_frechet_properties():
    p = np.array([[0, 0], [1, 0], [2, 0]], np.float32)
    assert float(R.frechet(p, 3, p, 3)) == 0.0
    q = p + np.array([0, 0.5], np.float32)
    assert float(R.frechet(p, 3, q, 3)) == pytest.approx(0.5)
    # symmetric
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(7, 2)).astype(np.float32), rng.normal(size=(5, 2)).astype(np.float32)
    assert float(R.frechet(a, 7, b, 5)) == pytest.approx(float(R.frechet(b, 5, a, 7)), rel=1e-6)
    # one point each
    assert float(R.frechet(a[:1], 1, b[:1], 1)) == pytest.approx(float(np.linalg.norm(a[0] - b[0])), rel=1e-6)


def metrics(poses, collide, boxes, oracle=np.float32(5.0), threshold=1.0, length=None):
    poses = np.asarray(poses, np.float32)
    collide = np.asarray(collide, bool)
    n = len(poses)
    L = length or n
    pp = np.zeros((L, 3), np.float32)
    pp[:n] = poses
    pp[n:] = 77.0
    cc = np.ones(L, bool)
    cc[:n] = collide
    boxes = np.asarray(boxes, np.float32).reshape(-1, 6)
    return R.replay_metrics(pp, n, cc, boxes, np.ones(len(boxes), bool), np.float32(oracle), threshold=threshold)


BOX = [[4.0, -0.5, 0.0, 5.0, 0.5, 1.0]]


def test_replay_metrics_hand_computed():
    poses = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [3.5, 0, 0]]
    # collision at pose 2: segments 0-1 free, 1-2 and 2-3 not, 3-4 free
    m = metrics(poses, [0, 0, 1, 0, 0], BOX, length=16)
    assert float(m.length) == pytest.approx(3.5)
    assert float(m.p_coll) == 1.0
    assert float(m.chi_gt) == pytest.approx((1 + 0.5) / 3.5)
    assert float(m.c_f) == pytest.approx(1 / 3.5)
    assert float(m.d_tgt) == pytest.approx(0.5)
    assert float(m.p_tgt) == 1.0 and float(m.safe_reach) == 0.0
    assert int(m.category) == 2  # RC
    assert float(m.spl) == pytest.approx(1 * 5.0 / max(3.5, 5.0))
    # no collision, miss
    m = metrics(poses[:2], [0, 0], BOX, oracle=0.5)
    assert float(m.chi_gt) == 1.0 and float(m.c_f) == 1.0 and float(m.p_coll) == 0.0
    assert float(m.d_tgt) == pytest.approx(3.0) and float(m.p_tgt) == 0.0
    assert int(m.category) == 1 and float(m.spl) == 0.0
    # start collides
    m = metrics(poses, [1, 0, 0, 0, 0], BOX)
    assert float(m.c_f) == 0.0 and float(m.chi_gt) == pytest.approx(2.5 / 3.5)
    # threshold is traced and respected; inside the footprint d = 0
    m = metrics([[0, 0, 0], [4.5, 0.2, 1.0]], [0, 0], BOX, threshold=0.25)
    assert float(m.d_tgt) == 0.0 and int(m.category) == 3
    # undefined oracle -> SPL NaN; zero-length everything -> SPL = success
    assert math.isnan(float(metrics(poses, [0] * 5, BOX, oracle=np.nan).spl))
    m = metrics([[4.5, 0, 0]], [0], BOX, oracle=0.0)
    assert float(m.spl) == 1.0 and float(m.chi_gt) == 1.0 and float(m.length) == 0.0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 20), p=st.floats(0.0, 1.0))
def test_replay_property_ordering_and_padding(seed, n, p):
    rng = np.random.default_rng(seed)
    poses = np.concatenate([rng.uniform(0, 5, (n, 2)), rng.uniform(-3, 3, (n, 1))], 1)
    coll = rng.random(n) < p
    a = metrics(poses, coll, BOX, length=n)
    b = metrics(poses, coll, BOX, length=32)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6)
    assert 0.0 <= float(a.c_f) <= float(a.chi_gt) + 1e-6 <= 1.0 + 1e-6
    assert float(a.p_coll) == float(coll.any())
    # reference: length-weighted free fraction with numpy
    seg = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    if seg.sum() > 0:
        free = ~coll[:-1] & ~coll[1:]
        assert float(a.chi_gt) == pytest.approx(seg[free].sum() / seg.sum(), rel=1e-5, abs=1e-6)


def test_paired_bootstrap_matches_numpy():
    rng = np.random.default_rng(0)
    t = 60
    a = rng.normal(0.3, 1.0, t).astype(np.float32)
    b = rng.normal(0.0, 1.0, t).astype(np.float32)
    mask = rng.random(t) < 0.9
    a[~mask] = np.nan
    key = jax.random.key(0)
    point, lo, hi = (float(x) for x in R.paired_bootstrap(key, a, b, mask, num_resamples=4000))
    d = (a - b)[mask]
    assert point == pytest.approx(d.mean(), rel=1e-5)
    # the same resamples in numpy give the same interval
    idx = np.asarray(R.bootstrap_indices(key, num_tasks=t, num_resamples=4000))
    dm = np.where(mask, a - b, 0.0)
    means = dm[idx].sum(1) / mask[idx].sum(1)
    assert lo == pytest.approx(np.quantile(means, 0.025), rel=1e-4)
    assert hi == pytest.approx(np.quantile(means, 0.975), rel=1e-4)
    # and an independent numpy bootstrap agrees to Monte-Carlo accuracy
    ref = np.random.default_rng(1).choice(d, size=(20000, d.size), replace=True).mean(1)
    se = d.std() / np.sqrt(d.size)
    assert lo == pytest.approx(np.quantile(ref, 0.025), abs=0.15 * se + 0.02)
    assert hi == pytest.approx(np.quantile(ref, 0.975), abs=0.15 * se + 0.02)


def test_paired_bootstrap_all_undefined_is_nan():
    a = np.full(4, np.nan, np.float32)
    out = R.paired_bootstrap(jax.random.key(1), a, a, np.zeros(4, bool), num_resamples=100)
    assert all(math.isnan(float(x)) for x in out)


def test_transitions_and_paired_counts():
    base = np.array([0, 0, 1, 3, 2], np.int32)
    ours = np.array([1, 3, 1, 0, 2], np.int32)
    tab = np.asarray(R.transition_table(base, ours))
    ref = np.zeros((4, 4), int)
    for x, y in zip(base, ours):
        ref[x, y] += 1
    np.testing.assert_array_equal(tab, ref)
    assert tab.sum() == 5

    def fake(cat, d, chi):
        cat = np.asarray(cat)
        reach = (cat >= 2).astype(np.float32)
        coll = (cat % 2 == 0).astype(np.float32)
        z = np.zeros(len(cat), np.float32)
        return R.ReplayMetrics(reach, coll, reach * (1 - coll), np.asarray(d, np.float32),
                               np.asarray(chi, np.float32), np.asarray(chi, np.float32), z, z, cat)

    pc = R.paired_counts(fake(ours, [1, 2, 3, 4, 5], [1, 1, 0, 0, 0.5]),
                         fake(base, [2, 2, 2, 2, 2], [0, 1, 0, 1, 0.5]))
    assert int(pc.lower_d_tgt) == 1 and int(pc.higher_chi) == 1
    assert int(pc.avoid_coll) == 2 and int(pc.new_coll) == 1  # MC->MS, MC->RS avoid; RS->MC new
    assert int(pc.gain_tgt) == 1 and int(pc.lose_tgt) == 1
    assert int(pc.gain_safe) == 1 and int(pc.lose_safe) == 1 and int(pc.num_tasks) == 5
