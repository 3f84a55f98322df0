"""Tidy tables of results: every number of a run's JSON reports, one row each, ready for pandas / seaborn.

:func:`collect` walks a run folder (a ``mdjax reproduce`` output, or any folder of ``eval gen`` /
``eval plan`` JSON reports) and returns one row per
``(source, scope, task, method, metric, K, tau)``:

``source``
    the report's path relative to the run folder.
``kind``
    ``gen`` (an ``eval gen`` report), ``plan`` (an ``eval plan`` report, one method) or ``plan_paired``
    (a paired difference ``<prior>_vs_<baseline>`` of an ``eval plan`` report; ``value`` is the mean
    difference).
``scope``, ``task``
    ``aggregate`` with ``task`` empty, or ``task`` with the task id (and its ``room``, ``object``,
    ``split`` columns).
``method``
    the report's ``method`` field, else the file name's stem (``eval gen``); the planning prior (``eval
    plan``).
``metric``, ``K``, ``tau``
    the metric's name; the sample budget and the OPR tolerance (m) where the metric is indexed by them
    (empty otherwise).
``value``, interval columns
    ``mc_lo``/``mc_hi`` (Monte-Carlo error over the worlds of the task(s), the report's ``mc_worlds``
    interval), ``tasks_lo``/``tasks_hi`` (between-task bootstrap, ``tasks``), ``fw_lo``/``fw_hi``
    (family-wise, ``family_wise``), ``level`` or ``delta`` as the report gives them; empty where the report
    has no such interval.

:func:`write` saves the rows atomically as ``.csv`` (standard library) or ``.parquet`` (pyarrow, the
``results`` extra) with a fixed schema, so an empty column keeps its type.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator
from pathlib import Path

COLUMNS = (("source", "str"), ("kind", "str"), ("scope", "str"), ("task", "str"), ("room", "str"),
           ("object", "str"), ("split", "str"), ("method", "str"), ("metric", "str"), ("K", "int"),
           ("tau", "float"), ("value", "float"), ("mc_lo", "float"), ("mc_hi", "float"), ("tasks_lo", "float"),
           ("tasks_hi", "float"), ("fw_lo", "float"), ("fw_hi", "float"), ("level", "float"), ("delta", "float"),
           ("n", "int"))
NAMES = tuple(c for c, _ in COLUMNS)


def _num(v):
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
        return float(v)
    return None


def _at(x, *idx):
    """``x[i][j]…`` or None when x is not indexed that deep (a scalar interval applies to every cell)."""
    for i in idx:
        if i is None:
            continue
        if not isinstance(x, list):
            return x
        if len(x) == 1:  # broadcast over a length-1 axis ([[n], [n], ...] over K x tau)
            x = x[0]
        elif i >= len(x):
            return None
        else:
            x = x[i]
    return x


def _row(**kw) -> dict:
    row = dict.fromkeys(NAMES)
    row.update(kw)
    return row


def _shape(value, nk: int, nt: int) -> str | None:
    """``scalar``, ``K`` or ``K_tau`` for a value indexed by nothing, budgets, or budgets x tolerances."""
    if value is None or _num(value) is not None:
        return "scalar"
    if isinstance(value, list) and len(value) == nk:
        if all(isinstance(v, list) and len(v) == nt for v in value):
            return "K_tau"
        if all(v is None or _num(v) is not None for v in value):
            return "K"
    return None


def _cells(value, ks, taus):
    shape = _shape(value, len(ks), len(taus))
    if shape == "scalar":
        yield None, None, None, None, value
    elif shape == "K":
        for i, k in enumerate(ks):
            yield i, None, k, None, value[i]
    elif shape == "K_tau":
        for i, k in enumerate(ks):
            for j, t in enumerate(taus):
                yield i, j, k, t, value[i][j]


def _gen_rows(rep: dict, source: str, method: str) -> Iterator[dict]:
    ks, taus = list(rep["K"]), [float(t) for t in rep["tau"]]
    agg = rep.get("aggregate", {})
    base = dict(source=source, kind="gen", method=method)
    done = set()
    for metric, iv in (agg.get("intervals") or {}).items():
        name = metric.removeprefix("metric/")
        if name in done:
            continue
        done.add(name)
        mc, bt = iv.get("mc_worlds") or {}, iv.get("tasks") or {}
        for i, j, k, t, v in _cells(iv.get("value"), ks, taus):
            yield _row(**base, scope="aggregate", metric=name, K=k, tau=t, value=_num(v),
                       mc_lo=_num(_at(mc.get("lo"), i, j)), mc_hi=_num(_at(mc.get("hi"), i, j)),
                       tasks_lo=_num(_at(bt.get("lo"), i, j)), tasks_hi=_num(_at(bt.get("hi"), i, j)),
                       level=_num(bt.get("level")), delta=_num(mc.get("delta")),
                       n=None if _num(_at(mc.get("n"), i, j)) is None else int(_at(mc.get("n"), i, j)))
    for key, value in agg.items():  # per-K curves without intervals (energy_by_K, ...) and plain scalars
        name = key.removesuffix("_by_K")
        if name in done or key in done or isinstance(value, (dict, str)) or key.startswith("num_"):
            continue
        if key.endswith("_by_K") or _num(value) is not None:
            cells = list(_cells(value, ks, taus))
            if key.endswith("_by_K") and _shape(value, len(ks), len(taus)) != "K":
                continue
            done.add(name)
            for _, _, k, t, v in cells:
                yield _row(**base, scope="aggregate", metric=name, K=k, tau=t, value=_num(v))
    for task_id, tr in (rep.get("tasks") or {}).items():
        tb = dict(base, scope="task", task=str(task_id), room=tr.get("room"), object=tr.get("object"),
                  split=tr.get("split"))
        for key, value in tr.items():
            if key.endswith(("_interval", "_interval_family")) or key in ("room", "object", "split", "cluster"):
                continue
            # per task: numbers and K x tau tables; per-sample lists (d, chamfer_per_sample, ...) and fields
            # that are off (None) are not metrics over budgets
            shape = _shape(value, len(ks), len(taus))
            if shape not in ("scalar", "K_tau") or (shape == "scalar" and _num(value) is None):
                continue
            iv, fam = tr.get(f"{key}_interval") or {}, tr.get(f"{key}_interval_family") or {}
            for _, _, k, t, v in _cells(value, ks, taus):
                yield _row(**tb, metric=key, K=k, tau=t, value=_num(v), mc_lo=_num(iv.get("lo")),
                           mc_hi=_num(iv.get("hi")), fw_lo=_num(fam.get("lo")), fw_hi=_num(fam.get("hi")),
                           delta=_num(iv.get("delta")), n=iv.get("n"))


def _plan_rows(rep: dict, source: str) -> Iterator[dict]:
    summ = rep.get("summary") or {}
    base = dict(source=source, kind="plan")
    for method, metrics in (summ.get("task_intervals") or {}).items():
        for metric, iv in metrics.items():
            if not isinstance(iv, dict):
                continue
            yield _row(**base, scope="aggregate", method=method, metric=metric, value=_num(iv.get("value")),
                       tasks_lo=_num(iv.get("lo")), tasks_hi=_num(iv.get("hi")), level=_num(iv.get("level")),
                       n=iv.get("num_tasks"))
    for pair, p in (summ.get("paired") or {}).items():
        for metric, b in (p.get("bootstrap") or {}).items():
            fw = b.get("bonferroni") or {}
            yield _row(source=source, kind="plan_paired", scope="aggregate", method=pair, metric=metric,
                       value=_num(b.get("mean_delta")), tasks_lo=_num(b.get("lo")), tasks_hi=_num(b.get("hi")),
                       fw_lo=_num(fw.get("lo")), fw_hi=_num(fw.get("hi")), level=_num(b.get("level")),
                       n=b.get("num_tasks"))
    for tr in rep.get("tasks") or []:
        tb = dict(base, scope="task", task=str(tr.get("task_id")), room=tr.get("room"), object=tr.get("object"),
                  split=tr.get("split"))
        for method, m in (tr.get("methods") or {}).items():
            for metric, v in (m.get("metrics") or {}).items():
                if _num(v) is not None or v is None:
                    yield _row(**tb, method=method, metric=metric, value=_num(v), n=m.get("num_worlds"))
            held = m.get("p_plan_heldout")
            if isinstance(held, dict) and "value" in held:
                h = held.get("hoeffding") or {}
                yield _row(**tb, method=method, metric="p_plan_heldout", value=_num(held.get("value")),
                           mc_lo=_num(h.get("lo")), mc_hi=_num(h.get("hi")), delta=_num(h.get("delta")),
                           n=held.get("n_heldout"))
            ins = m.get("p_plan_in_sample")
            if isinstance(ins, dict) and "value" in ins:
                yield _row(**tb, method=method, metric="p_plan_in_sample", value=_num(ins.get("value")),
                           n=ins.get("n"))


def kind_of(rep) -> str | None:
    """``gen``, ``plan`` or None (a JSON file that is not an evaluation report)."""
    if not isinstance(rep, dict):
        return None
    if isinstance(rep.get("K"), list) and isinstance(rep.get("tau"), list) and isinstance(rep.get("aggregate"), dict):
        return "gen"
    summary = rep.get("summary")
    if isinstance(rep.get("tasks"), list) and isinstance(summary, dict) and "task_intervals" in summary:
        return "plan"
    return None


def rows_of(rep: dict, *, source: str, method: str | None = None) -> list[dict]:
    """The tidy rows of one report (module docstring); ``ValueError`` for a JSON that is not a report."""
    kind = kind_of(rep)
    if kind == "gen":
        return list(_gen_rows(rep, source, rep.get("method") or method or Path(source).stem))
    if kind == "plan":
        return list(_plan_rows(rep, source))
    raise ValueError(f"{source}: expected an eval gen report (K, tau, aggregate) or an eval plan report "
                     f"(tasks, summary.task_intervals)")


def collect(run_dir) -> list[dict]:
    """Rows of every report under ``run_dir`` (a folder, recursively, or one JSON file), sorted by path."""
    root = Path(run_dir)
    if root.is_file():
        files, base = [root], root.parent
    elif root.is_dir():
        files, base = sorted(p for p in root.rglob("*.json") if p.is_file()), root
    else:
        raise ValueError(f"RUN_DIR: expected an existing folder or JSON file, got {root}")
    rows = []
    for f in files:
        try:
            rep = json.loads(f.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        if kind_of(rep) is not None:
            rows += rows_of(rep, source=f.relative_to(base).as_posix())
    if not rows:
        raise ValueError(f"RUN_DIR: no eval gen / eval plan report (JSON) under {root}")
    return rows


def _clean(row: dict) -> dict:
    out = {}
    for name, typ in COLUMNS:
        v = row.get(name)
        if v is None or v == "":
            out[name] = None
        elif typ == "int":
            out[name] = int(v)
        elif typ == "float":
            out[name] = float(v)
        else:
            out[name] = str(v)
    return out


def write(rows: list[dict], out) -> Path:
    """Writes ``rows`` to ``out`` (``.csv`` or ``.parquet``) atomically; returns the path."""
    from mdjax.io import atomic_path, atomic_write_text

    out = Path(out)
    rows = [_clean(r) for r in rows]
    suffix = out.suffix.lower()
    if suffix == ".csv":
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=NAMES, lineterminator="\n")
        w.writeheader()
        w.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
        atomic_write_text(out, buf.getvalue())
    elif suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as e:
            raise ValueError("--out: writing .parquet needs pyarrow (pip install 'mdjax[results]'); "
                             ".csv needs nothing") from e
        types = {"str": pa.string(), "int": pa.int64(), "float": pa.float64()}
        schema = pa.schema([(name, types[typ]) for name, typ in COLUMNS])
        table = pa.Table.from_pylist(rows, schema=schema)
        with atomic_path(out, suffix=".parquet") as tmp:
            pq.write_table(table, tmp)
    else:
        raise ValueError(f"--out: expected a .csv or .parquet file name, got {out.name!r}")
    return out


__all__ = ["COLUMNS", "NAMES", "collect", "kind_of", "rows_of", "write"]
