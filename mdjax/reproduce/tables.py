"""Every results table of the paper from ``OUT/results/`` (one function per table).

Usage::

    python experiments/paper_tables.py   # or: python -m mdjax.reproduce.tables --results OUT/results --out OUT/tables

Each ``table_<name>(results) -> (header, rows)`` reads the dict of :func:`mdjax.reproduce.common.load_results`; a table whose
input is missing raises :class:`mdjax.reproduce.common.Missing` and :func:`write_tables` skips it (logged, and listed in
``skipped`` when given). Every table is written as ``<name>.md``, ``<name>.csv`` and ``<name>.tex``
(booktabs float labelled ``tab:<paper label>``). Conventions (undefined ``--``, 3 decimals, τ = 1 m and
the largest K for headline OPR) are in :mod:`mdjax.reproduce.common`.

Aggregation: a group's value is the mean over that group's tasks of the per-task values of the
reports (undefined values skipped), which is how :func:`mdjax.generative.summarise` and
:func:`mdjax.planning.summarize` aggregate over all tasks.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from mdjax.reproduce import common as C


Missing = C.Missing
S = C.Signed


# ----------------------------------------------------------------------------- generative

def _headline(rep: dict) -> tuple[int, int]:
    """(largest-K index, τ = 1 m index) of a gen report."""
    return C.k_index(rep), C.tau_index(rep)


#: Metrics of the main generative table that apply to each method (the paper's dashes): the box
#: baselines place one target-labelled box, so p_det = 1, D_sem and Chamfer are meaningless by construction;
#: no generation has no geometry, so energy and Chamfer are undefined. Other methods print everything.
GEN_APPLICABLE = {
    "no_generation": {"p_det", "mOPR", "bOPR"},
    "uniform": {"mOPR", "bOPR", "energy"},
    "centroid": {"mOPR", "bOPR", "energy"},
    "frontier": {"mOPR", "bOPR", "energy"},
}
GEN_COLUMNS = ("D_sem", "p_det", "mOPR", "bOPR", "chamfer", "energy")


def _gen_row(rep: dict, *, mask: set | None) -> list:
    agg = rep["aggregate"]
    ki, ti = _headline(rep)
    vals = {"D_sem": agg.get("D_sem"), "p_det": agg.get("p_det"), "mOPR": C.grid(agg.get("mOPR"), ki, ti),
            "bOPR": C.grid(agg.get("bOPR"), ki, ti), "chamfer": agg.get("chamfer"), "energy": agg.get("energy")}
    return [C.num(vals[c]) if mask is None or c in mask else None for c in GEN_COLUMNS]


def _uniform_object_prior(results: dict):
    for m in ("room_prior", *results["gen"]):
        v = results["gen"].get(m, {}).get("aggregate", {}).get("D_sem_uniform")
        if v is not None:
            return C.num(v)
    return None


def table_gen_overall(results):
    """tab:gen_overall — Method, D_s, p_det, mOPR@1m, bOPR@1m (largest K), Chamfer, energy."""
    C.need_gen(results, "room_prior")
    header = ["Method", "D_s", "p_d", "mOPR@1m", "bOPR@1m", "CD (m)", "E (m)"]
    rows = [["Unif. obj. prior", _uniform_object_prior(results), None, None, None, None, None]]
    for m in C.GEN_METHODS:
        if m in results["gen"]:
            rows.append([C.GEN_NAMES[m], *_gen_row(results["gen"][m], mask=GEN_APPLICABLE.get(m))])
    return header, rows


def table_gen_all_methods(results):
    """tab:app_full_ablation_details — every gen report, no applicability mask (all reported values)."""
    C.need_gen(results, "room_prior")
    header = ["Method", "N", "D_s", "p_d", "mOPR@1m", "bOPR@1m", "CD (m)", "E (m)"]
    rows = [["Unif. obj. prior", None, _uniform_object_prior(results), None, None, None, None, None]]
    for m in C.ordered(results["gen"], C.GEN_METHODS + C.GEN_EXTRA):
        rep = results["gen"][m]
        n = rep.get("num_samples", rep["aggregate"].get("num_samples"))
        if (rep.get("config") or {}).get("deterministic"):
            n = 1                     # one hypothesis tiled to N copies: the copies are not samples
        rows.append([C.GEN_NAMES.get(m, m), n, *_gen_row(rep, mask=None)])
    return header, rows


#: field -> (group order, printed name of a group)
GROUPINGS = {"room": (C.ROOMS, C.room_name), "object": (C.OBJECTS, C.object_name), "split": (C.SPLITS, C.split_name)}


def _grouped(fn, field: str, first: str, doc: str):
    """The table ``fn(results, field, order, name, first)`` for one grouping (by room, object or split)."""
    order, name = GROUPINGS[field]

    def table(results):
        return fn(results, field, order, name, first)

    table.__doc__ = doc
    return table


def _tasks_by(rep: dict, field: str) -> dict:
    """{value: [task_id, ...]} of a gen report's tasks grouped by ``field`` (room, object or split)."""
    out: dict = {}
    for tid, t in rep["tasks"].items():
        out.setdefault(t.get(field), []).append(tid)
    return out


