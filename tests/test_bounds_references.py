"""Bounds against independent references: statsmodels, closed forms from the published
theorems, scipy's bootstrap, and coverage by simulation (incl. under optional stopping)."""

import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint

from mdjax import bounds


@pytest.mark.parametrize("n", [1, 7, 40, 333])
@pytest.mark.parametrize("delta", [0.01, 0.05, 0.2])
def test_wilson_and_clopper_pearson_match_statsmodels(n, delta):
    for k in sorted({0, 1, n // 3, n // 2, n - 1, n} - {-1}):
        if not 0 <= k <= n:
            continue
        lo, hi = bounds.wilson_interval(k, n, delta)
        slo, shi = proportion_confint(k, n, alpha=delta, method="wilson")
        assert lo == pytest.approx(slo, abs=1e-9) and hi == pytest.approx(shi, abs=1e-9)
        lo, hi = bounds.clopper_pearson_interval(k, n, delta)
        slo, shi = proportion_confint(k, n, alpha=delta, method="beta")
        assert lo == pytest.approx(slo, abs=1e-9) and hi == pytest.approx(shi, abs=1e-9)
    # the union bound: |T| hypotheses == alpha / |T| in statsmodels
    lo, hi = bounds.clopper_pearson_interval(5, 40, delta, num_hypotheses=9)
    slo, shi = proportion_confint(5, 40, alpha=delta / 9, method="beta")
    assert lo == pytest.approx(slo, abs=1e-9) and hi == pytest.approx(shi, abs=1e-9)


def test_hoeffding_closed_form_hoeffding_1963():
    # Hoeffding (1963), Thm 1 / eq. (2.3) for [0, 1] variables: P(|X̄ − μ| ≥ t) ≤ 2 exp(−2 n t²).
    for n, d, h in [(1, 0.05, 1), (50, 0.1, 1), (1000, 0.01, 25)]:
        t = math.sqrt(math.log(2 * h / d) / (2 * n))
        assert bounds.hoeffding_eps(n, d, num_hypotheses=h) == pytest.approx(t, rel=1e-12)
        assert 2 * h * math.exp(-2 * n * t * t) == pytest.approx(d, rel=1e-9)


def test_empirical_bernstein_closed_form_maurer_pontil_thm4():
    # Maurer & Pontil (2009), Thm 4: with prob ≥ 1 − δ (one side),
    #   E X − X̄ ≤ sqrt(2 V_n ln(2/δ) / n) + 7 ln(2/δ) / (3 (n − 1)),  V_n the unbiased sample variance.
    # Two-sided by a union over both tails: δ → δ/2.
    rng = np.random.default_rng(0)
    for n, d in [(2, 0.05), (30, 0.1), (500, 0.01)]:
        x = rng.uniform(size=n)
        v = x.var(ddof=1)
        one_sided = lambda dd: math.sqrt(2 * v * math.log(2 / dd) / n) + 7 * math.log(2 / dd) / (3 * (n - 1))
        assert bounds.bernstein_eps(v, n, d) == pytest.approx(one_sided(d / 2), rel=1e-12)
        est = bounds.interval(x, method="bernstein", delta=d)
        assert est.hi - est.value <= one_sided(d / 2) + 1e-12


@pytest.mark.parametrize("method, n, p", [("hoeffding", 30, 0.5), ("bernstein", 200, 0.5),
                                          ("clopper_pearson", 30, 0.5), ("wilson", 60, 0.3)])
def test_coverage_near_tight_with_a_width_check(method, n, p):
    delta, reps = 0.2, 20000
    rng = np.random.default_rng(1)
    k = rng.binomial(n, p, size=reps)
    ests = bounds.interval(k, n, method=method, delta=delta)
    lo = np.array([e.lo for e in ests])
    hi = np.array([e.hi for e in ests])
    cover = np.mean((lo <= p) & (p <= hi))
    slack = 3 * math.sqrt(delta * (1 - delta) / reps)
    if method == "wilson":
        assert cover >= 1 - delta - 0.03               # approximate interval
    else:
        assert cover >= 1 - delta - slack
    # width: never wider than the closed form (Hoeffding's and Bernstein's theorems; CP vs the exact beta ends)
    half = 0.5 * (hi - lo)
    if method == "hoeffding":
        assert np.all(half <= math.sqrt(math.log(2 / delta) / (2 * n)) + 1e-12)
        assert cover < 1 - delta / 10                  # near tight (0.96 here; a doubled log term gives 0.997)
    if method == "bernstein":
        v = k * (n - k) / (n * (n - 1.0))
        eps = np.sqrt(2 * v * math.log(4 / delta) / n) + 7 * math.log(4 / delta) / (3 * (n - 1))
        assert np.all(half <= eps + 1e-12)
    if method == "clopper_pearson":
        assert cover < 1 - delta / 2 + 0.05
        ref_hi = np.where(k == n, 1.0, stats.beta.ppf(1 - delta / 2, k + 1, np.maximum(n - k, 1)))
        np.testing.assert_allclose(hi, ref_hi, atol=1e-9)


# -- confidence sequences ---------------------------------------------------------
def _capital_brute(x, m, delta, c=0.5, theta=0.5):
    """WSR 2023 Thm 3 hedged capital after every sample, by an explicit loop (independent of the vectorised code)."""
    mu_hat, var_hat = 0.5, 0.25
    s, sq = 0.0, 0.0
    kp, km = 1.0, 1.0
    out = []
    for i, xi in enumerate(x, start=1):
        lam = math.sqrt(2 * math.log(2 / delta) / (var_hat * i * math.log(1 + i)))
        kp *= 1 + min(lam, c / m) * (xi - m)
        km *= 1 - min(lam, c / (1 - m)) * (xi - m)
        out.append(max(theta * kp, (1 - theta) * km))
        s += xi
        mu_i = (0.5 + s) / (i + 1)
        sq += (xi - mu_i) ** 2
        var_hat = (0.25 + sq) / (i + 1)
    return np.array(out)


def test_betting_cs_matches_a_brute_force_capital_loop():
    rng = np.random.default_rng(2)
    x = (rng.uniform(size=60) < 0.35).astype(float)
    delta, g = 0.1, 200
    lo, hi = bounds.betting_cs(x, delta, grid=g, running_intersection=False)
    grid = (np.arange(g) + 0.5) / g
    acc = np.array([_capital_brute(x, m, delta) < 1 / delta for m in grid]).T      # [N G]
    for t in range(len(x)):
        a = np.flatnonzero(acc[t])
        assert lo[t] == pytest.approx(max(grid[a[0]] - 1 / g, 0), abs=1e-12)
        assert hi[t] == pytest.approx(min(grid[a[-1]] + 1 / g, 1), abs=1e-12)
    # it shrinks: after 60 samples the interval is much narrower than [0, 1] and contains the sample mean
    assert hi[-1] - lo[-1] < 0.5 and lo[-1] <= x.mean() <= hi[-1]


def test_optional_stopping_hoeffding_undercovers_and_the_cs_does_not():
    """Re-checking a fixed-N interval after every sample and stopping when it excludes p breaks it; the CS holds."""
    p, delta, n, reps = 0.5, 0.1, 500, 600
    rng = np.random.default_rng(3)
    x = (rng.uniform(size=(reps, n)) < p).astype(float)
    t = np.arange(1, n + 1)
    mean = np.cumsum(x, axis=1) / t
    eps = np.sqrt(np.log(2 / delta) / (2 * t))
    hoeff_miss = np.mean((np.abs(mean - p) > eps).any(axis=1))
    lo, hi = bounds.betting_cs(x, delta, grid=200)
    cs_miss = np.mean(((lo > p) | (hi < p)).any(axis=1))
    se = math.sqrt(delta * (1 - delta) / reps)
    assert hoeff_miss > delta + 3 * se                      # visibly under-covers (≈ 0.19 here)
    assert cs_miss <= delta + 3 * se                        # the CS does not
    # the stopping rule "width <= eps" is valid: coverage at the (data-dependent) stop
    n_stop, l_s, h_s = bounds.stopping_time(lo, hi, 0.2)
    assert (n_stop > 0).all() and (n_stop < n).all()
    assert np.mean((l_s <= p) & (p <= h_s)) >= 1 - delta - 3 * se
    assert np.all(h_s - l_s <= 0.2)
    # a stream that cannot reach the width reports 0 and its last interval
    ns, ls, hs = bounds.stopping_time(lo[0, :5], hi[0, :5], 0.01)
    assert ns == 0 and ls == lo[0, 4] and hs == hi[0, 4]


def test_betting_cs_bad_input_names_the_field():
    with pytest.raises(ValueError, match="^x"):
        bounds.betting_cs(np.array([0.5, 1.5]))
    with pytest.raises(ValueError, match="^delta"):
        bounds.betting_cs(np.array([0.5]), 1.5)
    with pytest.raises(ValueError, match="^c"):
        bounds.betting_cs(np.array([0.5]), c=1.0)
    with pytest.raises(ValueError, match="^eps"):
        bounds.stopping_time(np.zeros(3), np.ones(3), 0.0)


# -- between-task bootstrap ---------------------------------------------------------
def test_unclustered_bootstrap_matches_scipy():
    rng = np.random.default_rng(4)
    v = rng.gamma(2.0, 1.0, size=40)
    ours = bounds.cluster_bootstrap(v, delta=0.05, num_resamples=20000, seed=1)
    ref = stats.bootstrap((v,), np.mean, confidence_level=0.95, n_resamples=20000, method="percentile",
                          random_state=np.random.default_rng(2)).confidence_interval
    assert ours["value"] == pytest.approx(v.mean())
    assert ours["lo"] == pytest.approx(ref.low, abs=0.04) and ours["hi"] == pytest.approx(ref.high, abs=0.04)
    assert ours["covers"] == "tasks" and ours["num_clusters"] == 40


def test_cluster_bootstrap_resamples_clusters_not_tasks():
    """Tasks within a context share a random effect: only the cluster bootstrap covers at the nominal rate."""
    rng = np.random.default_rng(5)
    nc, per, reps, hits_c, hits_t = 12, 5, 300, 0, 0
    labels = np.repeat(np.arange(nc), per)
    for _ in range(reps):
        v = np.repeat(rng.normal(size=nc), per) + 0.1 * rng.normal(size=nc * per)   # true mean 0
        c = bounds.cluster_bootstrap(v, labels, delta=0.1, num_resamples=400, seed=int(rng.integers(1 << 30)))
        t = bounds.cluster_bootstrap(v, None, delta=0.1, num_resamples=400, seed=int(rng.integers(1 << 30)))
        hits_c += c["lo"] <= 0 <= c["hi"]
        hits_t += t["lo"] <= 0 <= t["hi"]
    assert hits_c / reps >= 0.80                 # nominal 0.90, percentile bootstrap with 12 clusters
    assert hits_t / reps < 0.65                  # the task-level bootstrap ignores the clustering


def test_cluster_bootstrap_nan_and_custom_statistic():
    v = np.array([1.0, np.nan, 3.0, 5.0])
    out = bounds.cluster_bootstrap(v, ["a", "a", "b", "c"], num_resamples=200)
    assert out["value"] == pytest.approx(3.0) and out["lo"] <= 3.0 <= out["hi"]
    out2 = bounds.cluster_bootstrap(statistic=lambda w: w.sum(1), num_tasks=4, num_resamples=200)
    assert out2["value"] == 4.0 and out2["lo"] == out2["hi"] == 4.0      # total weight is always T
    vec = bounds.cluster_bootstrap(np.ones((4, 2, 3)), num_resamples=50)
    assert np.array(vec["value"]).shape == (2, 3)
    assert bounds.cluster_bootstrap(np.full(3, np.nan), num_resamples=50)["value"] is None
    with pytest.raises(ValueError, match="^clusters"):
        bounds.cluster_bootstrap(v, ["a"])
    fam = bounds.family("per-task p_det", 10, delta=0.05)
    assert fam["per_member_delta"] == pytest.approx(0.005) and fam["covers"] == "family_wise"


def test_estimators_anytime_interval_on_planted_detections():
    from mdjax import estimators

    rng = np.random.default_rng(7)
    det = rng.uniform(size=300) < 0.8
    worlds = np.zeros((300, 2, 4), np.float32)
    worlds[:, :, 3] = -1
    worlds[det, 0] = [1.0, 1.0, 1.0, 1.0]            # label 1 (bed) present exactly where planted
    ind = estimators.detection_indicators(worlds, "bed")
    np.testing.assert_array_equal(ind, det)
    out = estimators.anytime_interval(ind, delta=0.05, stop_width=0.3)
    assert 0 < out["n_stop"] <= 300 and out["hi_stop"] - out["lo_stop"] <= 0.3
    assert out["lo"][-1] <= 0.8 <= out["hi"][-1] and out["covers"] == "mc_worlds_anytime"
    lo, hi = bounds.betting_cs(det.astype(float), 0.05)
    np.testing.assert_array_equal(out["lo"], lo)
    assert out["n_stop"] == int(np.argmax(hi - lo <= 0.3)) + 1
