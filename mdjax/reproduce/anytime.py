"""Worlds needed vs target width: when the anytime-valid interval of a task's p_det first gets narrow enough.

For each source in :data:`METHODS` and each target full width ε in :data:`EPS`, every task's per-world
detection indicators (in sample order) go through the betting confidence sequence
(:func:`mdjax.estimators.anytime_interval`, i.e. :func:`mdjax.bounds.betting_cs` then
:func:`mdjax.bounds.stopping_time`, δ = :data:`DELTA` per task, valid at every N at once); the task's
*worlds needed* is the first N at which ``hi − lo ≤ ε``, or "> N" when that never happens within the
N worlds the run drew. Over tasks: the median and the quartiles, each an order statistic of the tasks
(numpy ``inverted_cdf``) with the tasks that never got there ranked last (+∞), so a statistic that falls
on one of them is "> N" (drawn at the top of the axis with an up arrow) rather than an invented number.
The reference is the fixed-N Hoeffding count for the same full width,
``hoeffding_n(ε/2, δ)`` = ⌈log(2/δ)/(2 (ε/2)²)⌉ (:func:`mdjax.bounds.hoeffding_n`; one task, a two-sided
interval of full width ε fixed before sampling).

Indicators: ``detected`` bool[T N] of ``state/gen/<method>/shard_*.npz`` (the per-world indicator whose
task mean is p_det), in shard order, checked against ``results/gen/<method>.json`` (task ids and p_det).

Writes ``figures/anytime_worlds_needed.png``, ``tables/anytime_worlds_needed.csv`` (one row per source
and ε) and ``tables/anytime_worlds_needed.json`` (the per-task stopping N as well); :func:`write_anytime` is an
entry of :data:`mdjax.reproduce.report.OUTPUTS` (added there: this module does not import the report, so
the import graph stays acyclic).
"""

from __future__ import annotations

import csv
import io
import json
import logging
from pathlib import Path

import numpy as np