def _task_bopr(rep: dict | None, tids, ki=None, ti=None):
    """Mean per-task bOPR@1m (largest K) of ``rep`` over ``tids`` (``None`` without the report)."""
    if rep is None:
        return None
    k, t = _headline(rep)
    k = k if ki is None else ki
    t = t if ti is None else ti
    return C.nanmean(C.grid(rep["tasks"][i]["bOPR"], k, t) for i in tids if i in rep["tasks"])


def _task_mean(rep: dict, tids, field: str):
    return C.nanmean(rep["tasks"][i].get(field) for i in tids)


def table_gen_breakdown(results):
    """tab:gen_breakdown — by room and object: n, D_s, p_det, CD, E (Ours) and bOPR@1m of U, C, F, Ours."""
    ours = C.need_gen(results, "room_prior")
    base = {m: results["gen"].get(m) for m in ("uniform", "centroid", "frontier")}
    header = ["Breakdown", "Name", "n", "D_s", "p_d", "CD (m)", "E (m)", "U", "C", "F", "Ours"]
    by_room = ours["aggregate"].get("D_sem_by_room") or {}
    rows = []
    for field, order, label, name in (("room", C.ROOMS, "By scene", C.room_name),
                                      ("object", C.OBJECTS, "By object", C.object_name)):
        groups = _tasks_by(ours, field)
        for g in C.ordered(groups, order):
            tids = groups[g]
            ds = C.num(by_room.get(g)) if field == "room" else None
            rows.append([label, name(g), len(tids), ds, _task_mean(ours, tids, "p_det"),
                         _task_mean(ours, tids, "chamfer"), _task_mean(ours, tids, "energy"),
                         *(_task_bopr(base[m], tids) for m in base), _task_bopr(ours, tids)])
    return header, rows


def table_main_task_averages(results):
    """tab:main_task_averages — by visibility split: n, p_det, CD, E (Ours), bOPR@1m of baselines, Ours, GT."""
    ours = C.need_gen(results, "room_prior")
    groups = _tasks_by(ours, "split")
    if not any(g is not None for g in groups):
        raise Missing("task 'split' in gen/ours.json")
    header = ["Task type", "n", "p_det", "CD (m)", "E (m)", "Uniform", "Centroid", "Frontier", "Ours bOPR@1m", "GT"]
    rows = []
    for g in C.ordered(groups, C.SPLITS):
        tids = groups[g]
        rows.append([C.split_name(g), len(tids), _task_mean(ours, tids, "p_det"), _task_mean(ours, tids, "chamfer"),
                     _task_mean(ours, tids, "energy"),
                     *(_task_bopr(results["gen"].get(m), tids) for m in ("uniform", "centroid", "frontier")),
                     _task_bopr(ours, tids), _task_bopr(results["gen"].get("gt_oracle"), tids)])
    return header, rows


def table_bbox_budget(results):
    """tab:app_bbox_budget_current — bOPR over the K × τ grid for Ours; baselines at their largest K."""
    ours = C.need_gen(results, "room_prior")
    taus = ours["tau"]
    header = ["Method / K", "n"] + [f"OPR@{t:g}m" for t in taus]
    n = ours["aggregate"].get("num_tasks", len(ours["tasks"]))
    rows = [[f"K={k}", n, *(C.num(v) for v in ours["aggregate"]["bOPR"][i])] for i, k in enumerate(ours["K"])]
    for m in ("no_generation", "uniform", "centroid", "frontier", "gt_oracle"):
        rep = results["gen"].get(m)
        if rep is None:
            continue
        ki = C.k_index(rep)
        by_tau = {float(t): C.num(v) for t, v in zip(rep["tau"], rep["aggregate"]["bOPR"][ki])}
        label = C.GEN_NAMES[m] + (f" (K={rep['K'][ki]})" if m == "uniform" else "")
        rows.append([label, rep["aggregate"].get("num_tasks", len(rep["tasks"])),
                     *(by_tau.get(float(t)) for t in taus)])
    return header, rows


