"""Shared helpers of the paper tables and figures (:mod:`mdjax.reproduce.tables`, :mod:`mdjax.reproduce.figures`).

Conventions (one place):

* Inputs are the ``OUT/results/`` files of ``mdjax reproduce`` (:mod:`mdjax.reproduce`):
  ``gen/<method>.json`` (:func:`mdjax.generative.evaluate_gen` reports), ``plan.json``
  (:func:`mdjax.planning.plan_task` outputs plus ``room``/``object``/``split``/``context``/``gate_group``
  and :func:`mdjax.planning.summarize`), ``runtime.json``, ``qualitative/<task_id>.npz``.
* A ``None`` (JSON null) is an undefined value: it prints ``--`` in Markdown and LaTeX and an empty cell in
  CSV. Floats print with 3 decimals, ints as ints; signed deltas carry their sign.
* Means over tasks skip undefined values (``nanmean``), as :func:`mdjax.generative.summarise` does.
* OPR headline numbers are read at τ = 1 m (:data:`TAU_HEADLINE`) and the largest budget K of the report.
* Method keys are world-source names (:data:`mdjax.sources.SOURCES`): ``room_prior`` is the paper's
  "Ours" row in this repository, printed as the well-specified reference (:data:`GEN_NAMES`).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from mdjax import report
from mdjax.formats import finite_or_none, latex_escape
from mdjax.io import atomic_write_text

LOG = logging.getLogger("mdjax.experiments")

#: Room order and printed names (mdjax.tasks.ROOMS order).
ROOMS = ("bathroom", "bedroom", "kitchen", "living_room", "office")
ROOM_NAMES = {"bathroom": "Bathroom", "bedroom": "Bedroom", "kitchen": "Kitchen", "living_room": "Living room",
              "office": "Office"}
#: Object order (mdjax.vocab.DEFAULT_CLASSES) and printed names.
OBJECTS = ("bed", "cabinet", "chair", "microwave", "plant", "refrigerator", "shelf", "sink", "table", "tv")
OBJECT_NAMES = {"tv": "TV"}
#: Visibility splits (the generator's task "split") and printed names.
SPLITS = ("partially_in_crop", "not_in_crop")
SPLIT_NAMES = {"partially_in_crop": "Partially in crop", "not_in_crop": "Not in crop"}
#: Printed name of the room-prior sampler: the paper's "Ours" row, here the well-specified reference
#: (the benchmark's worlds are drawn from the same prior family).
ROOM_PRIOR_NAME = "Room prior (Ours, well-specified ref.)"
#: Generative methods: results/gen/<key>.json, printed name; main-table order first.
GEN_METHODS = ("no_generation", "uniform", "centroid", "frontier", "room_prior", "gt_oracle")
GEN_EXTRA = ("noisy_oracle", "perception", "object_everywhere", "everything_everywhere", "continuation",
             "misspecified_025", "misspecified_050", "misspecified_075", "misspecified_100")
GEN_NAMES = {"continuation": "Continuation", "misspecified_025": "Misspecified (λ=0.25)",
             "misspecified_050": "Misspecified (λ=0.5)", "misspecified_075": "Misspecified (λ=0.75)",
             "misspecified_100": "Misspecified (λ=1)", "no_generation": "No generation", "uniform": "Unif. random", "centroid": "Centroid",
             "frontier": "Frontier", "room_prior": ROOM_PRIOR_NAME, "gt_oracle": "GT oracle", "noisy_oracle": "Noisy oracle",
             "perception": "Perception", "object_everywhere": "Object-everywhere",
             "everything_everywhere": "Everything-everywhere"}
#: Planning methods (mdjax.planning.METHODS) and printed names.
PLAN_METHODS = ("uniform", "one_sample", "room_prior", "gt_oracle")
PLAN_NAMES = {"uniform": "Uniform", "one_sample": "1-sample", "room_prior": ROOM_PRIOR_NAME, "gt_oracle": "GT oracle"}
TAU_HEADLINE = 1.0
UNDEF = "--"
#: first-cell values printed in bold in LaTeX
BOLD = (ROOM_PRIOR_NAME,)


def room_name(r: str) -> str:
    return ROOM_NAMES.get(r, str(r))


def object_name(o: str) -> str:
    return OBJECT_NAMES.get(o, str(o))


def split_name(s) -> str:
    return SPLIT_NAMES.get(s, str(s))


def ordered(values: Iterable, order: Sequence) -> list:
    """Distinct values in ``order`` first, then any others sorted (``None`` dropped)."""
    vals = {v for v in values if v is not None}
    return [v for v in order if v in vals] + sorted(v for v in vals if v not in order)


# ----------------------------------------------------------------------------- numbers

#: A finite float or ``None`` (undefined).
num = finite_or_none


def nanmean(values: Iterable) -> float | None:
    """Mean of the defined values; ``None`` when there are none."""
    v = [num(x) for x in values]
    v = [x for x in v if x is not None]
    return float(np.mean(v)) if v else None


def nanmedian(values: Iterable) -> float | None:
    v = [x for x in (num(x) for x in values) if x is not None]
    return float(np.median(v)) if v else None


def nanquantile(values: Iterable, q: float) -> float | None:
    v = [x for x in (num(x) for x in values) if x is not None]
    return float(np.quantile(v, q)) if v else None


class Signed(float):
    """A float printed with its sign (deltas)."""


def cell(x, *, digits: int = 3) -> str | None:
    """One table cell as text; ``None`` for undefined (a None, NaN or inf)."""
    if x is None:
        return None
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    v = num(x)
    if v is None:
        return None
    if isinstance(x, Signed):
        return f"{v:+.{digits}f}"
    return f"{v:.{digits}f}"


# ----------------------------------------------------------------------------- inputs

def read_json(path: Path):
    with open(path) as f:
        return json.load(f)


def load_results(results_dir) -> dict:
    """Reads whatever of ``results/`` exists.

    Returns:
      ``{"dir": Path, "gen": {method: report}, "plan": plan.json or None, "runtime": runtime.json or None}``.
    """
    d = Path(results_dir)
    gen = {}
    gdir = d / "gen"
    if gdir.is_dir():
        for p in sorted(gdir.glob("*.json")):
            gen[p.stem] = read_json(p)
    plan = read_json(d / "plan.json") if (d / "plan.json").is_file() else None
    runtime = read_json(d / "runtime.json") if (d / "runtime.json").is_file() else None
    pbs = read_json(d / "plan_by_sampler.json") if (d / "plan_by_sampler.json").is_file() else None
    return {"dir": d, "gen": gen, "plan": plan, "runtime": runtime, "plan_by_sampler": pbs}


def need_plan_by_sampler(results: dict) -> dict:
    if not results.get("plan_by_sampler"):
        raise Missing("plan_by_sampler.json")
    return results["plan_by_sampler"]


#: Per-task metrics of the λ sweep: name -> where it is read (gen report task entry or by-sampler plan).
LAMBDA_METRICS = ("p_det", "mOPR@1m", "bOPR@1m", "energy", "energy_fair", "chamfer", "p_plan_heldout", "p_tgt",
                  "p_coll")


def lambda_values(results: dict, sources) -> tuple[dict, dict]:
    """``({metric: {source: {task_id: value or None}}}, {task_id: context})`` of :data:`LAMBDA_METRICS` for
    the given sources: gen metrics from ``gen/<source>.json`` task entries (mOPR/bOPR at the largest K and
    τ = 1 m), planning metrics (held-out p_plan, GT-replay p_tgt / p_coll of the source's own all-worlds
    plan) from ``plan_by_sampler.json``. A source without its file is absent from the inner dicts."""
    vals: dict = {m: {} for m in LAMBDA_METRICS}
    ctx: dict = {}
    pbs = (results.get("plan_by_sampler") or {}).get("sources", {})
    for src in sources:
        rep = results["gen"].get(src)
        if rep is not None:
            ki, ti = k_index(rep), tau_index(rep)
            for m in vals:
                if m in ("p_plan_heldout", "p_tgt", "p_coll"):
                    continue
                col = {}
                for tid, t in rep["tasks"].items():
                    ctx[tid] = tid.split("_", 1)[0]
                    key = m.split("@")[0]
                    col[tid] = num(grid(t.get(key), ki, ti)) if key in ("mOPR", "bOPR") else num(t.get(key))
                vals[m][src] = col
        if src in pbs:
            tasks = pbs[src]["tasks"]
            for m in ("p_plan_heldout", "p_tgt", "p_coll"):
                col = {}
                for t in tasks:
                    ctx[t["task_id"]] = t["task_id"].split("_", 1)[0]
                    o = t["methods"]["ours"]
                    if m == "p_plan_heldout":
                        h = o.get("p_plan_heldout")
                        col[t["task_id"]] = None if h is None else num(h.get("value"))
                    else:
                        col[t["task_id"]] = num(o["metrics"].get(m))
                vals[m][src] = col
    return vals, ctx


class Missing(Exception):
    """An input a table or figure needs is absent (the item is skipped, not failed)."""


def need_gen(results: dict, method: str) -> dict:
    try:
        return results["gen"][method]
    except KeyError:
        raise Missing(f"gen/{method}.json") from None


def need_plan(results: dict) -> dict:
    if not results.get("plan"):
        raise Missing("plan.json")
    return results["plan"]


def k_index(report_: dict, k: int | None = None) -> int:
    """Index of budget ``k`` in ``report["K"]`` (None: the largest)."""
    ks = list(report_["K"])
    if k is None:
        return int(np.argmax(ks))
    if k not in ks:
        raise ValueError(f"K={k} is not in the report's K {ks}")
    return ks.index(k)


def tau_index(report_: dict, tau: float = TAU_HEADLINE) -> int:
    """Index of tolerance ``tau`` in ``report["tau"]`` (the closest one)."""
    taus = np.asarray(report_["tau"], float)
    i = int(np.argmin(np.abs(taus - tau)))
    if abs(taus[i] - tau) > 1e-6:
        LOG.warning("tau %.2f not in the report's tau %s; using %.2f", tau, taus.tolist(), taus[i])
    return i


def grid(x, i: int, j: int):
    """``x[i][j]`` of a [K][tau] list, ``None`` when absent."""
    try:
        return x[i][j]
    except (TypeError, IndexError):
        return None


def plan_metric(task: dict, method: str, field: str):
    """A planning task's replay metric, ``None`` when the method or value is absent."""
    m = task.get("methods", {}).get(method)
    if m is None:
        return None
    return num(m.get("metrics", {}).get(field))