#: sources compared (the room prior and the perception-backed sampler)
METHODS = ("room_prior", "perception")
#: target full widths ε of the interval on p_det
EPS = (0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
#: miss probability of each task's confidence sequence (over all N)
DELTA = 0.05
NAME = "anytime_worlds_needed"

log = logging.getLogger(__name__)


def detection_indicators(out: Path, method: str) -> tuple[list[str], np.ndarray] | None:
    """``(task ids, bool[T N] per-world detection indicators in sample order)`` of one source, or None
    when the run has no results for it."""
    from mdjax.reproduce.config import gen_shard_path

    out = Path(out)
    rep_path = out / "results" / "gen" / f"{method}.json"
    files, s = [], 0
    while gen_shard_path(out / "state", method, s).is_file():
        files.append(gen_shard_path(out / "state", method, s))
        s += 1
    if not rep_path.is_file() or not files:
        return None
    rep = json.loads(rep_path.read_text())
    ids = list(rep["tasks"])
    det = []
    for f in files:
        with np.load(f) as z:
            det.append(np.asarray(z["detected"], bool))
    x = np.concatenate(det)
    if x.shape[0] != len(ids):
        raise ValueError(f"state/gen/{method}: {x.shape[0]} task rows in the shards, {len(ids)} tasks in {rep_path}")
    p = np.array([rep["tasks"][i]["p_det"] for i in ids], np.float64)
    if not np.allclose(x.mean(1), p, atol=1e-6):
        raise ValueError(f"state/gen/{method}: the shards' detected means differ from p_det in {rep_path}")
    return ids, x


def worlds_needed(x, eps=EPS, *, delta: float = DELTA) -> np.ndarray:
    """i64[E T]: per ε and task the first N (1-based) at which the betting CS of ``x`` (bool/f[T N]) has
    full width ≤ ε; 0 when it never does within N."""
    from mdjax.estimators import anytime_interval

    x = np.atleast_2d(np.asarray(x, np.float64))
    cs = anytime_interval(x, delta=delta)
    from mdjax.bounds import stopping_time

    return np.stack([np.asarray(stopping_time(cs["lo"], cs["hi"], e)[0], np.int64).reshape(-1) for e in eps])


def order_stats(n_stop, qs=(0.25, 0.5, 0.75)) -> np.ndarray:
    """f64[E Q]: quantiles ``qs`` over tasks (order statistics, ``inverted_cdf``) of i64[E T] stopping N,
    0 (never reached) ranked as +∞; +∞ where the statistic is such a task."""
    v = np.where(np.asarray(n_stop) > 0, np.asarray(n_stop, np.float64), np.inf)
    return np.quantile(v, qs, axis=1, method="inverted_cdf").T


def hoeffding_reference(eps=EPS, *, delta: float = DELTA) -> np.ndarray:
    """i64[E]: fixed-N Hoeffding worlds for a two-sided interval of full width ε (half-width ε/2)."""
    from mdjax.bounds import hoeffding_n

    return np.asarray([hoeffding_n(e / 2.0, delta) for e in eps], np.int64)


def study(out: Path, methods=METHODS, eps=EPS, *, delta: float = DELTA) -> dict:
    """``{method: {"task_ids", "N", "n_stop" i64[E T], "stats" f64[E 3] (q25, median, q75)}}`` for the
    sources the run has."""
    res = {}
    for m in methods:
        got = detection_indicators(out, m)
        if got is None:
            continue
        ids, x = got
        n_stop = worlds_needed(x, eps, delta=delta)
        res[m] = {"task_ids": ids, "N": int(x.shape[1]), "n_stop": n_stop, "stats": order_stats(n_stop)}
    return res


def _fmt(v: float, n: int) -> str:
    return f">{n}" if not np.isfinite(v) else str(int(v))


def table_rows(res: dict, eps=EPS, *, delta: float = DELTA) -> list[list]:
    ref = hoeffding_reference(eps, delta=delta)
    rows = [["method", "eps_full_width", "num_tasks", "N_drawn", "tasks_reached", "q25_worlds", "median_worlds",
             "q75_worlds", "hoeffding_fixed_N"]]
    for m, r in res.items():
        for j, e in enumerate(eps):
            q25, med, q75 = r["stats"][j]
            rows.append([m, f"{e:g}", len(r["task_ids"]), r["N"], int((r["n_stop"][j] > 0).sum()),
                         _fmt(q25, r["N"]), _fmt(med, r["N"]), _fmt(q75, r["N"]), int(ref[j])])
    return rows


def figure(res: dict, eps=EPS, *, delta: float = DELTA):
    """Median (line) and quartiles (band) of the worlds needed vs ε per source; '> N' statistics drawn at
    N with an up arrow; dashed: the fixed-N Hoeffding reference."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mdjax.reproduce.figures import STYLE

    fig = Figure(figsize=(5.6, 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    e = np.asarray(eps, float)
    ax.plot(e, hoeffding_reference(eps, delta=delta), color="k", ls="--", lw=1.0,
            label=f"fixed-N Hoeffding, width ε (δ={delta:g})")
    for m, r in res.items():
        st = STYLE.get(m, {})
        colour = st.get("color")
        n = r["N"]
        q = np.where(np.isfinite(r["stats"]), r["stats"], n)   # band: a '> N' quartile clipped at N
        med = np.where(np.isfinite(r["stats"][:, 1]), r["stats"][:, 1], np.nan)
        line, = ax.plot(e, med, marker=st.get("marker", "o"), color=colour,
                        label=f"{m}: median over {len(r['task_ids'])} tasks (N={n} drawn)")
        ax.fill_between(e, q[:, 0], q[:, 2], color=line.get_color(), alpha=0.18, lw=0)
        over = ~np.isfinite(r["stats"][:, 1])
        if over.any():
            ax.plot(e[over], np.full(over.sum(), n), marker="^", ms=9, ls="none", color=line.get_color(),
                    label=f"{m}: median > {n} (not reached)")
        ax.axhline(n, color=line.get_color(), lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import NullFormatter

    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(e)
    ax.set_xticklabels([f"{v:g}" for v in e], fontsize=7)
    ax.set_xlabel("target full width ε of the p_det interval")
    ax.set_ylabel("worlds N needed")
    ax.set_title(f"Anytime betting CS (δ={delta:g} per task): first N with width ≤ ε;\n"
                 "band: quartiles over tasks (clipped at N drawn, dotted); ▲: median > N", fontsize=8)
    ax.legend(fontsize=6.5, loc="upper right")
    return fig


def write_anytime(out: Path, methods=METHODS, eps=EPS, *, delta: float = DELTA) -> list[Path]:
    """Writes the figure, the CSV and the JSON (module docstring); none when the run has neither source."""
    from mdjax.io import atomic_write_text, write_json
    from mdjax.reproduce.figures import save_figure

    out = Path(out)
    res = study(out, methods, eps, delta=delta)
    if not res:
        log.info(f"{NAME}: skipped (no gen results of {', '.join(methods)})")
        return []
    rows = table_rows(res, eps, delta=delta)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    tables, figures = out / "tables", out / "figures"
    atomic_write_text(tables / f"{NAME}.csv", buf.getvalue())
    write_json(tables / f"{NAME}.json", {
        "eps_full_width": list(eps), "delta": delta, "covers": "mc_worlds_anytime (per task, all N at once)",
        "hoeffding_fixed_N": hoeffding_reference(eps, delta=delta).tolist(),
        "note": "n_stop 0: the width never reached eps within N; quantiles are order statistics over tasks",
        "methods": {m: {"N": r["N"], "task_ids": r["task_ids"], "n_stop": r["n_stop"].tolist()}
                    for m, r in res.items()}})
    figures.mkdir(parents=True, exist_ok=True)
    png = save_figure(figure(res, eps, delta=delta), figures / f"{NAME}.png")
    return [tables / f"{NAME}.csv", tables / f"{NAME}.json", png]