def _coverage_row(label, cov, ks):
    return [label, cov["num_tasks"], *(C.num(c) for c in cov["C_K"]), C.num(cov.get("median_first")),
            C.num(cov.get("p90_first")), C.num(cov.get("mean_hits"))]


def _coverage_header(first: str, ks):
    return [first, "n", *(f"C_{k}" for k in ks), "Median first", "P90 first", "Mean hits"]


def table_first_hit_global(results):
    """tab:app_first_hit_global_current — C_K, median / P90 first joint hit, mean hits (Ours)."""
    ours = C.need_gen(results, "room_prior")
    cov = ours["aggregate"].get("coverage")
    if not cov:
        raise Missing("aggregate.coverage in gen/ours.json")
    return _coverage_header("Set", ours["K"]), [_coverage_row("All GT-present instances", cov, ours["K"])]


def _task_hits(t: dict):
    """bool[N] per-sample joint hits of a gen task entry (field ``joint_hit``), or None."""
    h = t.get("joint_hit")
    if h is None:
        return None
    return np.asarray([bool(x) for x in h])


def coverage_of(hits: list, ks) -> dict:
    """First-hit coverage of tasks' per-sample hits, as kernels.coverage.first_hit_coverage defines it.

    Args:
      hits: T bool[N] arrays; ks: budgets (each ≤ N).
    """
    h = np.stack(hits)
    by = np.cumsum(h, axis=1) > 0
    first = np.where(h.any(1), h.argmax(1) + 1, 0)
    f = first[first > 0].astype(float)
    return {"num_tasks": len(hits), "C_K": [float(by[:, k - 1].mean()) for k in ks],
            "median_first": float(np.percentile(f, 50)) if f.size else None,
            "p90_first": float(np.percentile(f, 90)) if f.size else None,
            "mean_hits": float(h.sum(1).mean())}


def _first_hit_by(results, field, order, name, first):
    ours = C.need_gen(results, "room_prior")
    hits = {tid: _task_hits(t) for tid, t in ours["tasks"].items()}
    hits = {k: v for k, v in hits.items() if v is not None}
    if not hits:
        raise Missing("per-task per-sample 'joint_hit' in gen/ours.json tasks")
    groups = _tasks_by(ours, field)
    rows = []
    for g in C.ordered(groups, order):
        tids = [t for t in groups[g] if t in hits]
        if tids:
            rows.append(_coverage_row(name(g), coverage_of([hits[t] for t in tids], ours["K"]), ours["K"]))
    return _coverage_header(first, ours["K"]), rows


table_first_hit_scene = _grouped(_first_hit_by, "room", "Room",
                                 "tab:app_first_hit_scene_current — first-hit coverage by room (needs per-task ``joint_hit``).")
table_first_hit_object = _grouped(_first_hit_by, "object", "Object",
                                  "tab:app_first_hit_object_current — first-hit coverage by object (needs per-task ``joint_hit``).")


def _gap(t: dict) -> float:
    """Best placement distance over all N samples (inf when nothing was detected)."""
    d = [C.num(x) for x in t.get("d") or []]
    d = [x for x in d if x is not None]
    return min(d) if d else float("inf")


def _first_within(t: dict, tau: float) -> int | None:
    """1-based index of the first sample with d ≤ tau (None: none)."""
    for i, x in enumerate(t.get("d") or []):
        x = C.num(x)
        if x is not None and x <= tau:
            return i + 1
    return None


def _bbox_by(results, field, order, name, first):
    ours = C.need_gen(results, "room_prior")
    ki = C.k_index(ours)
    groups = _tasks_by(ours, field)
    if not any(g is not None for g in groups):
        raise Missing(f"task '{field}' in gen/ours.json")
    taus = ours["tau"]
    t_first = taus[C.tau_index(ours, 0.5)]
    header = [first, "n", "Median gap", "P90 gap", *(f"<={t:g}m" for t in taus), f"Median first <={t_first:g}m"]
    rows = []
    for g in C.ordered(groups, order):
        ts = [ours["tasks"][i] for i in groups[g]]
        gaps = np.array([_gap(t) for t in ts])
        firsts = [_first_within(t, t_first) for t in ts]
        rows.append([name(g), len(ts), C.num(np.median(gaps)), C.num(np.quantile(gaps, 0.9)),
                     *(_task_bopr(ours, groups[g], ki, j) for j in range(len(taus))),
                     C.nanmedian(f for f in firsts if f is not None)])
    return header, rows


table_bbox_scene = _grouped(_bbox_by, "room", "Room",
                            "tab:app_bbox_scene_current — best-sample gap and bOPR per τ by room.")
table_bbox_object = _grouped(_bbox_by, "object", "Object",
                             "tab:app_bbox_object_current — best-sample gap and bOPR per τ by object.")
