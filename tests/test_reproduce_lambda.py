"""The λ-sweep check of reproduce (mdjax.reproduce.checks.lambda_monotone_check) on planted per-task values
with known answers, and its cluster bootstrap against a brute-force loop."""

from __future__ import annotations

import numpy as np
import pytest

import importlib

CK = importlib.import_module("mdjax.reproduce.checks")

SRCS = [s for _, s in CK.LAMBDA_SOURCES]


def _values(per_lambda: dict, num_ctx: int = 6, per_ctx: int = 2, noise: float = 0.0, seed: int = 1):
    """{metric: {source: {task: value}}}: metric m at λ index i is ``per_lambda[m][i]`` (+ noise); metrics
    not named are constant 0.5."""
    rng = np.random.default_rng(seed)
    tids = [f"c{c:03d}_q{q}" for c in range(num_ctx) for q in range(per_ctx)]
    ctx = {t: t.split("_")[0] for t in tids}
    vals = {}
    for m in CK.LAMBDA_WORSE:
        seq = per_lambda.get(m, [0.5] * len(SRCS))
        vals[m] = {s: {t: float(seq[i] + noise * rng.standard_normal()) for t in tids} for i, s in enumerate(SRCS)}
    return vals, ctx


def test_monotone_worsening_is_valid_and_holds():
    vals, ctx = _values({"mOPR@1m": [0.9, 0.8, 0.7, 0.6, 0.5], "energy": [0.2, 0.3, 0.4, 0.5, 0.6]})
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["valid"] == ["energy", "mOPR@1m"] or sorted(r["valid"]) == ["energy", "mOPR@1m"]
    assert r["holds"] is True and r["violations"] == []
    assert r["family_size_validity"] == len(CK.LAMBDA_WORSE)          # every metric had a defined difference
    assert r["family_size_monotone"] == 2 * (len(SRCS) - 1)
    # constant paired differences: every bootstrap mean is that constant (closed form)
    d = r["per_metric"]["mOPR@1m"]["diff_1_vs_0"]
    assert d["value"] == pytest.approx(0.4) and d["lo"] == pytest.approx(0.4) and d["hi"] == pytest.approx(0.4)
    assert r["per_metric"]["bOPR@1m"]["valid"] is False                # unchanged: not valid


def test_a_significant_improvement_step_fails_the_check():
    vals, ctx = _values({"bOPR@1m": [0.9, 0.5, 0.8, 0.6, 0.4]}, noise=0.01)
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["valid"] == ["bOPR@1m"]
    assert r["holds"] is False
    assert r["violations"] == ["bOPR@1m: λ 0.25 -> 0.5"]
    steps = r["per_metric"]["bOPR@1m"]["steps"]
    assert [s["significantly_better"] for s in steps] == [False, True, False, False]
    assert all(s["covers"] == "family_wise" for s in steps)


def test_higher_is_worse_direction_is_respected():
    # p_coll rising with λ is worse (valid); a p_coll that falls is not valid
    vals, ctx = _values({"p_coll": [0.1, 0.2, 0.3, 0.4, 0.5], "p_tgt": [0.1, 0.2, 0.3, 0.4, 0.5]})
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["valid"] == ["p_coll"] and r["holds"] is True
    assert r["per_metric"]["p_tgt"]["valid"] is False


def test_no_valid_metric_is_said_not_passed():
    vals, ctx = _values({}, noise=0.05)
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["valid"] == [] and r["holds"] is None and r["status"].startswith("no valid metric")


def test_missing_source_is_not_run():
    vals, ctx = _values({})
    del vals["chamfer"]["misspecified_050"]
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["holds"] is None and "misspecified_050" in r["status"]


def test_undefined_values_are_left_out_of_the_pair():
    vals, ctx = _values({"energy": [0.2, 0.3, 0.4, 0.5, 0.6]})
    t0 = next(iter(ctx))
    vals["energy"]["misspecified_100"][t0] = None
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["per_metric"]["energy"]["diff_1_vs_0"]["num_tasks"] == len(ctx) - 1


def test_cluster_bootstrap_equals_brute_force():
    rng = np.random.default_rng(3)
    clusters = np.array([0, 0, 1, 2, 2, 2, 3])
    v = rng.normal(size=len(clusters))
    v[4] = np.nan
    draws = CK.cluster_draws(4, num_resamples=300, seed=5)
    got = CK.cluster_bootstrap(v, clusters, draws, 0.9)
    means = []
    for w in draws:                        # each cluster repeated w[c] times, its defined tasks pooled
        pool = [x for c, k in enumerate(w) for _ in range(k) for x in v[clusters == c] if np.isfinite(x)]
        if pool:
            means.append(np.mean(pool))
    assert got["value"] == pytest.approx(np.nanmean(v))
    assert got["lo"] == pytest.approx(np.quantile(means, 0.05)) and got["hi"] == pytest.approx(np.quantile(means, 0.95))
    assert got["num_tasks"] == 6 and got["covers"] == "tasks"
    assert (draws.sum(1) == 4).all()
