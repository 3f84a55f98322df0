"""Report stage of a reproduce run: every registered output writer (:data:`OUTPUTS`: the paper
tables, the paper figures, the gate study's files), then ``OUT/summary.json`` (headline numbers,
runtime, :func:`.checks.checks`) and ``OUT/index.html``.

Adding a table or figure: a ``table_<name>`` in :mod:`mdjax.reproduce.tables` listed in its
``TABLES`` (or a ``fig_<name>`` in :data:`mdjax.reproduce.figures.FIGURES`) appears in ``OUT/tables``
(``OUT/figures``) and in ``index.html``; a new kind of output is one :func:`register_output`.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

from mdjax.io import write_json
from mdjax.reproduce.checks import checks
from mdjax.reproduce.config import ReproduceConfig
from mdjax.reproduce.html import write_index

#: name -> ``writer(out: Path) -> list[Path]`` of files it wrote (``.csv`` tables and ``.png`` figures are
#: shown in ``index.html``); run in order by :func:`stage_report`.
OUTPUTS: dict[str, Callable[[Path], list]] = {}


def register_output(name: str):
    """Decorator adding a writer ``fn(out) -> paths`` to :data:`OUTPUTS`."""
    def deco(fn):
        OUTPUTS[name] = fn
        return fn

    return deco


@register_output("tables")
def _tables(out: Path) -> list:
    from mdjax.reproduce.tables import write_tables

    return list(write_tables(out / "results", out / "tables"))


@register_output("figures")
def _figures(out: Path) -> list:
    from mdjax.reproduce.figures import write_figures

    return list(write_figures(out / "results", out / "bench", out / "figures"))


@register_output("composition")
def _composition(out: Path) -> list:
    """The benchmark's task composition by target room, with MatterDoor's counts beside it
    (:mod:`mdjax.synthdoor.composition`): ``tables/composition.{md,json,csv}``."""
    import csv
    import io

    from mdjax.io import atomic_write_text
    from mdjax.synthdoor.composition import write_composition

    tables = out / "tables"
    comp = json.loads(Path(write_composition(out / "bench", tables)["json"]).read_text())
    cols = ("queries", "gt_queries", "instances", "visible_dropped", "partially_in_crop", "not_in_crop")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("room",) + cols + ("matterdoor_queries", "matterdoor_gt_queries", "matterdoor_instances"))
    for r, row in comp["by_room"].items():
        m = comp["matterdoor"][r]
        w.writerow((r,) + tuple(row[c] for c in cols) + (m["queries"], m["gt_queries"], m["instances"]))
    atomic_write_text(tables / "composition.csv", buf.getvalue())
    return [tables / "composition.csv", tables / "composition.md", tables / "composition.json"]


@register_output("gate")
def _gate_files(out: Path) -> list:
    gate = out / "results" / "gate"
    return sorted(gate.glob("*.csv")) + sorted(gate.glob("*.png")) if gate.is_dir() else []


def summary_json(out: Path, cfg: ReproduceConfig, runtime: dict) -> dict:
    """``OUT/summary.json``: headline generative and planning numbers, runtime, checks."""
    from mdjax.generative import summary_intervals

    res = out / "results"
    gen = {}
    for method in cfg.methods:
        f = res / "gen" / f"{method}.json"
        if not f.is_file():
            continue
        r = json.loads(f.read_text())
        agg = r["aggregate"]
        ki = len(r["K"]) - 1                       # K = N
        ti = r["tau"].index(1.0)
        gen[method] = {"p_det": agg["p_det"], "mOPR@1m": agg["mOPR"][ki][ti], "bOPR@1m": agg["bOPR"][ki][ti],
                       "bOPR@1m_K1": agg["bOPR"][0][ti], "chamfer": agg["chamfer"], "energy": agg["energy"],
                       "D_sem": agg["D_sem"], "D_sem_uniform": agg["D_sem_uniform"], "num_samples": r["num_samples"],
                       "num_tasks": agg["num_tasks"],
                       # per-metric intervals (mOPR/bOPR at K = N, tau = 1 m): mc_worlds and tasks (clustered)
                       "intervals": summary_intervals(r, k_index=ki, tau_index=ti)}
    from mdjax import planning as P
    from mdjax.reproduce.config import PLAN_SOURCE

    plan, paired, plan_calibration, plan_sensitivity = {}, {}, None, None
    pf = res / "plan.json"
    if pf.is_file():
        p = json.loads(pf.read_text())
        for m, row in p["summary"]["means"].items():
            plan[m] = {"p_tgt": row["p_tgt"], "p_coll": row["p_coll"], "d_tgt": row["d_tgt"],
                       "d_traj": row["d_traj"], "chi_gt": row["chi_gt"], "C_f": row["c_f"],
                       "safe_reach": row["safe_reach"], **P.headline_fields(p["summary"], m)}
        paired = {k: {f: v["bootstrap"][f] for f in ("p_tgt", "p_coll")} for k, v in p["summary"]["paired"].items()}
        plan_calibration = P.calibration(p["tasks"], method=PLAN_SOURCE)
        plan_sensitivity = p["summary"].get("roadmap_sensitivity")
    by_sampler, lam_check = _by_sampler_and_lambda(res)
    summary = {"config": cfg.to_json(), "gen": gen, "plan": plan, "plan_paired_bootstrap": paired,
               "plan_calibration": plan_calibration, "plan_roadmap_sensitivity": plan_sensitivity,
               "plan_by_sampler": by_sampler, "runtime": runtime,
               "checks": checks(gen, plan, paired) + [lam_check]}
    from mdjax.provenance import stamp

    inputs = {f.relative_to(out).as_posix(): f for f in sorted((res / "gen").glob("*.json"))}
    for f in (pf, res / "plan_by_sampler.json"):
        if f.is_file():
            inputs[f.relative_to(out).as_posix()] = f
    summary = stamp(summary, command="mdjax reproduce", settings=cfg.to_json(), inputs=inputs)
    write_json(out / "summary.json", summary)
    return summary


def _by_sampler_and_lambda(res: Path) -> tuple[dict, dict]:
    """``(plan_by_sampler headline per source, the λ-sweep check)`` (:func:`.checks.lambda_monotone_check`)."""
    import importlib

    from mdjax import planning as P
    from mdjax.reproduce import common as C

    CK = importlib.import_module("mdjax.reproduce.checks")
    results = C.load_results(res)
    by_sampler = {}
    for src, d in ((results.get("plan_by_sampler") or {}).get("sources") or {}).items():
        by_sampler[src] = {"num_worlds": d.get("num_worlds"), "seconds": d.get("seconds"),
                           **P.headline_fields(d["summary"], "ours")}
    vals, ctx = C.lambda_values(results, [s for _, s in CK.LAMBDA_SOURCES])
    return by_sampler, CK.lambda_monotone_check(vals, ctx)


def _side_writers() -> list[str]:
    """The writers :func:`stage_report` runs in a spawned process beside the others: the figures (CPU-bound
    matplotlib that reads only ``results/`` and ``bench/``: ~6 s of a quick run's ~10 s report, while the
    main process runs the recordings' roadmap rebuilds), when this module's writer is the registered one
    and there is a second CPU."""
    from mdjax.resources import usable_cpus

    return ["figures"] if usable_cpus() >= 2 and OUTPUTS.get("figures") is _figures else []


def _run_writer(name: str, out: str) -> list[str]:
    """A registered writer in a fresh process (:func:`_side_writers`); its files as strings."""
    return [str(p) for p in OUTPUTS[name](Path(out))]


def stage_report(out: Path, cfg: ReproduceConfig, runtime: dict) -> dict:
    """Runs every :data:`OUTPUTS` writer (:func:`_side_writers` in a spawned process beside the rest), then
    writes ``summary.json`` and ``index.html``. The files are listed in :data:`OUTPUTS` order either way."""
    side = _side_writers()
    written: dict[str, list] = {}
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) if side else None
    try:
        futures = {name: pool.submit(_run_writer, name, str(out)) for name in side}
        for name, fn in OUTPUTS.items():
            if name not in futures:
                written[name] = list(fn(out))
        for name, fut in futures.items():
            try:
                written[name] = fut.result()
            except BrokenProcessPool:   # the child could not start (e.g. an unguarded __main__): here instead
                written[name] = list(OUTPUTS[name](out))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    files = [Path(p) for name in OUTPUTS for p in written[name]]
    summary = summary_json(out, cfg, runtime)
    write_index(out, summary, [p for p in files if p.suffix == ".csv"], [p for p in files if p.suffix == ".png"])
    return summary

from mdjax.reproduce import anytime, recordings  # noqa: E402  (writers kept outside this module)

OUTPUTS.update({anytime.NAME: anytime.write_anytime, recordings.NAME: recordings.write_recordings})