table_bbox_task = _grouped(_bbox_by, "split", "Task type",
                           "tab:app_bbox_task_current — best-sample gap and bOPR per τ by visibility split.")


def _gt_metrics_by(results, field, order, name, first):
    ours = C.need_gen(results, "room_prior")
    groups = _tasks_by(ours, field)
    header = [first, "n", "Partial", "Not in crop", "p_det", "CD (m)", "CD_min (m)"]

    def row(label, tids):
        ts = [ours["tasks"][i] for i in tids]
        return [label, len(ts), sum(t.get("split") == "partially_in_crop" for t in ts),
                sum(t.get("split") == "not_in_crop" for t in ts), C.nanmean(t.get("p_det") for t in ts),
                C.nanmean(t.get("chamfer") for t in ts), C.nanmean(t.get("chamfer_min") for t in ts)]

    rows = [row(name(g), groups[g]) for g in C.ordered(groups, order)]
    rows.append(row("Total", list(ours["tasks"])))
    return header, rows


table_scene_gt_metrics = _grouped(_gt_metrics_by, "room", "Scene",
                                  "tab:app_scene_gt_metrics — by room: n, split counts, p_det, Chamfer, best-sample Chamfer; Total row.")
table_object_gt_metrics = _grouped(_gt_metrics_by, "object", "Object",
                                   "tab:app_object_gt_metrics — by object: n, split counts, p_det, Chamfer, best-sample Chamfer; Total row.")


# ----------------------------------------------------------------------------- planning

def _plan_methods(plan: dict, methods=C.PLAN_METHODS) -> list[str]:
    tasks = plan["tasks"]
    return [m for m in methods if tasks and all(m in t.get("methods", {}) for t in tasks)]


def _plan_mean(tasks, method, field):
    return C.nanmean(C.plan_metric(t, method, field) for t in tasks)


MAIN_FIELDS = (("p_tgt", "p_tgt"), ("p_coll", "p_coll"), ("d_tgt", "d_tgt (m)"), ("d_traj", "d_traj (m)"),
               ("chi_gt", "chi_GT"), ("c_f", "C_f"))
ABLATION_FIELDS = (("p_tgt", "Final tgt."), ("p_coll", "Coll."), ("d_tgt", "d_tgt (m)"), ("chi_gt", "chi_GT"),
                   ("c_f", "C_f"), ("safe_reach", "Safe reach"))


def _plan_means(results, fields):
    plan = C.need_plan(results)
    header = ["Method", *(h for _, h in fields)]
    rows = [[C.PLAN_NAMES[m], *(_plan_mean(plan["tasks"], m, f) for f, _ in fields)] for m in _plan_methods(plan)]
    return header, rows


def table_planning_main(results):
    """tab:planning_main — per method: p_tgt, p_coll, d_tgt, d_traj, chi_GT, C_f (means over tasks)."""
    return _plan_means(results, MAIN_FIELDS)


def table_planning_ablation_overall(results):
    """tab:planning_ablation_overall — per method: reach, collision, d_tgt, chi_GT, C_f, safe reach."""
    return _plan_means(results, ABLATION_FIELDS)


def _paired(results) -> dict:
    plan = C.need_plan(results)
    paired = (plan.get("summary") or {}).get("paired")
    if not paired:
        raise Missing("summary.paired in plan.json")
    return paired


def _comparisons(paired):
    return [(b, paired[f"room_prior_vs_{b}"]) for b in ("uniform", "one_sample") if f"room_prior_vs_{b}" in paired]


def table_planning_paired_counts(results):
    """tab:planning_ablation_paired_counts — Ours vs each baseline, paired task counts (summary.paired)."""
    paired = _paired(results)
    header = ["Comparison", "Lower d_tgt", "Higher chi_GT", "Higher C_f", "Avoid coll.", "New coll.", "Gain tgt.",
              "Lose tgt.", "Gain safe", "Lose safe"]
    rows = []
    for b, p in _comparisons(paired):
        c = p["counts"]
        n = c["num_tasks"]
        rows.append([f"Ours vs. {C.PLAN_NAMES[b]}", f"{c['lower_d_tgt']}/{n}", f"{c['higher_chi']}/{n}",
                     f"{c['higher_c_f']}/{n}", c["avoid_coll"], c["new_coll"], c["gain_tgt"], c["lose_tgt"],
                     c["gain_safe"], c["lose_safe"]])
    return header, rows


