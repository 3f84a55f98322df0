"""Bounds and intervals: closed forms, scipy references, simulated coverage."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from mdjax import bounds

DELTA = 0.05
TRIALS = 4000                       # binomial draws per (p, N) cell
# Monte-Carlo slack on a coverage estimate from TRIALS draws: 3 standard errors at 1 − δ.
MC_SLACK = 3 * math.sqrt(DELTA * (1 - DELTA) / TRIALS)
P_GRID = (0.01, 0.05, 0.2, 0.5, 0.8, 0.95, 0.99)
N_GRID = (10, 50, 200)


# -- closed forms -----------------------------------------------------------
def test_hoeffding_eps_formula_and_union_bound():
    assert bounds.hoeffding_eps(100, 0.05) == pytest.approx(math.sqrt(math.log(2 / 0.05) / 200))
    # |T| hypotheses ≡ δ/|T| per hypothesis ≡ log(2|T|/δ).
    assert bounds.hoeffding_eps(100, 0.05, num_hypotheses=7) == pytest.approx(bounds.hoeffding_eps(100, 0.05 / 7))
    assert bounds.hoeffding_eps(100, 0.05, num_hypotheses=7) == pytest.approx(
        math.sqrt(math.log(2 * 7 / 0.05) / 200))
    arr = bounds.hoeffding_eps(np.array([10, 100, 1000]), 0.1)
    assert arr.shape == (3,) and np.all(np.diff(arr) < 0)


@settings(max_examples=200, deadline=None)
@given(eps=st.floats(1e-3, 0.99), delta=st.floats(1e-6, 0.999), h=st.integers(1, 10_000))
def test_hoeffding_n_is_the_smallest_n(eps, delta, h):
    n = bounds.hoeffding_n(eps, delta, num_hypotheses=h)
    assert bounds.hoeffding_eps(n, delta, num_hypotheses=h) <= eps
    if n > 1:
        assert bounds.hoeffding_eps(n - 1, delta, num_hypotheses=h) > eps


def test_hoeffding_n_known_value_and_arrays():
    # log(40)/(2·0.1²) = 184.44 -> 185.
    assert bounds.hoeffding_n(0.1, 0.05) == 185
    out = bounds.hoeffding_n(np.array([0.1, 0.05]), 0.05)
    assert out.tolist() == [185, 738]


def test_clopper_pearson_closed_forms():
    for n in (1, 5, 37, 100):
        lo, hi = bounds.clopper_pearson_interval(0, n, DELTA)
        assert lo == 0.0 and hi == pytest.approx(1 - (DELTA / 2) ** (1 / n), rel=1e-10)
        lo, hi = bounds.clopper_pearson_interval(n, n, DELTA)
        assert hi == 1.0 and lo == pytest.approx((DELTA / 2) ** (1 / n), rel=1e-10)


def test_clopper_pearson_tail_definition():
    # The ends solve P(X ≥ k | lo) = δ/2 and P(X ≤ k | hi) = δ/2 (binomial tails, scipy).
    for k, n in [(1, 10), (7, 20), (50, 100), (99, 100)]:
        lo, hi = bounds.clopper_pearson_interval(k, n, DELTA)
        assert stats.binom.sf(k - 1, n, lo) == pytest.approx(DELTA / 2, rel=1e-6)
        assert stats.binom.cdf(k, n, hi) == pytest.approx(DELTA / 2, rel=1e-6)


def test_wilson_ends_solve_the_score_equation():
    z = stats.norm.ppf(1 - DELTA / 2)
    for k, n in [(1, 10), (30, 100), (81, 263), (199, 200)]:
        lo, hi = bounds.wilson_interval(k, n, DELTA)
        p = k / n
        for e in (lo, hi):
            assert abs(p - e) == pytest.approx(z * math.sqrt(e * (1 - e) / n), rel=1e-9)
        assert lo < p < hi


def test_bernstein_formula_and_tighter_than_hoeffding_at_low_variance():
    v, n = 0.01, 500
    lt = math.log(4 / DELTA)
    assert bounds.bernstein_eps(v, n, DELTA) == pytest.approx(math.sqrt(2 * v * lt / n) + 7 * lt / (3 * (n - 1)))
    est_b = bounds.interval(2, 1000, method="bernstein")
    est_h = bounds.interval(2, 1000, method="hoeffding")
    assert est_b.hi - est_b.lo < est_h.hi - est_h.lo
    # Bernoulli sample variance used by the count form: k(n−k)/(n(n−1)).
    vals = np.r_[np.ones(2), np.zeros(998)]
    assert bounds.interval(vals, method="bernstein").hi == pytest.approx(est_b.hi)


# -- simulated coverage -----------------------------------------------------
def _coverage(method, p, n, rng, delta=DELTA, h=1):
    k = rng.binomial(n, p, size=TRIALS)
    if method == "hoeffding":
        lo, hi = bounds.hoeffding_interval(k / n, n, delta, num_hypotheses=h)
    elif method == "wilson":
        lo, hi = bounds.wilson_interval(k, n, delta, num_hypotheses=h)
    elif method == "clopper_pearson":
        lo, hi = bounds.clopper_pearson_interval(k, n, delta, num_hypotheses=h)
    else:
        var = k * (n - k) / (n * (n - 1.0))
        lo, hi = bounds.bernstein_interval(k / n, var, n, delta, num_hypotheses=h)
    return float(np.mean((lo <= p) & (p <= hi)))


@pytest.mark.parametrize("method", ["hoeffding", "clopper_pearson", "bernstein"])
def test_guaranteed_methods_cover(method):
    rng = np.random.default_rng(1234)
    worst = min(_coverage(method, p, n, rng) for p in P_GRID for n in N_GRID)
    assert worst >= 1 - DELTA - MC_SLACK, worst


def test_wilson_is_near_nominal_for_moderate_n():
    # Wilson is approximate: not guaranteed ≥ 1 − δ. For N = 100 and p away from
    # 0/1 its coverage stays within ~2 points of nominal (simulated: min 0.936,
    # mean 0.941 on this seed; MC noise ±0.01 per cell).
    rng = np.random.default_rng(99)
    cov = [_coverage("wilson", p, 100, rng) for p in (0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9)]
    assert min(cov) >= 1 - DELTA - 0.025, cov
    assert np.mean(cov) >= 1 - DELTA - 0.015, cov


def _exact_coverage(lo, hi, n, p):
    k = np.arange(n + 1)
    return float(stats.binom.pmf(k, n, p)[(lo <= p) & (p <= hi)].sum())


def test_exact_binomial_coverage():
    # No simulation noise: sum the binomial pmf over the k whose interval holds p.
    n = 100
    k = np.arange(n + 1)
    lo, hi = bounds.clopper_pearson_interval(k, n, DELTA)
    assert min(_exact_coverage(lo, hi, n, p) for p in np.linspace(0.001, 0.999, 499)) >= 1 - DELTA
    lo, hi = bounds.wilson_interval(k, n, DELTA)
    cov = [_exact_coverage(lo, hi, n, p) for p in np.linspace(0.1, 0.9, 81)]
    assert min(cov) >= 0.93 and np.mean(cov) >= 0.945   # measured: 0.933 and 0.949


@pytest.mark.parametrize("method", ["hoeffding", "bernstein"])
def test_bounded_nonbinary_values_cover(method):
    # Beta(2, 5) values on [0, 1], mean 2/7.
    rng = np.random.default_rng(7)
    n, mean = 40, 2 / 7
    x = rng.beta(2, 5, size=(TRIALS, n))
    m, v = x.mean(1), x.var(1, ddof=1)
    if method == "hoeffding":
        lo, hi = bounds.hoeffding_interval(m, n, DELTA)
    else:
        lo, hi = bounds.bernstein_interval(m, v, n, DELTA)
    assert np.mean((lo <= mean) & (mean <= hi)) >= 1 - DELTA - MC_SLACK


def test_union_bound_simultaneous_coverage():
    # 20 hypotheses with different p, the same N; all must be covered at once.
    rng = np.random.default_rng(5)
    ps = np.linspace(0.05, 0.95, 20)
    n = 60
    k = rng.binomial(n, ps[None, :], size=(TRIALS, 20))
    lo, hi = bounds.hoeffding_interval(k / n, n, DELTA, num_hypotheses=20)
    lo2, hi2 = bounds.clopper_pearson_interval(k, n, DELTA, num_hypotheses=20)
    for a, b in [(lo, hi), (lo2, hi2)]:
        all_in = np.all((a <= ps) & (ps <= b), axis=1)
        assert all_in.mean() >= 1 - DELTA - MC_SLACK


# -- the Estimate record ----------------------------------------------------
def test_interval_tv_is_additive_and_separate():
    e0 = bounds.interval(30, 100, method="wilson")
    e1 = bounds.interval(30, 100, method="wilson", tv=0.05)
    assert e1.mc_lo == e0.lo and e1.mc_hi == e0.hi and e1.tv == 0.05
    assert e1.lo == pytest.approx(e0.lo - 0.05) and e1.hi == pytest.approx(e0.hi + 0.05)
    e2 = bounds.interval(99, 100, tv=0.3)
    assert e2.hi == 1.0 and 0.0 <= e2.lo


@pytest.mark.parametrize("method", bounds.METHODS)
def test_interval_forms_agree_and_are_in_unit_range(method):
    vals = np.r_[np.ones(13), np.zeros(27)]
    a = bounds.interval(13, 40, method=method)
    b = bounds.interval(vals, method=method)
    assert a == b
    assert 0 <= a.lo <= a.value <= a.hi <= 1 and a.n == 40 and a.method == method
    many = bounds.interval(np.array([0, 13, 40]), 40, method=method)
    assert [e.value for e in many] == [0, 13 / 40, 1]


def test_to_json_maps_undefined_to_none():
    e = bounds.Estimate(value=math.nan, lo=0.0, hi=1.0, n=3, method="hoeffding", delta=0.05)
    j = e.to_json()
    assert j["value"] is None and j["mc_lo"] is None and j["hi"] == 1.0 and j["n"] == 3
    with pytest.raises(Exception):
        e.value = 0.5  # frozen


def test_binary_only_methods_reject_nonbinary_values():
    with pytest.raises(ValueError, match="values"):
        bounds.interval(np.array([0.2, 0.5]), method="wilson")
    assert bounds.interval(np.array([0.2, 0.5]), method="hoeffding").value == pytest.approx(0.35)


# -- bad input --------------------------------------------------------------
@pytest.mark.parametrize("call, field", [
    (lambda: bounds.hoeffding_eps(10, 0.0), "delta"),
    (lambda: bounds.hoeffding_eps(10, 1.0), "delta"),
    (lambda: bounds.hoeffding_eps(10, float("nan")), "delta"),
    (lambda: bounds.hoeffding_eps(0, 0.05), "n"),
    (lambda: bounds.hoeffding_eps(2.5, 0.05), "n"),
    (lambda: bounds.hoeffding_n(0.0, 0.05), "eps"),
    (lambda: bounds.hoeffding_n(-0.1, 0.05), "eps"),
    (lambda: bounds.hoeffding_n(0.1, 1.5), "delta"),
    (lambda: bounds.hoeffding_eps(10, 0.05, num_hypotheses=0), "num_hypotheses"),
    (lambda: bounds.interval(3, 10, delta=-0.1), "delta"),
    (lambda: bounds.interval(3, 0), "n"),
    (lambda: bounds.interval(11, 10), "successes"),
    (lambda: bounds.interval(3, 10, method="bayes"), "method"),
    (lambda: bounds.interval(3, 10, tv=-0.1), "tv"),
    (lambda: bounds.interval(3, 10, tv=1.5), "tv"),
    (lambda: bounds.interval(1, 1, method="bernstein"), "n"),
    (lambda: bounds.interval(np.array([1.5, 0.2])), "values"),
])
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValueError, match=rf"^{field}"):
        call()
