"""The checks of ``summary.json``: each names what it tests, the numbers, and whether it holds
(reported, never raised). Method keys are source names (``room_prior``, ``gt_oracle``, ...)."""

from __future__ import annotations

import numpy as np

from mdjax.reproduce.config import PLAN_SOURCE


def checks(gen: dict, plan: dict, paired: dict) -> list[dict]:
    """The benchmark's sanity checks: the GT oracle is the ceiling, no generation the floor, the
    uniform baseline far below the room prior, planning with all N room-prior worlds better than the
    uniform and one-sample priors."""
    out = []

    def add(name, ok, detail):
        out.append({"check": name, "holds": None if ok is None else bool(ok), "detail": detail})

    o = gen.get("gt_oracle")
    if o:
        ok = (abs(o["mOPR@1m"] - 1) < 1e-9 and abs(o["bOPR@1m"] - 1) < 1e-9 and o["chamfer"] is not None
              and abs(o["chamfer"]) < 1e-6 and o["energy"] is not None and abs(o["energy"]) < 1e-6)
        add("GT oracle scores the ceiling (OPR 1, Chamfer 0, energy 0)", ok,
            {k: o[k] for k in ("mOPR@1m", "bOPR@1m", "chamfer", "energy")})
    g = gen.get("no_generation")
    if g:
        add("no generation scores 0", g["p_det"] == 0 and g["bOPR@1m"] == 0 and g["mOPR@1m"] == 0,
            {k: g[k] for k in ("p_det", "mOPR@1m", "bOPR@1m")})
    u, rp = gen.get("uniform"), gen.get("room_prior")
    if u and rp:
        # "far below": at most half of the room-prior sampler's bOPR@1m at K = N
        add("uniform random stays far below the room-prior sampler on bOPR@1m (uniform <= 0.5 x room_prior at K = N)",
            u["bOPR@1m"] <= 0.5 * rp["bOPR@1m"],
            {"uniform_bOPR@1m": u["bOPR@1m"], "room_prior_bOPR@1m": rp["bOPR@1m"],
             "uniform_bOPR@1m_K1": u["bOPR@1m_K1"], "room_prior_bOPR@1m_K1": rp["bOPR@1m_K1"]})
    a = plan.get(PLAN_SOURCE)
    if a:
        for b in ("uniform", "one_sample"):
            if b not in plan:
                continue
            bt = paired.get(f"{PLAN_SOURCE}_vs_{b}", {})
            ok = (a["p_tgt"] is not None and plan[b]["p_tgt"] is not None
                  and a["p_coll"] is not None and plan[b]["p_coll"] is not None
                  and a["p_tgt"] > plan[b]["p_tgt"] and a["p_coll"] < plan[b]["p_coll"])
            add(f"planning with all N worlds beats {b} on p_tgt and p_coll", ok,
                {PLAN_SOURCE: {k: a[k] for k in ("p_tgt", "p_coll")},
                 b: {k: plan[b][k] for k in ("p_tgt", "p_coll")}, "bootstrap_95": bt})
    return out


# ----------------------------------------------------------------------------- λ sweep (issue 10)
#
# The rule below was fixed (and committed) before any run of the λ sweep was scored; it is not tuned
# on the verdicts it produces.
#
# * The sweep: λ -> source (:data:`LAMBDA_SOURCES`); λ = 0 is ``room_prior`` itself.
# * Per task and source, the metric's per-task value (gen report task entries; the by-sampler plan
#   results for p_tgt / p_coll / p_plan_heldout). Pairs are matched by task id; a task where either value
#   is undefined is left out of that pair.
# * Intervals: percentile cluster bootstrap over contexts (whole contexts resampled, :data:`LAMBDA_RESAMPLES`
#   draws, one set of cluster draws from ``default_rng(LAMBDA_SEED)`` shared by every comparison) of the mean
#   paired difference, signed so that > 0 is *worse* (:data:`LAMBDA_WORSE`: +1 higher is worse, -1 lower is
#   worse). They cover tasks (between-task sampling of contexts), with Bonferroni family-wise levels:
# * valid: the metric's difference λ = 1 minus λ = 0 is significantly worse: the lower end of its interval
#   at level 1 - α/m is > 0, m = the number of metrics of :data:`LAMBDA_WORSE` with a defined difference
#   (Bonferroni over the metrics tested, α = 1 - :data:`LAMBDA_LEVEL`).
# * monotone: for every valid metric, no step λ_i -> λ_{i+1} is significantly *better*: the upper end of the
#   step's interval at level 1 - α/(v·s) is >= 0, v = number of valid metrics, s = number of steps
#   (Bonferroni over every step of every valid metric). The check holds when no step of any valid metric
#   violates; with no valid metric it does not pass: ``holds`` is None and ``status`` says "no valid metric".
# * Metrics of the table without a fixed worse direction are not tested (:data:`LAMBDA_UNTESTED`, with why).