#: metric, printed name, better direction (+ higher is better)
BOOT_FIELDS = (("p_tgt", "Final target reach", "+"), ("p_coll", "Collision rate", "-"),
               ("safe_reach", "Safe reach", "+"), ("d_tgt", "d_tgt (m)", "-"), ("d_traj", "d_traj (m)", "-"),
               ("chi_gt", "chi_GT", "+"), ("c_f", "C_f", "+"))


def _signed(x):
    return None if C.num(x) is None else S(x)


def table_planning_paired_bootstrap(results):
    """tab:planning_ablation_paired_bootstrap — mean paired delta (Ours − baseline) with its bootstrap interval."""
    plan = C.need_plan(results)
    paired = _paired(results)
    level = (plan.get("summary") or {}).get("level", 0.95)
    pct = f"{100 * level:g}%"
    header = ["Comparison", "Metric", "Better", "n", "Mean delta", f"{pct} lo", f"{pct} hi"]
    rows = []
    for b, p in _comparisons(paired):
        for f, name, better in BOOT_FIELDS:
            e = p["bootstrap"].get(f)
            if e is None:
                continue
            rows.append([f"Ours - {C.PLAN_NAMES[b]}", name, better, e.get("num_tasks"), _signed(e.get("mean_delta")),
                         _signed(e.get("lo")), _signed(e.get("hi"))])
    return header, rows


def _plan_groups(plan, field):
    out: dict = {}
    for t in plan["tasks"]:
        out.setdefault(t.get(field), []).append(t)
    return out


def _grouped_methods(results, field, order, name, fields, methods=C.PLAN_METHODS, first="Group"):
    plan = C.need_plan(results)
    groups = _plan_groups(plan, field)
    if not any(g is not None for g in groups):
        raise Missing(f"task '{field}' in plan.json")
    ms = _plan_methods(plan, methods)
    header = [first, "Method", *(h for _, h in fields)]
    rows = []
    for g in C.ordered(groups, order):
        ts = groups[g]
        for m in ms:
            rows.append([f"{name(g)} ({len(ts)})", C.PLAN_NAMES[m], *(_plan_mean(ts, m, f) for f, _ in fields)])
    return header, rows


def table_planning_visibility(results):
    """tab:planning_ablation_visibility — replay metrics per method within each visibility split."""
    return _grouped_methods(results, "split", C.SPLITS, C.split_name, ABLATION_FIELDS, first="Visibility split")


GATE_NAMES = {"pass": "VLM pass", "fallback": "GT fallback (gate miss)"}


def table_planning_gate_split(results):
    """tab:planning_ablation_gate_split — per gate group (task ``gate_group``), non-oracle methods."""
    fields = (("p_tgt", "Final tgt."), ("p_coll", "Coll."), ("d_tgt", "d_tgt (m)"), ("c_f", "C_f"),
              ("safe_reach", "Safe reach"))
    return _grouped_methods(results, "gate_group", tuple(GATE_NAMES), lambda g: GATE_NAMES.get(g, str(g)), fields,
                            methods=("uniform", "one_sample", "room_prior"), first="Gate group")


def _delta(ts, field, a="room_prior", b="uniform"):
    """Mean over tasks (both defined) of metric(a) − metric(b)."""
    d = [C.plan_metric(t, a, field) - C.plan_metric(t, b, field) for t in ts
         if C.plan_metric(t, a, field) is not None and C.plan_metric(t, b, field) is not None]
    return S(np.mean(d)) if d else None


def _delta_by(results, field, order, name, first):
    plan = C.need_plan(results)
    if "uniform" not in _plan_methods(plan):
        raise Missing("method 'uniform' in plan.json")
    groups = _plan_groups(plan, field)
    if not any(g is not None for g in groups):
        raise Missing(f"task '{field}' in plan.json")
    fs = ("p_tgt", "p_coll", "d_tgt", "c_f")
    header = [first, "n", "Ours tgt.", "Ours coll.", "Ours d_tgt", "Ours C_f", "Δ tgt.", "Δ coll.", "Δ d_tgt",
              "Δ C_f"]
    rows = [[name(g), len(groups[g]), *(_plan_mean(groups[g], "room_prior", f) for f in fs),
             *(_delta(groups[g], f) for f in fs)] for g in C.ordered(groups, order)]
    return header, rows


table_planning_room_delta = _grouped(_delta_by, "room", "Room",
                                     "tab:planning_ablation_room_delta — Ours by room and its paired delta to Uniform.")
table_planning_object_delta = _grouped(_delta_by, "object", "Object",
                                       "tab:planning_ablation_object_delta — Ours by object and its paired delta to Uniform.")


