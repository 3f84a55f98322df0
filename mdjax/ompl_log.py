"""An ``eval plan`` report as an OMPL benchmark log, for ``ompl_benchmark_statistics.py`` and Planner Arena.

OMPL's benchmark log (the text ``ompl::tools::Benchmark`` writes) has one experiment, a list of planners
and, per planner, one row of run properties per run. Here the experiment is the report, each planning
prior (``uniform``, ``one_sample``, ``ours`` or its source name, ``gt_oracle``) is a planner, and each task
is a run: ``time`` (planning seconds of that prior on that task), ``solved`` (a path was found), ``solution
length`` (planned length, m) and the GT replay's metrics (``p_tgt``, ``p_coll``, ``safe_reach``, ``d_tgt``,
``chi_gt``, ``c_f``) plus ``p_plan_in_sample``. ``ompl_benchmark_statistics.py LOG -d DB`` (shipped with
the ``ompl`` package) turns it into the SQLite database that Planner Arena reads.
"""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path

#: (property name, OMPL type, getter on one method's result)
PROPERTIES = (
    ("time", "REAL", lambda m: sum(v for v in (m.get("runtime_s") or {}).values() if isinstance(v, (int, float)))),
    ("solved", "BOOLEAN", lambda m: int(bool(m.get("path_found")))),
    ("solution length", "REAL", lambda m: m.get("planned_length")),
    ("p_tgt", "REAL", lambda m: (m.get("metrics") or {}).get("p_tgt")),
    ("p_coll", "REAL", lambda m: (m.get("metrics") or {}).get("p_coll")),
    ("safe_reach", "REAL", lambda m: (m.get("metrics") or {}).get("safe_reach")),
    ("d_tgt", "REAL", lambda m: (m.get("metrics") or {}).get("d_tgt")),
    ("chi_gt", "REAL", lambda m: (m.get("metrics") or {}).get("chi_gt")),
    ("c_f", "REAL", lambda m: (m.get("metrics") or {}).get("c_f")),
    ("p_plan_in_sample", "REAL", lambda m: (m.get("p_plan_in_sample") or {}).get("value")),
)


def _value(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "nan"  # read as NULL by ompl_benchmark_statistics.py
    if isinstance(v, bool):
        return str(int(v))
    return repr(float(v)) if isinstance(v, float) else str(v)


def benchmark_log(report: dict, *, name: str = "mdjax_eval_plan") -> str:
    """The OMPL benchmark log text of an ``eval plan`` report (module docstring)."""
    from mdjax.provenance import mdjax_version

    tasks = report.get("tasks")
    if not isinstance(tasks, list) or not tasks:
        raise ValueError("report.tasks: expected the non-empty task list of an eval plan report")
    methods = list(tasks[0].get("methods", {}))
    cfg = report.get("config", {})
    total = sum(PROPERTIES[0][2](t["methods"][m]) for t in tasks for m in methods if m in t.get("methods", {}))
    setup = json.dumps(cfg, sort_keys=True)
    lines = [f"MDJAX version {mdjax_version()}", f"Experiment {name.replace(' ', '_')}", "0 experiment properties",
             f"Running on {platform.node() or 'localhost'}", "Starting at unknown", "<<<|", setup, "|>>>",
             "<<<|", platform.processor() or platform.machine(), "|>>>",
             f"{int(cfg.get('seed', 0))} is the random seed", "0 seconds per run", "0 MB per run",
             f"{len(tasks)} runs per planner", f"{total!r} seconds spent to collect the data", "0 enum types",
             f"{len(methods)} planners"]
    for m in methods:
        lines += [m, "1 common properties", f"num_nodes INTEGER = {int(cfg.get('num_nodes', 0))}",
                  f"{len(PROPERTIES)} properties for each run"]
        lines += [f"{pname} {ptype}" for pname, ptype, _ in PROPERTIES]
        lines.append(f"{len(tasks)} runs")
        for t in tasks:
            mr = t["methods"].get(m)
            if mr is None:
                raise ValueError(f"task {t.get('task_id')!r}: no result for planner {m!r}")
            lines.append("".join(f"{_value(get(mr))}; " for _, _, get in PROPERTIES))
        lines.append(".")
    return "\n".join(lines) + "\n"


def write_benchmark_log(report: dict, out, *, name: str = "mdjax_eval_plan") -> Path:
    from mdjax.io import atomic_write_text

    atomic_write_text(out, benchmark_log(report, name=name))
    return Path(out)


__all__ = ["PROPERTIES", "benchmark_log", "write_benchmark_log"]
