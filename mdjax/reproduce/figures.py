"""Every results figure of the paper from ``OUT/results/`` and ``OUT/bench/`` (one function per figure).

Usage::

    python experiments/paper_figures.py   # or: python -m mdjax.reproduce.figures --results OUT/results --bench OUT/bench --out OUT/figures

Each ``fig_<name>(results, bench_dir) -> matplotlib.figure.Figure`` draws one figure; a missing input raises
:class:`mdjax.reproduce.common.Missing` and :func:`write_figures` skips that figure (logged; listed in ``skipped``).
Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no global backend
switch) and written as PNG (``formats`` adds e.g. PDF). The gate heat maps and the γ sweep are drawn by
:mod:`mdjax.synthdoor.gate` into ``results/gate/``.

Headline OPR is bOPR at τ = 1 m (see :mod:`mdjax.reproduce.common`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from mdjax.reproduce import common as C

Missing = C.Missing

STYLE = {"room_prior": {"color": "C3", "lw": 2.2, "marker": "o"}, "uniform": {"color": "C0", "marker": "s"},
         "centroid": {"color": "C2", "marker": "^"}, "frontier": {"color": "C4", "marker": "v"},
         "no_generation": {"color": "0.4", "marker": "x"}, "gt_oracle": {"color": "k", "ls": "--"},
         "noisy_oracle": {"color": "C5", "marker": "d"}, "perception": {"color": "C1", "marker": "P"},
         "continuation": {"color": "C6", "marker": "h"}, "object_everywhere": {"color": "C7", "marker": "*"},
         "everything_everywhere": {"color": "C8", "marker": "X"},
         **{f"misspecified_{k:03d}": {"color": str(0.25 + 0.5 * k / 100), "ls": ":", "marker": "."}
            for k in (25, 50, 75, 100)}}
PLAN_STYLE = {"room_prior": {"color": "C3", "lw": 2.4, "zorder": 6}, "uniform": {"color": "C0", "lw": 1.2, "ls": "--"},
              "one_sample": {"color": "C2", "lw": 1.2, "ls": ":"}, "gt_oracle": {"color": "k", "lw": 1.2, "ls": "-."}}
#: room of a room-type heat map (qualitative plots): target-support density
HEAT_BINS = 0.1  # m


def _figure(w=5.0, h=3.4, **kw) -> Figure:
    fig = Figure(figsize=(w, h), layout="constrained", **kw)
    FigureCanvasAgg(fig)
    return fig


def _k_axis(ax, ks):
    ax.set_xscale("log", base=2)
    ax.set_xticks(ks)
    ax.set_xticklabels([str(k) for k in ks])
    ax.set_xlabel("samples K")


def _arr(x):
    return np.array([np.nan if v is None else float(v) for v in x], float)


# ----------------------------------------------------------------------------- budget curves

def fig_opr_budget_thresholds(results, bench_dir=None) -> Figure:
    """fig:app_opr_budget_thresholds — Ours bOPR vs K, one curve per τ (mOPR dotted)."""
    ours = C.need_gen(results, "room_prior")
    ks, taus = ours["K"], ours["tau"]
    b = np.array(ours["aggregate"]["bOPR"], float)
    m = np.array(ours["aggregate"]["mOPR"], float)
    fig = _figure()
    ax = fig.add_subplot()
    for j, t in enumerate(taus):
        line, = ax.plot(ks, b[:, j], marker="o", label=f"best OPR@{t:g} m")
        ax.plot(ks, m[:, j], ls=":", color=line.get_color(), label=f"mean OPR@{t:g} m")
    _k_axis(ax, ks)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("OPR")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Ours: OPR vs sample budget", fontsize=9)
    return fig


def fig_opr_budget_baselines(results, bench_dir=None) -> Figure:
    """fig:app_opr_budget_baselines — bOPR@1m vs K of Ours and every baseline report."""
    C.need_gen(results, "room_prior")
    fig = _figure()
    ax = fig.add_subplot()
    ks_all = set()
    for mth in C.ordered(results["gen"], C.GEN_METHODS + C.GEN_EXTRA):
        rep = results["gen"][mth]
        ti = C.tau_index(rep)
        y = _arr(row[ti] for row in rep["aggregate"]["bOPR"])
        ax.plot(rep["K"], y, label=C.GEN_NAMES.get(mth, mth), **STYLE.get(mth, {}))
        ks_all |= set(rep["K"])
    _k_axis(ax, sorted(ks_all))
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("best OPR@1m")
    ax.legend(fontsize=7)
    return fig


def best_distance_by_k(rep: dict, stat: str = "median") -> np.ndarray:
    """f64[K]: median (or mean) over tasks of ``min_{i<=K} d_i``, tasks without a detection among the first K
    left out, from the per-task ``d``. (The report's ``aggregate.best_distance_by_K`` takes ``np.median`` over
    an array holding NaN for those tasks, so it is null whenever one task has none.)"""
    reduce = {"median": np.median, "mean": np.mean}[stat]
    d = np.stack([_arr(t["d"]) for t in rep["tasks"].values()])  # [T N]; NaN = no detection
    d = np.where(np.isnan(d), np.inf, d)
    best = np.minimum.accumulate(d, axis=1)
    out = []
    for k in rep["K"]:
        b = best[:, k - 1]
        out.append(float(reduce(b[np.isfinite(b)])) if np.isfinite(b).any() else np.nan)
    return np.array(out)


def fig_distance_budget_curve(results, bench_dir=None) -> Figure:
    """fig:app_distance_budget_curve — median and mean over tasks of the best-of-K placement distance
    (:func:`best_distance_by_k`) vs K; the median is often 0 (boxes touching), so the mean is shown too."""
    C.need_gen(results, "room_prior")
    fig = _figure(8.0, 3.2)
    axes = fig.subplots(1, 2)
    ks_all = set()
    for ax, stat in zip(axes, ("median", "mean")):
        for mth in C.ordered(results["gen"], C.GEN_METHODS + C.GEN_EXTRA):
            rep = results["gen"][mth]
            y = best_distance_by_k(rep, stat)
            if np.isfinite(y).any():
                ax.plot(rep["K"], y, label=C.GEN_NAMES.get(mth, mth), **STYLE.get(mth, {}))
                ks_all |= set(rep["K"])
        ax.set_ylabel(f"{stat} best-of-K distance (m)")
        ax.set_ylim(bottom=0)
    for ax in axes:
        _k_axis(ax, sorted(ks_all))
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside right upper", fontsize=7)
    return fig


def fig_semantic_kl_by_room(results, bench_dir=None) -> Figure:
    """fig:app_semantic_kl_by_room — per-room D_sem of each report that has it; dashed: uniform object prior."""
    C.need_gen(results, "room_prior")
    reps = [(m, results["gen"][m]["aggregate"]["D_sem_by_room"])
            for m in C.ordered(results["gen"], ("room_prior", "gt_oracle") + C.GEN_EXTRA)
            if m in ("room_prior", "gt_oracle") + C.GEN_EXTRA and results["gen"][m]["aggregate"].get("D_sem_by_room")]
    if not reps:
        raise Missing("aggregate.D_sem_by_room in gen/ours.json")
    rooms = C.ordered({r for _, d in reps for r, v in d.items() if v is not None}, C.ROOMS)
    fig = _figure()
    ax = fig.add_subplot()
    w = 0.8 / len(reps)
    x = np.arange(len(rooms))
    for i, (m, d) in enumerate(reps):
        ax.bar(x + (i - (len(reps) - 1) / 2) * w, _arr(d.get(r) for r in rooms), w, label=C.GEN_NAMES.get(m, m),
               color=STYLE.get(m, {}).get("color"))
    du = C.num(results["gen"]["room_prior"]["aggregate"].get("D_sem_uniform"))
    if du is not None:
        ax.axhline(du, color="0.5", ls="--", lw=1, label="uniform object prior (all rooms)")
    ax.set_xticks(x)
    ax.set_xticklabels([C.room_name(r) for r in rooms], fontsize=8)
    ax.set_ylabel("semantic KL (lower is better)")
    ax.legend(fontsize=7)
    return fig


def _group_bopr(rep, field, order, name):
    """{group name: f32[K] mean per-task bOPR@1m}, with the group sizes."""
    ti = C.tau_index(rep)
    groups: dict = {}
    for t in rep["tasks"].values():
        groups.setdefault(t.get(field), []).append(_arr(row[ti] for row in t["bOPR"]))
    if not any(g is not None for g in groups):
        raise Missing(f"task '{field}' in gen/ours.json")
    return [(name(g), len(groups[g]), np.nanmean(np.stack(groups[g]), 0)) for g in C.ordered(groups, order)]


def _budget_lines(results, field, order, name, title) -> Figure:
    ours = C.need_gen(results, "room_prior")
    fig = _figure()
    ax = fig.add_subplot()
    for g, n, y in _group_bopr(ours, field, order, name):
        ax.plot(ours["K"], y, marker="o", label=f"{g} (n={n})")
    _k_axis(ax, ours["K"])
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("best OPR@1m")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return fig


def fig_opr_budget_by_scene(results, bench_dir=None) -> Figure:
    """fig:app_opr_budget_by_scene — bOPR@1m vs K per target room."""
    return _budget_lines(results, "room", C.ROOMS, C.room_name, "Ours by target room")


def fig_opr_budget_by_task(results, bench_dir=None) -> Figure:
    """fig:app_opr_budget_by_task — bOPR@1m vs K per visibility split."""
    return _budget_lines(results, "split", C.SPLITS, C.split_name, "Ours by task type")


def fig_opr_budget_by_object(results, bench_dir=None) -> Figure:
    """fig:app_opr_budget_by_object — heat map, objects (rows) × K (columns), bOPR@1m."""
    ours = C.need_gen(results, "room_prior")
    rows = _group_bopr(ours, "object", C.OBJECTS, C.object_name)
    z = np.stack([y for _, _, y in rows])
    fig = _figure(5.5, 0.35 * len(rows) + 1.2)
    ax = fig.add_subplot()
    im = ax.imshow(z, vmin=0, vmax=1, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(ours["K"])))
    ax.set_xticklabels([str(k) for k in ours["K"]])
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([f"{g} ({n})" for g, n, _ in rows], fontsize=8)
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            if np.isfinite(z[i, j]):
                ax.text(j, i, f"{z[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="w" if z[i, j] < 0.6 else "k")
    ax.set_xlabel("samples K")
    fig.colorbar(im, ax=ax, label="best OPR@1m")
    return fig


# ----------------------------------------------------------------------------- qualitative

def _qual_files(results) -> dict:
    q = Path(results["dir"]) / "qualitative"
    files = {p.stem: p for p in sorted(q.glob("*.npz"))} if q.is_dir() else {}
    if not files:
        raise Missing("qualitative/*.npz")
    return files


def pick_plan_tasks(plan_tasks: list, available, k: int = 4) -> list[str]:
    """Representative tasks: up to ⌈k/2⌉ where Ours reached the target (closest first), then the rest
    by largest d_tgt (failures), among tasks with a qualitative file; ties by task id."""
    by_id = {t["task_id"]: t for t in plan_tasks if t["task_id"] in set(available)}
    d = {i: C.plan_metric(t, "room_prior", "d_tgt") for i, t in by_id.items()}
    reach = sorted((i for i, t in by_id.items() if (C.plan_metric(t, "room_prior", "p_tgt") or 0) > 0.5),
                   key=lambda i: (d[i] if d[i] is not None else np.inf, i))
    miss = sorted((i for i in by_id if i not in reach), key=lambda i: (-(d[i] or 0.0), i))
    pick = reach[: (k + 1) // 2]
    pick += miss[: k - len(pick)]
    pick += [i for i in reach if i not in pick][: k - len(pick)]
    return pick


def draw_plan(ax, q: dict, task: dict | None, *, radius: float = 1.0):
    """One qualitative panel: target-support heat map, search / hidden polygon, GT footprint, the radius
    circle around the GT centre, start pose and each method's 2D path.

    Args:
      q: arrays of qualitative/<task_id>.npz: target_xy f32[P 2], gt_box f32[6], polygon f32[V 2],
        hidden_polygon f32[H 2], start f32[3].
      task: the plan.json task (paths from ``methods[m]["poses"]``) or None.
    """
    poly = np.asarray(q["polygon"], float).reshape(-1, 2)
    lo, hi = poly.min(0), poly.max(0)
    xy = np.asarray(q["target_xy"], float).reshape(-1, 2)
    if xy.size:
        nx = max(int(np.ceil((hi[0] - lo[0]) / HEAT_BINS)), 1)
        ny = max(int(np.ceil((hi[1] - lo[1]) / HEAT_BINS)), 1)
        h, xe, ye = np.histogram2d(xy[:, 0], xy[:, 1], bins=(nx, ny), range=[[lo[0], hi[0]], [lo[1], hi[1]]])
        h = h / max(h.max(), 1)
        ax.imshow(np.ma.masked_equal(h.T, 0), origin="lower", extent=(xe[0], xe[-1], ye[0], ye[-1]), cmap="magma_r",
                  vmin=0, vmax=1, alpha=0.85, zorder=1, interpolation="nearest")
    ax.add_patch(Polygon(poly, closed=True, fill=False, ec="0.3", lw=1.0, zorder=2, label="search polygon"))
    hp = np.asarray(q.get("hidden_polygon", np.zeros((0, 2))), float).reshape(-1, 2)
    if len(hp) >= 3:
        ax.add_patch(Polygon(hp, closed=True, fill=True, fc="0.8", ec="none", alpha=0.5, zorder=0,
                             label="hidden part"))
    b = np.asarray(q["gt_box"], float)
    ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], fill=False, ec="g", lw=1.8, zorder=4,
                           label="GT footprint"))
    c = 0.5 * (b[:2] + b[3:5])
    ax.add_patch(Circle(c, radius, fill=False, ec="g", ls="--", lw=1.0, zorder=4, label=f"{radius:g} m"))
    st = np.asarray(q["start"], float)
    ax.plot(st[0], st[1], marker="*", color="b", ms=10, zorder=7, ls="none", label="start")
    ax.arrow(st[0], st[1], 0.3 * np.cos(st[2]), 0.3 * np.sin(st[2]), width=0.02, color="b", zorder=7)
    pts = [poly, b[None, :2], b[None, 3:5], st[None, :2]]
    for m, meth in ((task or {}).get("methods") or {}).items():
        p = np.asarray(meth.get("poses") or [], float).reshape(-1, 3)
        if len(p):
            ax.plot(p[:, 0], p[:, 1], label=C.PLAN_NAMES.get(m, m), **PLAN_STYLE.get(m, {}))
            pts.append(p[:, :2])
    allp = np.concatenate(pts)
    pad = 0.3
    ax.set_xlim(allp[:, 0].min() - pad, allp[:, 0].max() + pad)
    ax.set_ylim(allp[:, 1].min() - pad, allp[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def _plan_title(tid, task):
    if task is None:
        return tid
    d = C.plan_metric(task, "room_prior", "d_tgt")
    reach = (C.plan_metric(task, "room_prior", "p_tgt") or 0) > 0.5
    coll = (C.plan_metric(task, "room_prior", "p_coll") or 0) > 0.5
    ds = "--" if d is None else f"{d:.2f} m"
    return f"{tid}\nOurs: {'reach' if reach else 'miss'}, {'collision' if coll else 'safe'}, d_tgt {ds}"


def _load_q(path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def fig_plans(results, bench_dir=None, *, k: int = 4) -> Figure:
    """fig:plans — qualitative plans of up to ``k`` tasks (see :func:`pick_plan_tasks`)."""
    files = _qual_files(results)
    plan = results.get("plan") or {"tasks": []}
    tasks = {t["task_id"]: t for t in plan.get("tasks", [])}
    ids = pick_plan_tasks(plan.get("tasks", []), files, k) if tasks else sorted(files)[:k]
    ids = ids or sorted(files)[:k]
    cols = min(len(ids), 2)
    rows = -(-len(ids) // cols)
    fig = _figure(4.2 * cols, 3.9 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, tid in zip(axes.flat, ids):
        draw_plan(ax, _load_q(files[tid]), tasks.get(tid))
        ax.set_title(_plan_title(tid, tasks.get(tid)), fontsize=7)
    for ax in list(axes.flat)[len(ids):]:
        ax.set_axis_off()
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=5, fontsize=7)
    return fig


def fig_plan_calibration(results, bench_dir=None, *, num_bins: int = 5) -> Figure:
    """Held-out p_plan (predicted) vs the same path's GT replay (observed p_tgt and safe reach), binned
    over tasks (:func:`mdjax.planning.calibration`); marker area ∝ tasks per bin; no intervals (bins
    are selected subsets of tasks)."""
    from mdjax.planning import calibration

    plan = results.get("plan") or {}
    tasks = plan.get("tasks") or []
    cal = {o: calibration(tasks, method="room_prior", num_bins=num_bins, outcome=o) for o in ("p_tgt", "safe_reach")}
    if not cal["p_tgt"]["num_tasks"]:
        raise Missing("methods.room_prior.p_plan_heldout in plan.json")
    fig = _figure(4.2, 3.8)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls=":", label="calibrated")
    for (o, c), color in zip(cal.items(), ("C3", "C0")):
        rows = [b for b in c["bins"] if b["num_tasks"]]
        x = [b["mean_p_plan_heldout"] for b in rows]
        y = [b[f"mean_replayed_{o}"] for b in rows]
        ax.plot(x, y, color=color, lw=1.0)
        ax.scatter(x, y, s=[12 + 4 * b["num_tasks"] for b in rows], color=color, label=f"replayed {o}", zorder=3)
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("held-out p_plan (room prior, binned)")
    ax.set_ylabel("GT replay of the held-out path")
    ax.set_title(f"p_plan calibration ({cal['p_tgt']['num_tasks']} tasks)", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def fig_doorway_views(results, bench_dir, *, k: int = 4) -> Figure:
    """Rendered doorway views (bench/images/<ctx>.npz rgb) with their crop rectangles
    (bench/contexts.jsonl ``crop`` [x0, y0, x1, y1], pixels); the first ``k`` contexts by id."""
    if bench_dir is None:
        raise Missing("bench directory")
    bench = Path(bench_dir)
    cpath = bench / "contexts.jsonl"
    if not cpath.is_file():
        raise Missing("bench/contexts.jsonl")
    ctxs = [json.loads(s) for s in cpath.read_text().splitlines() if s.strip()]
    ctxs = [c for c in sorted(ctxs, key=lambda c: c["context"]) if (bench / "images" / f"{c['context']}.npz").is_file()]
    if not ctxs:
        raise Missing("bench/images/*.npz")
    ctxs = ctxs[:k]
    cols = min(len(ctxs), 2)
    rows = -(-len(ctxs) // cols)
    fig = _figure(4.0 * cols, 3.3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, c in zip(axes.flat, ctxs):
        with np.load(bench / "images" / f"{c['context']}.npz") as z:
            rgb = z["rgb"]
        ax.imshow(rgb)
        crop = c.get("crop")
        if crop is not None:
            x0, y0, x1, y1 = (float(v) for v in crop)
            ax.add_patch(Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, ec="yellow", lw=2))
        ax.set_title(f"{c['context']}: {C.room_name(c.get('room', ''))}, hidden {c.get('side', '?')}", fontsize=8)
        ax.set_axis_off()
    for ax in list(axes.flat)[len(ctxs):]:
        ax.set_axis_off()
    return fig


# ----------------------------------------------------------------------------- registry

def fig_lambda_sweep(results, bench_dir=None) -> Figure:
    """Each metric of the λ sweep (:func:`mdjax.reproduce.tables.lambda_sweep`) against λ: mean over tasks with
    its 95 % percentile cluster-bootstrap interval over contexts (covers tasks)."""
    from mdjax.reproduce.tables import LAMBDA_COLUMNS, lambda_sweep

    rows = lambda_sweep(results)
    cols = [(m, h) for m, h in LAMBDA_COLUMNS if any(r[m] is not None and C.num(r[m].get("value")) is not None
                                                      for r in rows)]
    if not cols:
        raise Missing("metric values of the λ sweep")
    nc = 5
    nr = (len(cols) + nc - 1) // nc
    fig = _figure(2.6 * nc, 2.2 * nr)
    axes = np.atleast_1d(fig.subplots(nr, nc)).ravel()
    for ax, (m, h) in zip(axes, cols):
        lam = np.array([r["lambda"] for r in rows], float)
        v = _arr(None if r[m] is None else r[m].get("value") for r in rows)
        lo = _arr(None if r[m] is None else r[m].get("lo") for r in rows)
        hi = _arr(None if r[m] is None else r[m].get("hi") for r in rows)
        # the interval drawn as it is (a percentile interval of a non-linear statistic such as D_sem need
        # not contain the point estimate, so no symmetric error bars)
        ok = np.isfinite(lo) & np.isfinite(hi)
        ax.vlines(lam[ok], lo[ok], hi[ok], color="C3", lw=1.2)
        ax.plot(lam, v, marker="o", color="C3", lw=1.4)
        ax.set_title(h, fontsize=9)
        ax.set_xticks(lam)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[len(cols):]:
        ax.set_visible(False)
    for ax in axes[max(0, len(cols) - nc):len(cols)]:
        ax.set_xlabel("λ (misspecification weight)", fontsize=8)
    fig.suptitle("λ sweep: mean over tasks, 95 % cluster bootstrap over contexts", fontsize=9)
    return fig


FIGURES = (
    ("app_opr_budget_thresholds", fig_opr_budget_thresholds),
    ("app_opr_budget_baselines", fig_opr_budget_baselines),
    ("app_distance_budget_curve", fig_distance_budget_curve),
    ("app_semantic_kl_by_room", fig_semantic_kl_by_room),
    ("app_opr_budget_by_scene", fig_opr_budget_by_scene),
    ("app_opr_budget_by_object", fig_opr_budget_by_object),
    ("app_opr_budget_by_task", fig_opr_budget_by_task),
    ("plans", fig_plans),
    ("plan_calibration", fig_plan_calibration),
    ("doorway_views", fig_doorway_views),
    ("lambda_sweep", fig_lambda_sweep),
)


def save_figure(fig: Figure, path: Path, *, dpi: int = 150) -> Path:
    """Atomic ``savefig`` (format from the suffix)."""
    from mdjax.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip("."))
    return path


def write_figures(results_dir, bench_dir, out_dir, *, skipped: list | None = None, formats=("png",),
                  only=None, dpi: int = 150) -> list[Path]:
    """Draws every figure whose inputs exist; returns the written paths.

    Args:
      results_dir: ``OUT/results``; bench_dir: ``OUT/bench`` (None: the doorway views are skipped).
      out_dir: ``OUT/figures`` (created).
      skipped: if given, gets ``(name, reason)`` for each figure skipped for a missing input.
      formats: file suffixes to write per figure.
      only: optional names (file stems) to draw.
      dpi: raster resolution.
    """
    results = C.load_results(results_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    items = [(n, (lambda f=f: f(results, bench_dir))) for n, f in FIGURES if only is None or n in only]
    paths = []
    for name, fig in C.run_items(items, skipped):
        for ext in formats:
            paths.append(save_figure(fig, out_dir / f"{name}.{ext}", dpi=dpi))
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, help="OUT/results directory")
    ap.add_argument("--bench", default=None, help="OUT/bench directory (doorway views)")
    ap.add_argument("--out", required=True, help="output directory for the figures")
    ap.add_argument("--pdf", action="store_true", help="also write PDF")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    skipped: list = []
    paths = write_figures(args.results, args.bench, args.out, skipped=skipped,
                          formats=("png", "pdf") if args.pdf else ("png",))
    print(f"wrote {len(paths)} files to {args.out}; skipped: {', '.join(n for n, _ in skipped) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