def table_planning_outcome_transitions(results):
    """tab:planning_ablation_outcome_transitions — baseline category (rows) × Ours category (columns)."""
    paired = _paired(results)
    header = ["Comparison", "Baseline category", "Ours MC", "Ours MS", "Ours RC", "Ours RS"]
    rows = []
    for b, p in _comparisons(paired):
        tr = p["transitions"]
        for lab, row in zip(tr["labels"], tr["table"]):
            rows.append([f"{C.PLAN_NAMES[b]} -> Ours", lab, *(int(x) for x in row)])
    return header, rows


def method_runtime_s(task: dict, method: str) -> dict | None:
    """Seconds of one method on one task: roadmap (shared node sampling + its C-space + edge checks), search, total."""
    rt = task.get("runtime_s") or {}
    m = rt.get(method)
    if m is None or rt.get("roadmap_build") is None:
        return None
    roadmap = float(rt["roadmap_build"]) + float(m.get("occupancy_cspace", 0.0)) + float(m.get("edge_checks", 0.0))
    search = float(m.get("search", 0.0))
    return {"roadmap": roadmap, "search": search, "total": roadmap + search}


def table_runtime(results):
    """tab:runtime — per method, ms: total mean / median, roadmap mean, A* (search) mean."""
    plan = C.need_plan(results)
    header = ["Method", "Total mean (ms)", "Total median (ms)", "Roadmap mean (ms)", "A* mean (ms)"]
    rows = []
    for m in _plan_methods(plan):
        rt = [method_runtime_s(t, m) for t in plan["tasks"]]
        rt = [r for r in rt if r is not None]
        if not rt:
            continue
        ms = {k: np.array([r[k] for r in rt]) * 1e3 for k in ("total", "roadmap", "search")}
        rows.append([C.PLAN_NAMES[m], float(ms["total"].mean()), float(np.median(ms["total"])),
                     float(ms["roadmap"].mean()), float(ms["search"].mean())])
    if not rows:
        raise Missing("task runtime_s in plan.json")
    return header, rows


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _flatten(v, key + "/")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield key, v


def table_runtime_stages(results):
    """Wall-clock seconds per ``mdjax reproduce`` stage (runtime.json, nested keys joined by '/')."""
    rt = results.get("runtime")
    if not rt:
        raise Missing("runtime.json")
    return ["Stage", "Seconds"], [[k, float(v)] for k, v in _flatten(rt)]


# ----------------------------------------------------------------------------- by sampler, λ sweep

def _ci(d: dict | None, *, optimistic: bool = False) -> str | None:
    """``value [lo, hi]`` of an interval dict (3 decimals), ``value`` alone without bounds, None undefined."""
    if not d or C.num(d.get("value")) is None:
        return None
    v = f"{d['value']:.3f}"
    if C.num(d.get("lo")) is not None and C.num(d.get("hi")) is not None and not optimistic:
        v += f" [{d['lo']:.3f}, {d['hi']:.3f}]"
    return v


def table_planning_by_sampler(results):
    """Every sampler planned on with its own worlds (:func:`mdjax.reproduce.merge.merge_plans_by_sampler`):
    path found, in-sample p_plan (optimistic, no interval), held-out p_plan and GT-replay p_tgt / p_coll over
    all tasks and over the tasks with a path, each with its 95 % cluster-bootstrap interval over contexts."""
    pbs = C.need_plan_by_sampler(results)["sources"]
    header = ["Source", "N", "Tasks", "Path found", "p_plan in-sample (optimistic)", "p_plan held-out",
              "p_tgt", "p_coll", "Tasks w/ path", "p_tgt (w/ path)", "p_coll (w/ path)"]
    rows = []
    for src in C.ordered(pbs, tuple(dict.fromkeys(("room_prior",) + C.GEN_METHODS + C.GEN_EXTRA))):
        sm = pbs[src]["summary"]
        ti, wp = sm["task_intervals"]["ours"], sm["means_with_path"]["ours"]
        h = (sm.get("p_plan_heldout") or {}).get("ours")
        rows.append([C.GEN_NAMES.get(src, src), pbs[src].get("num_worlds"), sm["num_tasks"],
                     _ci(ti["path_found"]), _ci(ti["p_plan_in_sample"], optimistic=True),
                     None if h is None else _ci(h["mean"]), _ci(ti["p_tgt"]), _ci(ti["p_coll"]), wp["num_tasks"],
                     _ci(wp["p_tgt"]), _ci(wp["p_coll"])])
    return header, rows


