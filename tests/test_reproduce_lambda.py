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


def _synthetic_results(per_lambda: dict, num_ctx: int = 4, per_ctx: int = 2):
    """A results dict (as common.load_results gives) of the λ sweep sources with planted per-task values:
    metric m of source i is per_lambda[m][i] + 0.01 * (task index)."""
    tids = [f"c{c:03d}_q{q}" for c in range(num_ctx) for q in range(per_ctx)]
    gen, pbs = {}, {}
    for i, (_, src) in enumerate(CK.LAMBDA_SOURCES):
        def v(m, j):
            return per_lambda[m][i] + 0.01 * j

        gen[src] = {"K": [1, 8], "tau": [0.5, 1.0], "num_samples": 8,
                    "aggregate": {"D_sem": 0.1 * i, "intervals": {"D_sem": {"tasks": {"lo": 0.0, "hi": 1.0}}}},
                    "tasks": {t: {"p_det": v("p_det", j), "energy": v("energy", j), "energy_fair": v("energy", j),
                                  "chamfer": v("chamfer", j),
                                  "mOPR": [[0, 0], [0, v("mOPR@1m", j)]], "bOPR": [[0, 0], [0, v("bOPR@1m", j)]]}
                              for j, t in enumerate(tids)}}
        pbs[src] = {"tasks": [{"task_id": t, "methods": {"ours": {
            "metrics": {"p_tgt": v("p_tgt", j), "p_coll": v("p_coll", j)},
            "p_plan_heldout": {"value": v("p_plan_heldout", j)}}}} for j, t in enumerate(tids)]}
    return {"gen": gen, "plan_by_sampler": {"sources": pbs}}, tids


def test_lambda_table_means_are_the_planted_means_and_the_check_reads_them():
    tables = importlib.import_module("mdjax.reproduce.tables")
    base = {m: [0.5] * 5 for m in ("p_det", "energy", "chamfer", "p_plan_heldout", "p_tgt", "p_coll", "bOPR@1m")}
    res, tids = _synthetic_results({**base, "mOPR@1m": [0.9, 0.8, 0.7, 0.6, 0.5]})
    rows = tables.lambda_sweep(res)
    off = 0.01 * np.mean(range(len(tids)))                          # closed-form mean of the planted offsets
    assert [r["lambda"] for r in rows] == [0.0, 0.25, 0.5, 0.75, 1.0]
    for r, want in zip(rows, [0.9, 0.8, 0.7, 0.6, 0.5]):
        assert r["mOPR@1m"]["value"] == pytest.approx(want + off)
        assert r["mOPR@1m"]["lo"] <= r["mOPR@1m"]["value"] <= r["mOPR@1m"]["hi"]
        assert r["mOPR@1m"]["covers"] == "tasks" and r["p_tgt"]["value"] == pytest.approx(0.5 + off)
    assert rows[2]["D_sem"]["value"] == pytest.approx(0.2)
    header, trows = tables.table_lambda_sweep(res)
    assert header[0] == "λ" and len(trows) == 5 and trows[0][3].startswith(f"{0.9 + off:.3f} [")
    import mdjax.reproduce.common as C

    vals, ctx = C.lambda_values(res, [s for _, s in CK.LAMBDA_SOURCES])
    r = CK.lambda_monotone_check(vals, ctx)
    assert r["valid"] == ["mOPR@1m"] and r["holds"] is True
    # p_tgt falling with λ makes it valid too; one planted rise of bOPR (significant) fails the check
    res2, _ = _synthetic_results({**base, "p_tgt": [0.6, 0.5, 0.4, 0.3, 0.2], "mOPR@1m": [0.5] * 5,
                                  "bOPR@1m": [0.9, 0.4, 0.8, 0.3, 0.2]})
    r2 = CK.lambda_monotone_check(*C.lambda_values(res2, [s for _, s in CK.LAMBDA_SOURCES]))
    assert sorted(r2["valid"]) == ["bOPR@1m", "p_tgt"] and r2["holds"] is False
    assert r2["violations"] == ["bOPR@1m: λ 0.25 -> 0.5"]


def test_lambda_figure_draws_from_synthetic_results():
    figures = importlib.import_module("mdjax.reproduce.figures")
    res, _ = _synthetic_results({m: [0.1, 0.2, 0.3, 0.4, 0.5] for m in
                                 ("p_det", "energy", "chamfer", "p_plan_heldout", "p_tgt", "p_coll", "bOPR@1m",
                                  "mOPR@1m")})
    fig = figures.fig_lambda_sweep(res)
    assert len([a for a in fig.axes if a.get_visible()]) == len(importlib.import_module(
        "mdjax.reproduce.tables").LAMBDA_COLUMNS)