#: λ of the sweep and the registered source scoring it.
LAMBDA_SOURCES = ((0.0, "room_prior"), (0.25, "misspecified_025"), (0.5, "misspecified_050"),
                  (0.75, "misspecified_075"), (1.0, "misspecified_100"))
#: metric -> worse direction (+1: higher is worse, -1: lower is worse); fixed before scoring.
LAMBDA_WORSE = {"mOPR@1m": -1, "bOPR@1m": -1, "energy": +1, "energy_fair": +1, "chamfer": +1, "p_tgt": -1,
                "p_coll": +1}
#: metrics of the λ table not in the validity family, and why.
LAMBDA_UNTESTED = {
    "p_det": "no fixed worse direction (a wrong prior can raise or lower how often the target is present)",
    "p_plan_heldout": "the planner's own success estimate, not a quality score (no fixed worse direction)",
    "D_sem": "a room-level statistic: the gen report has no per-task values, so no paired task difference",
}
LAMBDA_LEVEL = 0.95
LAMBDA_RESAMPLES = 2000
LAMBDA_SEED = 0


def cluster_draws(num_clusters: int, *, num_resamples: int = LAMBDA_RESAMPLES, seed: int = LAMBDA_SEED
                  ) -> np.ndarray:
    """``i64[B C]``: how many times each cluster is drawn in each of B resamples of C clusters with replacement."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, num_clusters, size=(num_resamples, num_clusters))
    w = np.zeros((num_resamples, num_clusters), np.int64)
    np.add.at(w, (np.arange(num_resamples)[:, None], idx), 1)
    return w


def cluster_bootstrap(values, clusters, draws: np.ndarray, level: float) -> dict:
    """Mean of ``values`` (NaN: left out) with its percentile cluster-bootstrap interval at ``level``.

    ``clusters`` i[T] index into the columns of ``draws`` (:func:`cluster_draws`); a resample's mean is
    sum over drawn clusters of their task sums / their task counts (a resample with no defined task is
    dropped)."""
    v = np.asarray(values, np.float64)
    c = np.asarray(clusters, np.int64)
    ok = np.isfinite(v)
    n = int(ok.sum())
    if n == 0:
        return {"value": None, "lo": None, "hi": None, "num_tasks": 0, "level": level, "covers": "tasks"}
    ncl = draws.shape[1]
    s = np.bincount(c[ok], weights=v[ok], minlength=ncl)
    k = np.bincount(c[ok], minlength=ncl).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = (draws @ s) / (draws @ k)
    means = means[np.isfinite(means)]
    a = (1.0 - level) / 2.0
    return {"value": float(v[ok].mean()), "lo": float(np.quantile(means, a)), "hi": float(np.quantile(means, 1 - a)),
            "num_tasks": n, "level": level, "covers": "tasks"}


def _paired(a: dict, b: dict, sign: int, ctx_index: dict) -> tuple[np.ndarray, np.ndarray]:
    """``sign · (b − a)`` over the tasks where both are defined (> 0: b worse), and their cluster indices."""
    tids = [t for t in a if t in b and a[t] is not None and b[t] is not None
            and np.isfinite(a[t]) and np.isfinite(b[t])]
    d = np.array([sign * (b[t] - a[t]) for t in tids], np.float64)
    return d, np.array([ctx_index[t] for t in tids], np.int64)


def lambda_monotone_check(values: dict, contexts: dict, *, level: float = LAMBDA_LEVEL,
                          num_resamples: int = LAMBDA_RESAMPLES, seed: int = LAMBDA_SEED) -> dict:
    """The λ-sweep validity and monotonicity check (rule in the comment block above).

    Args:
      values: ``{metric: {source: {task_id: value or None}}}`` (metrics of :data:`LAMBDA_WORSE` are
        tested; others ignored).
      contexts: ``{task_id: context id}`` (the bootstrap's clusters).

    Returns:
      ``{"check", "holds" (True / False / None), "status", "rule", "valid", "family_size_validity",
      "family_size_monotone", "per_metric": {metric: {"valid", "diff_1_vs_0", "steps": [...],
      "violations"}}, "untested"}``.
    """
    lams = [lam for lam, _ in LAMBDA_SOURCES]
    name = ("every metric named valid (significantly worse at λ = 1 than at λ = 0) is monotone in λ within its "
            "interval (no step λ_i -> λ_i+1 significantly better)")
    rule = ("paired per-task differences, sign so > 0 is worse, percentile cluster bootstrap over contexts "
            f"({num_resamples} resamples); valid: Bonferroni over the metrics tested, lower end at level 1 - α/m > 0; "
            "monotone: Bonferroni over (valid metrics x steps), no step with upper end < 0; "
            f"α = {1 - level:g}")
    ctx_ids = sorted(set(contexts.values()))
    ctx_index = {t: ctx_ids.index(c) for t, c in contexts.items()}
    draws = cluster_draws(max(1, len(ctx_ids)), num_resamples=num_resamples, seed=seed)
    base = {"check": name, "rule": rule, "lambdas": lams, "untested": dict(LAMBDA_UNTESTED)}
    untested = dict(LAMBDA_UNTESTED)
    tested = [m for m in LAMBDA_WORSE if values.get(m)]
    for m in LAMBDA_WORSE:
        if m not in tested:
            untested[m] = "not computed in this run (no source has it, e.g. planning off)"
    base["untested"] = untested
    missing = sorted({src for _, src in LAMBDA_SOURCES for m in tested if src not in values[m]})
    if missing or not tested:
        why = f"sources missing ({', '.join(missing)})" if missing else "no metric computed"
        return {**base, "holds": None, "status": f"not run: {why}", "valid": [],
                "family_size_validity": 0, "family_size_monotone": 0, "per_metric": {},
                "detail": {"status": f"not run: {why}"}}
    srcs = [src for _, src in LAMBDA_SOURCES]
    diffs = {}
    for m, sign in LAMBDA_WORSE.items():
        if m not in tested:
            continue
        d, c = _paired(values[m][srcs[0]], values[m][srcs[-1]], sign, ctx_index)
        if len(d):
            diffs[m] = (d, c)
    fam = len(diffs)
    per, valid = {}, []
    for m in tested:
        if m not in diffs:
            per[m] = {"valid": None, "why": "no task with both λ = 0 and λ = 1 defined"}
            continue
        iv = cluster_bootstrap(*diffs[m], draws, 1.0 - (1.0 - level) / fam)
        iv["covers"] = "family_wise"
        ok = iv["lo"] is not None and iv["lo"] > 0
        per[m] = {"valid": bool(ok), "diff_1_vs_0": iv, "worse": "higher" if LAMBDA_WORSE[m] > 0 else "lower"}
        if ok:
            valid.append(m)
    steps = len(srcs) - 1
    fam_m = len(valid) * steps
    violations = []
    for m in valid:
        sign = LAMBDA_WORSE[m]
        rows = []
        for i in range(steps):
            d, c = _paired(values[m][srcs[i]], values[m][srcs[i + 1]], sign, ctx_index)
            iv = cluster_bootstrap(d, c, draws, 1.0 - (1.0 - level) / fam_m)
            iv["covers"] = "family_wise"
            bad = iv["hi"] is not None and iv["hi"] < 0
            rows.append({"from": lams[i], "to": lams[i + 1], **iv, "significantly_better": bool(bad)})
            if bad:
                violations.append(f"{m}: λ {lams[i]:g} -> {lams[i + 1]:g}")
        per[m]["steps"] = rows
    if not valid:
        holds, status = None, f"no valid metric (none of {fam} tested is significantly worse at λ = 1)"
    elif violations:
        holds, status = False, "not monotone: " + "; ".join(violations)
    else:
        holds, status = True, f"monotone: {len(valid)} valid metric(s), no step significantly better"
    return {**base, "holds": holds, "status": status, "valid": valid, "violations": violations,
            "family_size_validity": fam, "family_size_monotone": fam_m, "correction": "Bonferroni",
            "per_metric": per, "detail": {"status": status, "valid": valid, "violations": violations,
                                          "family_size_validity": fam, "family_size_monotone": fam_m,
                                          "correction": "Bonferroni"}}
