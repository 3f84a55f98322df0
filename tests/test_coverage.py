"""First-hit coverage C_K and joint hits against numpy loops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mdjax_kernels import coverage
from mdjax import estimators
from mdjax.tasks import SearchVolume

KS = (1, 2, 4, 8, 16, 20)
_cov = jax.jit(coverage.first_hit_coverage)


def ref_coverage(hits, ks):
    """Plain loops: first index per task, C_K per K, numpy percentiles."""
    firsts = []
    for row in hits:
        idx = [i + 1 for i, h in enumerate(row) if h]
        firsts.append(idx[0] if idx else None)
    cov = [np.mean([f is not None and f <= k for f in firsts]) for k in ks]
    have = [f for f in firsts if f is not None]
    med = float(np.median(have)) if have else np.nan
    p90 = float(np.percentile(have, 90, method="linear")) if have else np.nan
    mean_hits = float(np.mean([sum(row) for row in hits]))
    return cov, firsts, med, p90, mean_hits


def random_hits(rng, t=30, n=20):
    rate = rng.uniform(0, 0.4, size=(t, 1))
    return rng.uniform(size=(t, n)) < rate


def test_first_hit_coverage_matches_loop():
    rng = np.random.default_rng(0)
    for _ in range(5):
        hits = random_hits(rng)
        out = _cov(jnp.asarray(hits), jnp.asarray(KS))
        cov, firsts, med, p90, mean_hits = ref_coverage(hits, KS)
        np.testing.assert_allclose(np.asarray(out.coverage), cov, rtol=1e-6)
        assert [f if f > 0 else None for f in np.asarray(out.first).tolist()] == firsts
        assert float(out.median_first) == pytest.approx(med)
        assert float(out.p90_first) == pytest.approx(p90, rel=1e-6)
        assert float(out.mean_hits) == pytest.approx(mean_hits, rel=1e-6)
        assert int(out.num_with_hit) == sum(f is not None for f in firsts)


def test_paper_style_fractional_p90():
    # First hits 1, 1, 1, 2, 5 -> linear P90 = 2 + 0.6·(5 − 2) = 3.8; median 1.
    hits = np.zeros((6, 8), bool)
    for t, f in enumerate([1, 1, 1, 2, 5]):
        hits[t, f - 1] = True
    out = _cov(jnp.asarray(hits), jnp.asarray([1, 4, 8]))
    assert float(out.p90_first) == pytest.approx(3.8)
    assert float(out.median_first) == 1.0
    np.testing.assert_allclose(np.asarray(out.coverage), [3 / 6, 4 / 6, 5 / 6], rtol=1e-6)


def test_no_hits_is_undefined_not_zero():
    out = _cov(jnp.zeros((4, 5), bool), jnp.asarray([1, 5]))
    assert np.asarray(out.coverage).tolist() == [0.0, 0.0]
    assert np.isnan(float(out.median_first)) and np.isnan(float(out.p90_first))
    assert float(out.mean_hits) == 0.0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_coverage_monotone_in_k_and_in_unit_range(seed):
    rng = np.random.default_rng(seed)
    hits = random_hits(rng)
    c = np.asarray(_cov(jnp.asarray(hits), jnp.asarray(KS)).coverage)
    assert (np.diff(c) >= 0).all() and (0 <= c).all() and (c <= 1).all()
    assert c[-1] == pytest.approx(np.mean(hits.any(axis=1)))
    # Order of tasks does not matter.
    c2 = np.asarray(_cov(jnp.asarray(hits[rng.permutation(len(hits))]), jnp.asarray(KS)).coverage)
    np.testing.assert_allclose(c, c2)


def test_no_recompile_for_other_ks_values():
    hits = jnp.asarray(random_hits(np.random.default_rng(1)))
    _cov(hits, jnp.asarray([1, 2, 3]))
    size = _cov._cache_size()
    _cov(hits, jnp.asarray([4, 5, 6]))
    assert _cov._cache_size() == size


# -- joint hits -------------------------------------------------------------------
POLY = np.array([[0, 0], [3, 0], [3, 2], [0, 2]], np.float32)
Z = np.array([0.0, 1.5], np.float32)


def world(rows, m=12):
    w = np.zeros((m, 4), np.float32)
    w[:, 3] = -1
    if rows:
        w[: len(rows)] = rows
    return w


def ref_joint_hit(w, label):
    inside = lambda p: 0 <= p[0] <= 3 and 0 <= p[1] <= 2
    target = any(r[3] == label and inside(r) and 0 <= r[2] <= 1.5 for r in w)
    floor = any(r[3] == 11 and inside(r) for r in w)
    return target and floor


def test_joint_hit_cases_and_loop():
    cases = [
        ([[1, 1, 0.5, 3], [2, 1, 0.0, 11]], True),            # chair in volume + floor in polygon
        ([[1, 1, 0.5, 3]], False),                             # no floor
        ([[1, 1, 2.0, 3], [2, 1, 0.0, 11]], False),            # chair above the volume
        ([[4, 1, 0.5, 3], [2, 1, 0.0, 11]], False),            # chair outside the polygon
        ([[1, 1, 0.5, 3], [5, 1, 0.0, 11]], False),            # floor outside the polygon
        ([[1, 1, 0.5, 3], [2, 1, -0.3, 11]], True),            # floor z ignored
        ([[1, 1, 0.5, 4], [2, 1, 0.0, 11]], False),            # wrong class
    ]
    ws = np.stack([world(r) for r, _ in cases])
    got = np.asarray(coverage.joint_hits(jnp.asarray(ws), 3, jnp.asarray(POLY), jnp.asarray(Z)))
    assert got.tolist() == [e for _, e in cases]
    rng = np.random.default_rng(2)
    rand = rng.uniform(-1, 4, (40, 12, 4)).astype(np.float32)
    rand[..., 3] = rng.choice([-1, 3, 11, 0], size=(40, 12))
    rand[rand[..., 3] == -1, :3] = 0
    got = np.asarray(coverage.joint_hits(jnp.asarray(rand), 3, jnp.asarray(POLY), jnp.asarray(Z)))
    assert got.tolist() == [ref_joint_hit(w, 3) for w in rand]
    # Padding rows never change the result.
    padded = np.concatenate([rand, np.tile(world([], 5), (40, 1, 1))], axis=1)
    np.testing.assert_array_equal(
        coverage.joint_hits(jnp.asarray(padded), 3, jnp.asarray(POLY), jnp.asarray(Z)), got)


def test_facade_first_hit_coverage():
    rng = np.random.default_rng(3)
    t, n = 5, 10
    w = rng.uniform(-1, 4, (t, n, 16, 4)).astype(np.float32)
    w[..., 3] = rng.choice([-1, 3, 11, 0], size=(t, n, 16), p=[0.3, 0.05, 0.15, 0.5])
    w[w[..., 3] == -1, :3] = 0
    vol = SearchVolume.parse({"polygon": POLY.tolist(), "z": Z.tolist()})
    out = estimators.first_hit_coverage(w, "chair", vol, ks=[1, 5, 10])
    hits = [[ref_joint_hit(w[i, j], 3) for j in range(n)] for i in range(t)]
    cov, firsts, med, p90, mean_hits = ref_coverage(hits, [1, 5, 10])
    assert out["coverage"] == pytest.approx(cov)
    assert out["first"] == firsts and out["mean_hits"] == pytest.approx(mean_hits)
    assert (out["median_first"] is None) == np.isnan(med)


@pytest.mark.parametrize("kwargs, field", [
    (dict(ks=[0]), "K"),
    (dict(ks=[11]), "K"),
    (dict(ks=[]), "K"),
    (dict(label="unicorn"), "label"),
    (dict(volume=[0, 0, 0, 1, 1, 1]), "volume"),
    (dict(volume={"polygon": [[0, 0], [1, 0]], "z": [0, 1]}), "volume.polygon"),
])
def test_facade_bad_input(kwargs, field):
    args = dict(label="chair", volume={"polygon": POLY.tolist(), "z": Z.tolist()}, ks=[1])
    args.update(kwargs)
    w = np.tile(world([[1, 1, 0.5, 3]]), (2, 10, 1, 1))
    with pytest.raises(ValueError, match=rf"^{field}"):
        estimators.first_hit_coverage(w, args["label"], args["volume"], ks=args["ks"])
