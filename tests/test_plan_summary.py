"""Planning summary statistics: cluster bootstrap, path-found splits, family-wise intervals.

References: ``scipy.stats.bootstrap`` (unclustered percentile bootstrap), a
brute-force resampling loop written here (clustered), ``statsmodels``'
Holm adjustment, and NumPy means over hand-built result tables.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
import scipy.stats
from statsmodels.stats.multitest import multipletests

from mdjax import planning as P
from mdjax_kernels import replay as R


def test_unclustered_bootstrap_matches_scipy():
    rng = np.random.default_rng(0)
    t = 120
    a = rng.normal(0.3, 1.0, t).astype(np.float32)
    b = rng.normal(0.0, 1.0, t).astype(np.float32)
    mask = np.ones((t, 1), bool)
    point, means = R.cluster_bootstrap_means(jax.random.key(3), (a - b)[:, None], mask, np.arange(t, dtype=np.int32),
                                             num_clusters=t, num_resamples=20_000)
    lo, hi = np.quantile(np.asarray(means)[:, 0], [0.025, 0.975])
    ref = scipy.stats.bootstrap(((a - b).astype(np.float64),), np.mean, method="percentile", n_resamples=20_000,
                                confidence_level=0.95, rng=np.random.default_rng(1)).confidence_interval
    assert float(point[0]) == pytest.approx(float(np.mean(a - b)), abs=1e-5)
    se = np.std(a - b) / np.sqrt(t)
    assert abs(lo - ref.low) < 0.08 * se * 4 and abs(hi - ref.high) < 0.08 * se * 4
    # the same draws as the old task-level paired bootstrap (one task per cluster)
    p2, lo2, hi2 = R.paired_bootstrap(jax.random.key(3), a, b, np.ones(t, bool), num_resamples=20_000)
    assert float(lo2) == pytest.approx(lo, abs=1e-5) and float(hi2) == pytest.approx(hi, abs=1e-5)


def test_clustered_bootstrap_equals_brute_force_loop():
    rng = np.random.default_rng(1)
    t, c = 30, 7
    cl = rng.integers(0, c, t).astype(np.int32)
    cl[:c] = np.arange(c)
    vals = rng.normal(0, 1, (t, 2)).astype(np.float32)
    mask = rng.random((t, 2)) > 0.2
    key = jax.random.key(5)
    point, means = R.cluster_bootstrap_means(key, vals, mask, cl, num_clusters=c, num_resamples=300)
    means = np.asarray(means)
    idx = np.asarray(R.bootstrap_indices(key, num_tasks=c, num_resamples=300))  # the clusters drawn in each resample
    for b in range(300):
        keep = np.concatenate([np.flatnonzero(cl == k) for k in idx[b]])  # every task of every drawn cluster
        for m in range(2):
            sel = keep[mask[keep, m]]
            ref = vals[sel, m].mean() if len(sel) else np.nan
            np.testing.assert_allclose(float(means[b, m]), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(point), [vals[mask[:, m], m].mean() for m in range(2)], rtol=1e-5)


def test_cluster_bootstrap_is_wider_under_planted_cluster_effects():
    """Tasks of a context share a strong effect: resampling tasks understates the spread."""
    rng = np.random.default_rng(2)
    c, per = 12, 10
    cl = np.repeat(np.arange(c), per).astype(np.int32)
    x = (rng.normal(0, 1, c)[cl] + rng.normal(0, 0.1, c * per)).astype(np.float32)[:, None]
    m = np.ones_like(x, bool)
    _, mc = R.cluster_bootstrap_means(jax.random.key(0), x, m, cl, num_clusters=c, num_resamples=4000)
    _, mt = R.cluster_bootstrap_means(jax.random.key(0), x, m, np.arange(c * per, dtype=np.int32),
                                      num_clusters=c * per, num_resamples=4000)
    # closed forms: sd of the mean of 12 cluster means vs of 120 i.i.d. tasks
    sd_c = np.std(x[:, 0].reshape(c, per).mean(1)) / np.sqrt(c)
    sd_t = np.std(x[:, 0]) / np.sqrt(c * per)
    assert np.std(mc) == pytest.approx(sd_c, rel=0.15)
    assert np.std(mt) == pytest.approx(sd_t, rel=0.15)
    assert np.std(mc) > 2 * np.std(mt)


def test_holm_matches_statsmodels():
    p = np.array([0.01, 0.04, 0.03, 0.2, 0.001, 0.5])
    np.testing.assert_allclose(P.holm_adjust(p), multipletests(p, method="holm")[1])


def _result(tid, ctx, rng, found_of):
    methods = {}
    for m in P.METHODS:
        found = found_of(m)
        met = {"p_tgt": float(rng.integers(0, 2)), "p_coll": 0.0 if not found else float(rng.integers(0, 2)),
               "d_tgt": float(rng.uniform(0, 5)), "chi_gt": 1.0 if not found else float(rng.random()),
               "c_f": 1.0 if not found else float(rng.random()), "spl": float(rng.random()),
               "length": 0.0 if not found else 2.0, "d_traj": None if rng.random() < 0.2 else 1.0}
        met["safe_reach"] = met["p_tgt"] * (1 - met["p_coll"])
        met["category"] = R.CATEGORIES[int(2 * met["p_tgt"] + (1 - met["p_coll"]))]
        held = None
        if m == "ours":
            k = int(rng.integers(0, 6))
            held = {"value": k / 5, "n_heldout": 5, "metrics": {"p_tgt": met["p_tgt"], "safe_reach": 0.0}}
        methods[m] = {"path_found": found, "found": found, "metrics": met,
                      "p_plan_in_sample": {"value": float(rng.random()), "optimistic": True}, "p_plan_heldout": held}
    return {"task_id": tid, "context": ctx, "methods": methods}


def test_summary_splits_no_path_tasks_and_labels_intervals():
    rng = np.random.default_rng(4)
    res = [_result(f"c{i // 3}_t{i}", f"c{i // 3}", rng, lambda m, i=i: not (m == "uniform" and i % 2 == 0))
           for i in range(18)]
    s = P.summarize(res, num_resamples=500)
    json.dumps(s, allow_nan=False)
    assert s["cluster"] == {**s["cluster"], "field": "context", "num_clusters": 6, "tasks_without_field": 0}
    found = np.array([r["methods"]["uniform"]["path_found"] for r in res])
    pc = np.array([r["methods"]["uniform"]["metrics"]["p_coll"] for r in res])
    chi = np.array([r["methods"]["uniform"]["metrics"]["chi_gt"] for r in res])
    assert s["means"]["uniform"]["path_found"] == pytest.approx(found.mean())
    assert s["means"]["uniform"]["p_coll"] == pytest.approx(pc.mean())
    w = s["means_with_path"]["uniform"]
    assert w["num_tasks"] == found.sum()
    assert w["p_coll"]["value"] == pytest.approx(pc[found].mean()) and w["chi_gt"]["value"] == pytest.approx(
        chi[found].mean())
    assert w["p_coll"]["covers"] == s["task_intervals"]["uniform"]["p_coll"]["covers"] == "tasks"
    h = s["p_plan_heldout"]["ours"]
    assert h["mean"]["value"] == pytest.approx(np.mean([r["methods"]["ours"]["p_plan_heldout"]["value"] for r in res]))
    sim = h["all_tasks_simultaneous"]
    assert sim["covers"] == "family_wise" and sim["num_hypotheses"] == 18
    assert sim["half_width"] == pytest.approx(np.sqrt(np.log(2 * 18 / 0.05) / (2 * 5)))  # Hoeffding + union bound
    fam = s["paired_family"]
    n_def = sum(e["num_tasks"] > 0 for d in s["paired"].values() for e in d["bootstrap"].values())
    assert fam["size"] == n_def == len(fam["members"])
    for d in s["paired"].values():
        for e in d["bootstrap"].values():
            if e["num_tasks"]:
                bf = e["bonferroni"]
                assert bf["covers"] == "family_wise" and bf["lo"] <= e["lo"] + 1e-9 and bf["hi"] >= e["hi"] - 1e-9
                assert bf["level_each"] == pytest.approx(1 - 0.05 / fam["size"])
                assert 1 / 501 <= e["p_value"] <= e["p_holm"] <= 1.0
    assert "6 clusters" in s["cluster"]["warning"]
    # no context field: every task is its own cluster
    for r in res:
        r.pop("context")
    s2 = P.summarize(res, num_resamples=50)
    assert s2["cluster"]["num_clusters"] == 18 and s2["cluster"]["tasks_without_field"] == 18


def test_calibration_bins_against_a_loop():
    rng = np.random.default_rng(7)
    res = [_result(f"t{i}", None, rng, lambda m: True) for i in range(40)]
    res[3]["methods"]["ours"]["p_plan_heldout"] = None
    c = P.calibration(res, num_bins=4)
    assert c["tasks_skipped"] == 1 and c["num_tasks"] == 39
    pred = np.array([r["methods"]["ours"]["p_plan_heldout"]["value"] for r in res if r["methods"]["ours"]["p_plan_heldout"]])
    obs = np.array([r["methods"]["ours"]["metrics"]["p_tgt"] for r in res if r["methods"]["ours"]["p_plan_heldout"]])
    for b, row in enumerate(c["bins"]):
        lo, hi = b / 4, (b + 1) / 4
        sel = (pred >= lo) & ((pred < hi) if b < 3 else (pred <= hi))
        assert row["num_tasks"] == sel.sum()
        if sel.any():
            assert row["mean_p_plan_heldout"] == pytest.approx(pred[sel].mean())
            assert row["mean_replayed_p_tgt"] == pytest.approx(obs[sel].mean())


def test_roadmap_sensitivity_paired_difference():
    rng = np.random.default_rng(8)
    a = [_result(f"c{i // 2}_t{i}", f"c{i // 2}", rng, lambda m: True) for i in range(12)]
    b = [_result(f"c{i // 2}_t{i}", f"c{i // 2}", rng, lambda m: m != "uniform") for i in range(12)]
    s = P.roadmap_sensitivity(a, b, num_resamples=300)
    e = s["table"]["uniform"]["p_coll"]
    pa = np.array([r["methods"]["uniform"]["metrics"]["p_coll"] for r in a])
    pb = np.array([r["methods"]["uniform"]["metrics"]["p_coll"] for r in b])
    assert e["shared"]["value"] == pytest.approx(pa.mean()) and e["delta"]["value"] == pytest.approx((pb - pa).mean())
    assert e["delta"]["covers"] == "tasks" and s["cluster"]["num_clusters"] == 6
    assert s["table"]["uniform"]["path_found"]["per_prior"]["value"] == 0.0
    with pytest.raises(ValueError, match="per_prior"):
        P.roadmap_sensitivity(a, b[::-1])


def test_headline_fields_take_the_summary_numbers():
    rng = np.random.default_rng(9)
    res = [_result(f"c{i // 2}_t{i}", f"c{i // 2}", rng, lambda m, i=i: m != "uniform" or i % 3) for i in range(10)]
    s = P.summarize(res, num_resamples=100)
    h = P.headline_fields(s, "ours")
    assert h["p_plan_heldout"]["value"] == s["p_plan_heldout"]["ours"]["mean"]["value"]
    assert h["p_plan_heldout"]["covers"] == "tasks" and h["p_plan_in_sample"]["optimistic"] is True
    u = P.headline_fields(s, "uniform")
    assert u["p_plan_heldout"] is None
    assert u["path_found"] == pytest.approx(np.mean([bool(i % 3) for i in range(10)]))
    assert u["with_path"]["p_coll"]["value"] == s["means_with_path"]["uniform"]["p_coll"]["value"]
