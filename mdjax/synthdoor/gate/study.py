"""The gate study over a SynthDoor benchmark: decisions, sweeps, accounting, calibration, their
tables and plots, all files written atomically (:func:`gate_study`; the outputs: :mod:`mdjax.synthdoor.gate`)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mdjax.formats import finite_or_none
from mdjax.io import atomic_path, atomic_write_text, write_json
from mdjax.report import table
from mdjax.synthdoor.prior import prior_matrix
from mdjax.tasks import ROOMS
from mdjax.vocab import DEFAULT_CLASSES
from mdjax.synthdoor.gate.calibration import (
    CV_FOLDS,
    Calibration,
    ECE_BINS,
    L2_GRID,
    LOGLOSS_EPS,
    SPLIT_NAMES,
    calibrate,
    calibrated_scores,
    expected_calibration_error,
    log_loss,
    reliability_bins,
    split_contexts,
)
from mdjax.synthdoor.gate.scoring import (
    GAMMA,
    GAMMAS,
    GROUPS,
    _check_gamma,
    breakpoint_row,
    context_posteriors,
    gamma_sweep,
    gate_accounting,
    gate_groups,
    gate_scores,
    load_gate_inputs,
)


SWEEP_HEADER = ["gamma", "Active", "Skipped absent", "GT fallback", "Plausible gen.", "Unlikely gen."]
ACCOUNT_HEADER = ["Queries", "GT", "Pass", "TP", "FN", "Gen. absent", "Unlikely", "Mean score", "GT recall",
                  "Plaus. prec."]
ROOM_NAMES = {"bathroom": "Bathroom", "bedroom": "Bedroom", "kitchen": "Kitchen", "living_room": "Living room",
              "office": "Office"}
ROOM_SHORT = {"bathroom": "Bath", "bedroom": "Bed", "kitchen": "Kit", "living_room": "Living", "office": "Office"}


def _write_tables(out: Path, stem: str, header, rows) -> None:
    for style, ext in (("markdown", "md"), ("csv", "csv"), ("latex", "tex")):
        atomic_write_text(out / f"{stem}.{ext}", table(header, rows, style=style))


def sweep_rows(sweep) -> list[list]:
    """Table rows (:data:`SWEEP_HEADER`) of breakpoint rows (:func:`gamma_sweep`)."""
    return [[f"{r['gamma']:.2f}", r["active"], r["skipped_absent"], r["gt_fallback"], r["plausible_gen"],
             r["unlikely_gen"]] for r in sweep]


def _account_rows(acc, label):
    return [[label(r["key"]), r["queries"], r["gt"], r["pass"], r["tp"], r["fn"], r["gen_absent"], r["unlikely"],
             r["mean_score"], r["gt_recall"], r["plausibility_precision"]] for r in acc]


def _save_fig(fig, path: Path) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")


def _new_fig(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def heatmap_panels(queries_room, queries_object, gt_present, scores, kept, calibration: Calibration | None,
                   *, prior=None) -> list[tuple[str, np.ndarray]]:
    """The object × room panels (each f64[10 5], NaN where a room has no query).

    A: the prior table π(o | r); B: empirical GT presence frequency per (object, true room);
    C: calibrated table (when given); D: mean gate score s; E: active (kept) rate at γ.
    """
    pi = prior_matrix() if prior is None else np.asarray(prior, np.float64)
    r = np.array([ROOMS.index(x) for x in queries_room])
    o = np.array([DEFAULT_CLASSES.index(x) for x in queries_object])

    def cell_mean(v):
        s = np.zeros((len(DEFAULT_CLASSES), len(ROOMS)))
        n = np.zeros_like(s)
        np.add.at(s, (o, r), np.asarray(v, np.float64))
        np.add.at(n, (o, r), 1.0)
        with np.errstate(invalid="ignore"):
            return s / n

    panels = [("A  prior π(o|r)", pi), ("B  GT presence frequency", cell_mean(gt_present))]
    if calibration is not None:
        panels.append((f"C  calibrated π (T={calibration.temperature:.2f})", calibration.table))
    panels += [("D  mean gate score s", cell_mean(scores)), ("E  active rate", cell_mean(kept))]
    return panels


def plot_heatmaps(panels, path: Path, *, gamma: float) -> None:
    """Annotated object × room heat maps on a shared 0–1 scale."""
    fig = _new_fig(2.3 * len(panels) + 0.8, 4.4)
    axes = fig.subplots(1, len(panels), sharey=True)
    im = None
    for ax, (title, m) in zip(np.atleast_1d(axes), panels):
        im = ax.imshow(np.ma.masked_invalid(m), cmap="Blues", vmin=0, vmax=1, aspect="auto")
        if title.startswith("E"):
            title = f"{title}, γ={gamma:.2f}"
        ax.set_title(title, fontsize=8)
        ax.set_xticks(range(len(ROOMS)), [ROOM_SHORT[x] for x in ROOMS], rotation=45, fontsize=7)
        ax.set_yticks(range(len(DEFAULT_CLASSES)), DEFAULT_CLASSES, fontsize=7)
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                v = m[i, j]
                ax.text(j, i, "–" if not np.isfinite(v) else f"{v:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if np.isfinite(v) and v > 0.6 else "black")
    fig.colorbar(im, ax=axes, shrink=0.8, fraction=0.02)
    _save_fig(fig, path)


def plot_sweep(sweep, path: Path, *, gamma: float) -> None:
    """Counts vs γ (paper fig:gamma_threshold_study)."""
    fig = _new_fig(6.0, 3.8)
    ax = fig.subplots()
    g = [r["gamma"] for r in sweep]
    for key, label, color in (("active", "Active (gen. or fallback)", "#2a6f97"),
                              ("skipped_absent", "Skipped GT-absent", "#54606f"),
                              ("plausible_gen", "Plausible absent generated", "#2f855a"),
                              ("gt_fallback", "GT-present fallback", "#d97706"),
                              ("unlikely_gen", "Unlikely absent generated", "#be403e")):
        ax.plot(g, [r[key] for r in sweep], "o-", label=label, color=color, lw=1.2, ms=4)
    ax.axvline(gamma, ls="--", color="0.4", lw=0.8)
    ax.set_xlabel("gate threshold γ")
    ax.set_ylabel("query count")
    ax.set_ylim(0, max(r["queries"] for r in sweep) * 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    _save_fig(fig, path)


def plot_reliability(before: dict, after: dict, ece: tuple[float, float], path: Path) -> None:
    """Reliability diagram (observed frequency vs mean predicted probability per bin) and bin counts."""
    fig = _new_fig(5.0, 5.6)
    ax, axc = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    e = before["edges"]
    ctr = 0.5 * (e[:-1] + e[1:])
    w = e[1] - e[0]
    ax.plot([0, 1], [0, 1], ":", color="0.5", lw=0.8)
    for r, lab, c, off in ((before, f"raw score s (ECE {ece[0]:.3f})", "#be403e", -0.2),
                           (after, f"calibrated (ECE {ece[1]:.3f})", "#2a6f97", 0.2)):
        m = r["count"] > 0
        ax.plot(r["mean_prob"][m], r["frequency"][m], "o-", color=c, label=lab, ms=4)
        axc.bar(ctr + off * w, r["count"], width=0.4 * w, color=c)
    ax.set_ylabel("observed GT-presence frequency")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Gate reliability, evaluation split ({len(ctr)} equal-width bins)", fontsize=9)
    axc.set_xlabel("predicted presence probability")
    axc.set_ylabel("queries")
    _save_fig(fig, path)


_json_float = finite_or_none


def gate_study(bench_dir, out_dir, *, gamma: float = GAMMA, gammas: Sequence[float] = GAMMAS,
               calibration_fraction: float = 0.5, seed: int = 0, posterior_fn: Callable | None = None,
               progress: bool = True, steps: int = 1500, lr: float = 0.05,
               l2: float | Sequence[float] = L2_GRID) -> dict:
    """Runs the gate study on a SynthDoor benchmark and writes its files (module docstring).

    Args:
      bench_dir: SynthDoor directory (``queries.jsonl``, ``contexts.jsonl``, ``visible/``).
      out_dir: output directory (created).
      gamma: operating threshold in [0, 1].
      gammas: sweep thresholds, each in [0, 1].
      calibration_fraction: fraction of contexts in the calibration split, in (0, 1).
      seed: split seed.
      posterior_fn: room-posterior backend (:class:`RoomPosteriorFn`); default :func:`visible_posterior`.
      progress: tqdm progress bar over contexts.
      steps, lr, l2: calibration settings (:func:`calibrate`; ``l2`` a number or candidates for
        cross-validation inside the calibration split).

    Returns:
      the summary (also ``summary.json``).
    """
    g = _check_gamma(gamma)
    gs = [_check_gamma(x, "gammas") for x in gammas]
    if not gs:
        raise ValueError("gammas: expected at least one threshold")
    if posterior_fn is not None and not callable(posterior_fn):
        raise ValueError(f"posterior_fn: expected a callable or None, got {posterior_fn!r}")
    timings = {}
    t = time.perf_counter()
    queries, contexts = load_gate_inputs(bench_dir)
    split = split_contexts([q["context"] for q in queries], calibration_fraction, seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings["load"] = time.perf_counter() - t

    t = time.perf_counter()
    ids = sorted({q["context"] for q in queries})
    post_ctx = context_posteriors(contexts, ids, posterior_fn, progress=progress)
    pos = {c: i for i, c in enumerate(ids)}
    cidx = np.array([pos[q["context"]] for q in queries], np.int64)
    post = post_ctx[cidx]                                                          # [Q 5]
    obj = np.array([DEFAULT_CLASSES.index(q["object"]) for q in queries], np.int64)
    y = np.array([bool(q["gt_present"]) for q in queries])
    plaus = np.array([float(q["plausibility"]) > 0 for q in queries])
    rooms = np.array([q["room"] for q in queries], object)
    objs = np.array([q["object"] for q in queries], object)
    is_cal = np.array([split[q["context"]] == SPLIT_NAMES[0] for q in queries])
    s = gate_scores(post, obj)
    timings["posterior"] = time.perf_counter() - t

    t = time.perf_counter()
    cal = calibrate(post[is_cal], obj[is_cal], y[is_cal], steps=steps, lr=lr, l2=l2,
                    groups=cidx[is_cal], folds=CV_FOLDS)
    sc = calibrated_scores(post, obj, cal)
    timings["calibration"] = time.perf_counter() - t

    t = time.perf_counter()
    groups = gate_groups(s, y, plaus, g)
    kept = groups != "skipped_absent"
    sweep = gamma_sweep(s, y, plaus, gs)
    ev = ~is_cal
    sweep_cal = gamma_sweep(sc[ev], y[ev], plaus[ev], gs)
    by_room = gate_accounting(s, groups, rooms, ROOMS)
    by_obj = gate_accounting(s, groups, objs, DEFAULT_CLASSES)

    def metrics(m):
        return {"queries": int(m.sum()), "gt_present": int(y[m].sum()),
                "ece_before": expected_calibration_error(s[m], y[m]),
                "ece_after": expected_calibration_error(sc[m], y[m]),
                "log_loss_before": log_loss(s[m], y[m]), "log_loss_after": log_loss(sc[m], y[m])}

    calib = {"bins": ECE_BINS, "binning": "equal-width on [0, 1]", "log_loss_eps": LOGLOSS_EPS,
             "evaluation": metrics(ev), "calibration_split_in_sample": metrics(is_cal), **cal.to_json()}
    from mdjax.synthdoor.sampler import seen_classes

    seen = np.array([seen_classes(contexts[q["context"]]["visible_points"])[o] for q, o in zip(queries, obj)])
    op = next((r for r in sweep if abs(r["gamma"] - g) < 1e-12), None) or {"gamma": g, **breakpoint_row(groups)}
    summary = {
        "bench": str(bench_dir), "gamma": g, "gammas": gs, "seed": int(seed),
        "posterior": getattr(posterior_fn, "name", None) or ("visible_evidence" if posterior_fn is None
                                                             else repr(posterior_fn)),
        "counts": {"queries": len(queries), "contexts": len(ids), "gt_present": int(y.sum()),
                   "gt_absent": int((~y).sum()), "room_plausible": int(plaus.sum()),
                   "calibration_contexts": int(sum(v == SPLIT_NAMES[0] for v in split.values())),
                   "evaluation_contexts": int(sum(v == SPLIT_NAMES[1] for v in split.values())),
                   "groups": {k: int(np.sum(groups == k)) for k in GROUPS},
                   "seen_queries": int(seen.sum()), "seen_queries_gt_present": int((seen & y).sum())},
        "operating_point": op, "breakpoints": sweep, "breakpoints_calibrated_evaluation": sweep_cal,
        "by_room": by_room, "by_object": by_obj, "calibration": calib,
        "room_posterior_accuracy": float(np.mean(np.array(ROOMS)[post_ctx.argmax(1)]
                                                 == np.array([contexts[c]["room"] for c in ids]))),
    }

    lines = []
    for q, si, sci, k, gr, cal_q in zip(queries, s, sc, kept, groups, is_cal):
        lines.append(json.dumps({"query_id": q["query_id"], "context": q["context"], "room": q["room"],
                                 "object": q["object"], "gt_present": bool(q["gt_present"]),
                                 "plausibility": float(q["plausibility"]), "score": round(float(si), 6),
                                 "score_calibrated": round(float(sci), 6), "kept": bool(k), "group": str(gr),
                                 "task_ids": list(q["task_ids"]),
                                 "split": SPLIT_NAMES[0] if cal_q else SPLIT_NAMES[1]}) + "\n")
    atomic_write_text(out / "decisions.jsonl", "".join(lines))
    _write_tables(out, "gate_sweep", SWEEP_HEADER, sweep_rows(sweep))
    _write_tables(out, "gate_sweep_calibrated", SWEEP_HEADER, sweep_rows(sweep_cal))
    _write_tables(out, "gate_by_room", ["Room"] + ACCOUNT_HEADER,
                  _account_rows(by_room, lambda k: "Total" if k == "total" else ROOM_NAMES[k]))
    _write_tables(out, "gate_by_object", ["Object"] + ACCOUNT_HEADER,
                  _account_rows(by_obj, lambda k: "Total" if k == "total" else k))
    timings["decisions"] = time.perf_counter() - t

    t = time.perf_counter()
    plot_heatmaps(heatmap_panels(rooms, objs, y, s, kept, cal), out / "heatmaps.png", gamma=g)
    plot_sweep(sweep, out / "gate_sweep.png", gamma=g)
    rb, ra = reliability_bins(s[ev], y[ev]), reliability_bins(sc[ev], y[ev])
    plot_reliability(rb, ra, (calib["evaluation"]["ece_before"], calib["evaluation"]["ece_after"]),
                     out / "reliability.png")
    summary["reliability_evaluation"] = {
        "edges": rb["edges"].tolist(),
        "before": {"count": rb["count"].tolist(), "mean_prob": [_json_float(v) for v in rb["mean_prob"]],
                   "frequency": [_json_float(v) for v in rb["frequency"]]},
        "after": {"count": ra["count"].tolist(), "mean_prob": [_json_float(v) for v in ra["mean_prob"]],
                  "frequency": [_json_float(v) for v in ra["frequency"]]}}
    timings["figures"] = time.perf_counter() - t
    summary["runtime_s"] = {k: round(v, 3) for k, v in timings.items()}
    summary["runtime_s"]["total"] = round(sum(timings.values()), 3)
    summary["files"] = sorted(["decisions.jsonl", "summary.json", "heatmaps.png", "gate_sweep.png", "reliability.png"]
                              + [f"{s_}.{e}" for s_ in ("gate_sweep", "gate_sweep_calibrated", "gate_by_room",
                                                        "gate_by_object") for e in ("md", "csv", "tex")])
    from mdjax.provenance import stamp

    settings = {"gamma": g, "gammas": gs, "calibration_fraction": calibration_fraction, "seed": seed,
                "posterior_fn": "visible_posterior" if posterior_fn is None else getattr(posterior_fn, "__name__",
                                                                                          type(posterior_fn).__name__),
                "steps": steps, "lr": lr, "l2": l2}
    summary = stamp(summary, settings=settings, inputs={f: Path(bench_dir) / f for f in ("queries.jsonl",
                                                                                        "contexts.jsonl")})
    write_json(out / "summary.json", summary)
    return summary


__all__ = ["ACCOUNT_HEADER", "ROOM_NAMES", "ROOM_SHORT", "SWEEP_HEADER", "gate_study", "heatmap_panels",
           "plot_heatmaps", "plot_reliability", "plot_sweep", "sweep_rows"]