# ----------------------------------------------------------------------------- writers

#: plain-text names (after escaping) -> LaTeX math, longest first
_LATEX_NAMES = ((r"CD\_min", r"CD$_{\min}$"), (r"p\_det", r"$p_{\rm det}$"), (r"p\_tgt", r"$p_{\rm tgt}$"),
                (r"p\_coll", r"$p_{\rm coll}$"), (r"d\_tgt", r"$d_{\rm tgt}$"), (r"d\_traj", r"$d_{\rm traj}$"),
                (r"chi\_GT", r"$\chi_{\rm GT}$"), (r"C\_f", r"$C_f$"), (r"D\_s", r"$D_s$"), (r"p\_d", r"$p_d$"),
                ("Δ", r"$\Delta$"), ("->", r"$\rightarrow$"), ("<=", r"$\leq$"), ("A*", r"A$^{*}$"))


def _latex_escape(s: str) -> str:
    """Escapes LaTeX specials, then typesets the metric names (``d_tgt``, ``C_8``, ``Δ``, ``->`` as math)."""
    s = latex_escape(s)
    for a, b in _LATEX_NAMES:
        s = s.replace(a, b)
    return re.sub(r"\bC\\_(\d+)\b", r"$C_{\1}$", s)


def latex_booktabs(header: Sequence[str], rows: Sequence[Sequence], *, caption: str = "", label: str = "",
                   group: bool = False, bold: Sequence[str] = BOLD) -> str:
    """A booktabs table float (``\\toprule``/``\\midrule``/``\\bottomrule``).

    Args:
      header: column names.
      rows: cells (numbers formatted by :func:`cell`, ``None`` as ``--``).
      caption, label: float caption and ``\\label``.
      group: the first column is a group name: it is printed only where it changes, with a
        ``\\midrule`` between groups (the paper's "Visibility split / Method" layout).
      bold: rows whose name (first non-group cell) is in here are bold.
    """
    spec = ("ll" if group else "l") + "r" * (len(header) - (2 if group else 1))
    lines = [r"\begin{table}[tbp]", r"\centering", r"\scriptsize"]
    if caption:
        lines.append(rf"\caption{{{_latex_escape(caption)}}}")
    if label:
        lines.append(rf"\label{{{label}}}")
    lines += [rf"\begin{{tabular}}{{@{{}}{spec}@{{}}}}", r"\toprule",
              " & ".join(_latex_escape(str(h)) for h in header) + r" \\", r"\midrule"]
    first, prev = True, None
    for r in rows:
        cells = [cell(c) for c in r]
        cells = [UNDEF if c is None else _latex_escape(c) for c in cells]
        name_col = 1 if group else 0
        if group:
            if not first and r[0] != prev:
                lines.append(r"\midrule")
            if not first and r[0] == prev:
                cells[0] = ""
            first, prev = False, r[0]
        if str(r[name_col]) in bold:
            cells = [c if (i < name_col or c == "") else rf"\textbf{{{c}}}" for i, c in enumerate(cells)]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def render(header: Sequence[str], rows: Sequence[Sequence], style: str, **latex_kw) -> str:
    """Markdown / CSV through :func:`mdjax.report.table`; LaTeX through :func:`latex_booktabs`."""
    if style == "latex":
        return latex_booktabs(header, rows, **latex_kw)
    cells = [[cell(c) for c in r] for r in rows]
    if style == "csv":  # report.table writes its undefined marker as an empty CSV cell
        cells = [["–" if c is None else c for c in r] for r in cells]
    else:
        cells = [[UNDEF if c is None else c for c in r] for r in cells]
    return report.table([str(h) for h in header], cells, style=style)


def write_table(out_dir: Path, name: str, header, rows, *, caption: str = "", label: str = "",
                group: bool = False) -> list[Path]:
    """Writes ``name.md``, ``name.csv`` and ``name.tex`` (atomically); returns the paths."""
    out_dir = Path(out_dir)
    out = []
    for ext, style in (("md", "markdown"), ("csv", "csv"), ("tex", "latex")):
        kw = {"caption": caption, "label": label or f"tab:{name}", "group": group} if style == "latex" else {}
        text = render(header, rows, style, **kw)
        if style == "markdown" and caption:
            text = f"**{caption}**\n\n" + text
        p = out_dir / f"{name}.{ext}"
        atomic_write_text(p, text)
        out.append(p)
    return out


def run_items(items: Sequence[tuple[str, Callable]], skipped: list | None) -> Iterable[tuple[str, object]]:
    """Yields ``(name, fn())`` per item, logging and recording the ones whose inputs are missing."""
    for name, fn in items:
        try:
            yield name, fn()
        except Missing as e:
            LOG.info("skipped %s: missing %s", name, e)
            if skipped is not None:
                skipped.append((name, f"missing {e}"))