def lambda_sweep(results) -> list[dict]:
    """Per λ of :data:`mdjax.reproduce.checks.LAMBDA_SOURCES` whose gen report exists: each metric of
    :data:`mdjax.reproduce.common.LAMBDA_METRICS` as a mean over tasks with its 95 % percentile cluster
    bootstrap over contexts (:func:`mdjax.reproduce.checks.cluster_bootstrap`, covers tasks), and D_sem with
    the gen report's own task interval (a room-level statistic)."""
    import importlib

    CK = importlib.import_module("mdjax.reproduce.checks")
    srcs = [(lam, s) for lam, s in CK.LAMBDA_SOURCES if s in results["gen"]]
    if len(srcs) < 2:
        raise Missing("gen reports of the λ sweep (room_prior, misspecified_025 ... misspecified_100)")
    vals, ctx = C.lambda_values(results, [s for _, s in srcs])
    ids = sorted(set(ctx.values()))
    draws = CK.cluster_draws(max(1, len(ids)), num_resamples=CK.LAMBDA_RESAMPLES, seed=CK.LAMBDA_SEED)
    out = []
    for lam, s in srcs:
        row = {"lambda": lam, "source": s}
        for m in C.LAMBDA_METRICS:
            col = vals[m].get(s)
            if col is None:
                row[m] = None
                continue
            tids = list(col)
            v = np.array([np.nan if col[t] is None else col[t] for t in tids], np.float64)
            row[m] = CK.cluster_bootstrap(v, [ids.index(ctx[t]) for t in tids], draws, CK.LAMBDA_LEVEL)
        iv = ((results["gen"][s]["aggregate"].get("intervals") or {}).get("D_sem") or {}).get("tasks") or {}
        dv = results["gen"][s]["aggregate"].get("D_sem")
        row["D_sem"] = None if dv is None else {"value": dv, "lo": iv.get("lo"), "hi": iv.get("hi"),
                                                "covers": "tasks"}
        out.append(row)
    return out


LAMBDA_COLUMNS = (("p_det", "p_det"), ("mOPR@1m", "mOPR@1m"), ("bOPR@1m", "bOPR@1m"), ("energy", "E (V, m)"),
                  ("energy_fair", "E (U, m)"), ("chamfer", "CD (m)"), ("D_sem", "D_s"),
                  ("p_plan_heldout", "p_plan held-out"), ("p_tgt", "p_tgt"), ("p_coll", "p_coll"))


def table_lambda_sweep(results):
    """The λ sweep (λ = 0: room_prior; misspecified_025 ... misspecified_100): mean over tasks [95 % cluster
    bootstrap over contexts] of each metric; OPR at K = N, τ = 1 m; planning from each source's own worlds."""
    rows = [[f"{r['lambda']:g}", C.GEN_NAMES.get(r["source"], r["source"]), *(_ci(r[m]) for m, _ in LAMBDA_COLUMNS)]
            for r in lambda_sweep(results)]
    return ["λ", "Source", *(h for _, h in LAMBDA_COLUMNS)], rows


# ----------------------------------------------------------------------------- registry

