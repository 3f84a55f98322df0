"""OPR grid against numpy loops, energy against scoringrules, properties by hypothesis."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scoringrules as sr
from hypothesis import given, strategies as st

from mdjax_kernels.energy import placement_energy, placement_energy_budget
from mdjax_kernels.opr import best_distance, opr_grid, opr_per_task

_grid = jax.jit(opr_grid)


def loop_opr(d, ks, taus):
    t = d.shape[0]
    m = np.zeros((len(ks), len(taus)))
    b = np.zeros((len(ks), len(taus)))
    for a, k in enumerate(ks):
        for c, tau in enumerate(taus):
            for i in range(t):
                m[a, c] += sum(1.0 for j in range(k) if d[i, j] <= tau) / (t * k)
                b[a, c] += (min(d[i, :k]) <= tau) / t
    return m, b


def random_d(rng, t, n, p_none=0.2):
    d = rng.exponential(0.8, (t, n)).astype(np.float32)
    d[rng.uniform(size=(t, n)) < p_none] = np.inf
    d[rng.uniform(size=(t, n)) < 0.1] = 0.0
    return d


def test_grid_matches_numpy_loops():
    rng = np.random.default_rng(0)
    d = random_d(rng, 17, 100)
    ks, taus = [1, 2, 4, 8, 16, 32, 64, 100], [0.25, 0.5, 1.0]
    m, b = _grid(jnp.asarray(d), jnp.asarray(ks), jnp.asarray(taus, jnp.float32))
    m_ref, b_ref = loop_opr(d, ks, taus)
    np.testing.assert_allclose(np.asarray(m), m_ref, atol=1e-6)
    np.testing.assert_allclose(np.asarray(b), b_ref, atol=1e-6)


def test_new_grid_of_same_size_does_not_recompile():
    rng = np.random.default_rng(1)
    d = jnp.asarray(random_d(rng, 5, 20))
    f = jax.jit(opr_grid)
    f(d, jnp.asarray([1, 2, 3]), jnp.asarray([0.1, 0.2], jnp.float32))
    before = f._cache_size()
    f(d, jnp.asarray([4, 5, 20]), jnp.asarray([0.3, 0.9], jnp.float32))
    assert f._cache_size() == before


@given(st.integers(0, 2**31 - 1))
def test_properties_monotone_bounded(seed):
    rng = np.random.default_rng(seed)
    d = random_d(rng, 6, 16)
    ks = np.arange(1, 17)
    taus = np.sort(rng.uniform(0, 2, 5)).astype(np.float32)
    m, b = opr_per_task(jnp.asarray(d), jnp.asarray(ks), jnp.asarray(taus))
    m, b = np.asarray(m), np.asarray(b)
    assert np.all((0 <= m) & (m <= 1)) and np.all((0 <= b) & (b <= 1))
    assert np.all(np.diff(b, axis=1) >= 0)  # bOPR monotone in K
    assert np.all(np.diff(b, axis=2) >= 0) and np.all(np.diff(m, axis=2) >= 0)  # monotone in tau
    assert np.all(m <= b + 1e-7)  # mOPR <= bOPR
    np.testing.assert_array_equal(m[:, 0], b[:, 0])  # equality at K = 1
    bd = np.asarray(best_distance(jnp.asarray(d), jnp.asarray(ks)))
    assert np.all(bd[:, 1:] <= bd[:, :-1])  # inf-safe: best distance never grows with K


def test_energy_matches_scoringrules_nrg():
    rng = np.random.default_rng(2)
    for n in (1, 2, 7, 50):
        c = rng.normal(size=(n, 3)).astype(np.float32)
        y = rng.normal(size=3).astype(np.float32)
        ours = float(placement_energy(jnp.asarray(c), jnp.ones(n, bool), jnp.asarray(y)))
        ref = float(sr.energy_score(y.astype(np.float64), c.astype(np.float64), estimator="nrg", backend="numpy"))
        np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-6)


def test_energy_uses_only_detected_and_one_sample_is_centre_error():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(10, 3)).astype(np.float32)
    det = rng.uniform(size=10) < 0.5
    det[0] = True
    y = np.zeros(3, np.float32)
    ours = float(placement_energy(jnp.asarray(np.where(det[:, None], c, 1e6)), jnp.asarray(det), jnp.asarray(y)))
    ref = float(sr.energy_score(y.astype(np.float64), c[det].astype(np.float64), estimator="nrg", backend="numpy"))
    np.testing.assert_allclose(ours, ref, rtol=1e-5)
    one = np.zeros(10, bool)
    one[3] = True
    np.testing.assert_allclose(float(placement_energy(jnp.asarray(c), jnp.asarray(one), jnp.asarray(y))),
                               np.linalg.norm(c[3]), rtol=1e-6)
    assert np.isnan(float(placement_energy(jnp.asarray(c), jnp.zeros(10, bool), jnp.asarray(y))))


def test_energy_budget_equals_prefix_loop():
    rng = np.random.default_rng(4)
    c = rng.normal(size=(12, 3)).astype(np.float32)
    det = rng.uniform(size=12) < 0.6
    det[5] = True
    y = rng.normal(size=3).astype(np.float32)
    ks = np.array([1, 3, 6, 12])
    got = np.asarray(placement_energy_budget(jnp.asarray(c), jnp.asarray(det), jnp.asarray(y), jnp.asarray(ks)))
    for j, k in enumerate(ks):
        sel = c[:k][det[:k]]
        if len(sel) == 0:
            assert np.isnan(got[j])
        else:
            ref = sr.energy_score(y.astype(np.float64), sel.astype(np.float64), estimator="nrg", backend="numpy")
            np.testing.assert_allclose(got[j], ref, rtol=1e-5, atol=1e-6)


def test_energy_gradient_finite_at_coincident_centres():
    c = jnp.zeros((4, 3))
    g = jax.grad(lambda x: placement_energy(x, jnp.ones(4, bool), jnp.zeros(3)))(c)
    assert np.all(np.isfinite(np.asarray(g)))


def test_energy_fair_matches_scoringrules_fair():
    rng = np.random.default_rng(5)
    for n in (2, 3, 9, 40):
        c = rng.normal(size=(n, 3)).astype(np.float32)
        y = rng.normal(size=3).astype(np.float32)
        ours = float(placement_energy(jnp.asarray(c), jnp.ones(n, bool), jnp.asarray(y), estimator="fair"))
        ref = float(sr.energy_score(y.astype(np.float64), c.astype(np.float64), estimator="fair", backend="numpy"))
        np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-6)
    one = np.zeros(4, bool)
    one[1] = True
    assert np.isnan(float(placement_energy(jnp.zeros((4, 3)), jnp.asarray(one), jnp.ones(3), estimator="fair")))
    with pytest.raises(ValueError, match="^estimator"):
        placement_energy(jnp.zeros((4, 3)), jnp.asarray(one), jnp.ones(3), estimator="u")


def test_energy_fair_budget_is_unbiased_across_n_and_nrg_is_not():
    """E[fair] does not depend on N; E[nrg] grows as N shrinks (why V-values are not comparable across N)."""
    rng = np.random.default_rng(6)
    reps, nmax = 4000, 16
    c = rng.normal(size=(reps, nmax, 3)).astype(np.float32)
    y = np.zeros(3, np.float32)
    ks = jnp.asarray([2, 16])
    det = jnp.ones(nmax, bool)
    f = jax.vmap(lambda x: placement_energy_budget(x, det, jnp.asarray(y), ks, estimator="fair"))(jnp.asarray(c))
    v = jax.vmap(lambda x: placement_energy_budget(x, det, jnp.asarray(y), ks))(jnp.asarray(c))
    f, v = np.asarray(f).mean(0), np.asarray(v).mean(0)
    assert abs(f[0] - f[1]) < 0.03
    assert v[0] - v[1] > 0.3
    for j, k in enumerate([2, 16]):
        ref = np.mean([sr.energy_score(y.astype(np.float64), c[r, :k].astype(np.float64), estimator="fair",
                                       backend="numpy") for r in range(50)])
        got = np.asarray(jax.vmap(lambda x: placement_energy_budget(x, det, jnp.asarray(y), ks, estimator="fair"))(
            jnp.asarray(c[:50])))[:, j].mean()
        np.testing.assert_allclose(got, ref, rtol=1e-4)