#: name (file stem), function, paper label, caption, first column is a group
TABLES = (
    ("gen_overall", table_gen_overall, "tab:gen_overall",
     "Generative priors (OPR at 1 m and the largest K). Dashes: undefined or not applicable.", False),
    ("gen_all_methods", table_gen_all_methods, "tab:app_full_ablation_details",
     "All generative reports, every value as reported (no applicability mask).", False),
    ("gen_breakdown", table_gen_breakdown, "tab:gen_breakdown",
     "Generative breakdown by room and object; last four columns bOPR@1m of Uniform, Centroid, Frontier, Ours.",
     True),
    ("main_task_averages", table_main_task_averages, "tab:main_task_averages",
     "Averages by task type (visibility split); OPR columns are bOPR@1m at the largest K.", False),
    ("app_bbox_budget", table_bbox_budget, "tab:app_bbox_budget_current",
     "Best-of-K OPR over the K x tau grid (Ours); baselines at their largest K.", False),
    ("app_first_hit_global", table_first_hit_global, "tab:app_first_hit_global_current",
     "Planner-facing first-hit coverage (joint hits) of Ours.", False),
    ("app_first_hit_scene", table_first_hit_scene, "tab:app_first_hit_scene_current",
     "First-hit coverage by room.", False),
    ("app_first_hit_object", table_first_hit_object, "tab:app_first_hit_object_current",
     "First-hit coverage by object.", False),
    ("app_bbox_scene", table_bbox_scene, "tab:app_bbox_scene_current",
     "Object-box gap (best sample, m) and hit rate by room.", False),
    ("app_bbox_object", table_bbox_object, "tab:app_bbox_object_current",
     "Object-box gap (best sample, m) and hit rate by object.", False),
    ("app_bbox_task", table_bbox_task, "tab:app_bbox_task_current",
     "Object-box gap (best sample, m) and hit rate by task type.", False),
    ("app_scene_gt_metrics", table_scene_gt_metrics, "tab:app_scene_gt_metrics", "3D scores by room.", False),
    ("app_object_gt_metrics", table_object_gt_metrics, "tab:app_object_gt_metrics", "3D scores by object.", False),
    ("planning_main", table_planning_main, "tab:planning_main", "Planning evaluation (GT replay).", False),
    ("planning_ablation_overall", table_planning_ablation_overall, "tab:planning_ablation_overall",
     "Planning replay summary; safe reach = final target reach without a GT collision.", False),
    ("planning_ablation_paired_counts", table_planning_paired_counts, "tab:planning_ablation_paired_counts",
     "Paired task counts, Ours vs each non-oracle baseline.", False),
    ("planning_ablation_paired_bootstrap", table_planning_paired_bootstrap, "tab:planning_ablation_paired_bootstrap",
     "Paired mean deltas (Ours - baseline) with task-level bootstrap intervals.", True),
    ("planning_ablation_visibility", table_planning_visibility, "tab:planning_ablation_visibility",
     "Planning replay split by target visibility in the doorway crop.", True),
    ("planning_ablation_room_delta", table_planning_room_delta, "tab:planning_ablation_room_delta",
     "Room-level planning: Ours and Ours - Uniform (paired).", False),
    ("planning_ablation_object_delta", table_planning_object_delta, "tab:planning_ablation_object_delta",
     "Object-level planning: Ours and Ours - Uniform (paired).", False),
    ("planning_ablation_gate_split", table_planning_gate_split, "tab:planning_ablation_gate_split",
     "Planning replay split by gate outcome.", True),
    ("planning_ablation_outcome_transitions", table_planning_outcome_transitions,
     "tab:planning_ablation_outcome_transitions",
     "Outcome transitions (MC miss+collision, MS miss+safe, RC reach+collision, RS reach+safe).", True),
    ("planning_by_sampler", table_planning_by_sampler, "tab:planning_by_sampler",
     "Planning with every sampler's own worlds (the deployed pipeline: that sampler's all-worlds prior, roadmap "
     "built on its own worlds' floors; box/fill/GT baselines get the visible cloud fused). Room prior = the "
     "main table's row. p_plan in-sample is optimistic (the path maximises it), no interval. Brackets: 95 % "
     "percentile cluster bootstrap over contexts (covers tasks). Held-out p_plan undefined (--) for a "
     "deterministic source (one world, no split). 'w/ path': over the tasks where that source found a path.",
     False),
    ("lambda_sweep", table_lambda_sweep, "tab:lambda_sweep",
     "Controlled prior misspecification: the room prior mixed with a wrong prior at weight λ. Mean over tasks, "
     "brackets: 95 % percentile cluster bootstrap over contexts (covers tasks; D_s: the gen report's task "
     "interval). OPR at K = N, τ = 1 m; E (V): the paper's V-statistic, E (U): the unbiased U-statistic; "
     "planning: each source's own all-worlds plan, GT replay.", False),
    ("runtime", table_runtime, "tab:runtime", "Planning runtime per task (ms).", False),
    ("runtime_stages", table_runtime_stages, "tab:runtime_stages", "Reproduce stages, wall-clock seconds.", False),
)


def write_tables(results_dir, out_dir, *, skipped: list | None = None, only=None) -> list[Path]:
    """Writes every table whose inputs exist; returns the written paths (.md, .csv, .tex per table).

    Args:
      results_dir: ``OUT/results``.
      out_dir: ``OUT/tables`` (created).
      skipped: if given, gets ``(name, reason)`` for each table skipped for a missing input.
      only: optional names (file stems) to write.
    """
    results = C.load_results(results_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    items = {name: (fn, label, cap, group) for name, fn, label, cap, group in TABLES
             if only is None or name in only}
    paths = []
    for name, (header, rows) in C.run_items([(n, (lambda f=v[0]: f(results))) for n, v in items.items()], skipped):
        _, label, cap, group = items[name]
        if not rows:
            C.LOG.info("skipped %s: no rows", name)
            if skipped is not None:
                skipped.append((name, "no rows"))
            continue
        paths += C.write_table(out_dir, name, header, rows, caption=cap, label=label, group=group)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, help="OUT/results directory")
    ap.add_argument("--out", required=True, help="output directory for the tables")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    skipped: list = []
    paths = write_tables(args.results, args.out, skipped=skipped)
    print(f"wrote {len(paths)} files to {args.out}; skipped: {', '.join(n for n, _ in skipped) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
