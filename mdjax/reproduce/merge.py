"""Merge stage of a reproduce run: generative shards → ``results/gen/<method>.json``
(:func:`mdjax.generative.pool_seed_reports`: a replicated source's seeds averaged, its intervals computed
once on the pooled draws; a deterministic source without Monte-Carlo intervals), plan shards →
``results/plan.json`` (:func:`mdjax.planning.summarize`, each task with its gate group), by-sampler
plan shards → ``results/plan_by_sampler.json`` (:func:`merge_plans_by_sampler`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from mdjax.io import write_json
from mdjax.provenance import stamp
from mdjax.reproduce.config import (
    PLAN_SOURCE,
    ReproduceConfig,
    gen_shard_path,
    load_npz,
    plan_by_sampler_path,
    plan_shard_path,
    plans_by_sampler,
    shards,
)
from mdjax.reproduce.generation import gen_config, plan_config, registered_metrics
from mdjax.tasks import Task


def _concat(files: Sequence[Path]) -> dict:
    """Concatenates shard statistics along the task axis (``seconds`` are summed)."""
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ValueError(f"state: shard files missing ({missing[:3]}...); run the gen stage again")
    parts = [load_npz(f) for f in files]
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "seconds"}
    out["seconds"] = np.sum([p["seconds"] for p in parts], axis=0)
    return out


def stage_merge(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task]) -> dict:
    """Writes ``results/gen/<method>.json``; returns compute seconds per method."""
    import dataclasses

    from mdjax.generative import pool_seed_reports
    from mdjax.sources import SOURCES

    state = out / "state"
    res = out / "results"
    ranges = shards(len(tasks), cfg.shard_tasks)
    seconds = {}
    for method in cfg.methods:
        gcfg = gen_config(method, cfg).validated(cfg.samples_of(method))
        if SOURCES.get(method).deterministic:     # one hypothesis tiled to N: no Monte-Carlo interval
            gcfg = dataclasses.replace(gcfg, deterministic=True)
        replicated = SOURCES.get(method).replicated
        stats_list, sec, inputs = [], np.zeros(2), {}
        for u in cfg.replicates_of(method):
            files = [gen_shard_path(state, method, s, u, replicated=replicated) for s in range(len(ranges))]
            inputs.update({f.relative_to(out).as_posix(): f for f in files})
            st = _concat(files)
            sec += st.pop("seconds")
            stats_list.append(st)
        rep = pool_seed_reports(tasks, stats_list, gcfg, registered_metrics())
        rep["method"] = method
        rep["num_samples"] = cfg.samples_of(method)
        seconds[method] = {"worlds": float(sec[0]), "metrics": float(sec[1])}
        rep["seconds"] = seconds[method]
        rep = stamp(rep, command="mdjax reproduce", inputs=inputs,
                    settings={"method": method, "gen_config": gcfg, "reproduce": cfg.to_json()})
        write_json(res / "gen" / f"{method}.json", rep)
    return seconds


def rename_plan_methods(obj):
    """``mdjax.planning``'s name of its all-worlds prior (``ours``, also in ``ours_vs_<b>``) → the name of
    the source of those worlds (:data:`.config.PLAN_SOURCE`), in keys and string values, recursively."""
    def name(x):
        if x == "ours":
            return PLAN_SOURCE
        if isinstance(x, str) and x.startswith("ours_vs_"):
            return PLAN_SOURCE + x[4:]
        return x

    if isinstance(obj, dict):
        return {name(k): rename_plan_methods(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(rename_plan_methods(v) for v in obj)
    return name(obj)


def merge_plans(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task], *, gate_groups: dict | None = None
                ) -> tuple[dict, float]:
    """Concatenates plan shards, summarises them (:func:`mdjax.planning.summarize`), names the
    all-worlds prior by its source (:func:`rename_plan_methods`), adds each task's gate group and
    writes ``results/plan.json``; returns it and the planning compute seconds."""
    from mdjax import planning as P

    results, secs, inputs = [], 0.0, {}
    for s in range(len(shards(len(tasks), cfg.shard_tasks))):
        f = plan_shard_path(out / "state", s)
        inputs[f.relative_to(out).as_posix()] = f
        d = json.loads(f.read_text())
        results += d["tasks"]
        secs += d["seconds"]
    raw = json.loads(json.dumps(results))          # before renaming (the by-sampler merge reads "ours")
    summary = rename_plan_methods(P.summarize(results))
    per_prior = [r.get("per_prior") for r in results]
    if per_prior and all(x is not None for x in per_prior):  # baselines on their own C_F roadmaps
        summary["roadmap_sensitivity"] = rename_plan_methods(P.roadmap_sensitivity(results, per_prior))
    results = rename_plan_methods(results)
    for r in results:
        r["gate_group"] = (gate_groups or {}).get(r["task_id"])
    plan = {"config": plan_config(cfg).to_json(), "tasks": results, "summary": summary}
    plan = stamp(plan, command="mdjax reproduce", inputs=inputs,
                 settings={"plan_config": plan["config"], "reproduce": cfg.to_json()})
    write_json(out / "results" / "plan.json", plan)
    merge_plans_by_sampler(out, cfg, tasks, main_results=raw)
    return plan, secs


def _own_rows_of_main(r: dict) -> dict:
    """A main plan shard's task (``ours`` = all :data:`PLAN_SOURCE` worlds on the shared roadmap, which is
    built on those worlds) reduced to what a by-sampler run of the same source computes: ``ours`` and the
    GT oracle (``plan_task(..., methods=("ours",))`` on the same worlds gives these same results; tested)."""
    import copy

    from mdjax.reproduce.generation import _compact_plan

    keep = {k: v for k, v in r.items() if k not in ("per_prior", "methods", "runtime_s")}
    keep["methods"] = {m: copy.deepcopy(r["methods"][m]) for m in ("ours", "gt_oracle")}
    keep["runtime_s"] = {k: v for k, v in r["runtime_s"].items() if k in ("roadmap_build", "ours", "gt_oracle",
                                                                         "ours_heldout")}
    keep["source"] = PLAN_SOURCE
    return _compact_plan(keep)


def merge_plans_by_sampler(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task], *,
                           main_results: Sequence[dict]) -> dict:
    """``results/plan_by_sampler.json``: per source of :func:`.config.plans_by_sampler`, its own planning
    results (all-worlds prior, roadmap on its own worlds; :data:`PLAN_SOURCE`'s are the main shards' ``ours``)
    and their :func:`mdjax.planning.summarize` (cluster bootstrap over contexts, every interval labelled
    with what it covers). Keys are source names; within a source the prior is named ``ours``."""
    from mdjax import planning as P

    srcs = plans_by_sampler(cfg)
    res, inputs = {}, {}
    n_shards = len(shards(len(tasks), cfg.shard_tasks))
    for src in srcs:
        if src == PLAN_SOURCE:
            results, secs = [_own_rows_of_main(r) for r in main_results], None
        else:
            results, secs = [], 0.0
            for s in range(n_shards):
                f = plan_by_sampler_path(out / "state", src, s)
                if not f.is_file():
                    raise ValueError(f"state: plan shard missing ({f}); run the gen stage again")
                inputs[f.relative_to(out).as_posix()] = f
                d = json.loads(f.read_text())
                results += d["tasks"]
                secs += d["seconds"]
        res[src] = {"num_worlds": results[0]["num_worlds"] if results else None, "seconds": secs,
                    "summary": P.summarize(results), "tasks": results}
    doc = {"config": plan_config(cfg).to_json(), "sources": res,
           "note": ("each source planned on with its own worlds: that sampler's all-worlds prior ('ours') on the "
                    "shared roadmap built on its own worlds' C_F (the deployed pipeline); sources that do not fuse "
                    "the visible cloud get it fused; a deterministic source (one world) has no held-out p_plan")}
    doc = stamp(doc, command="mdjax reproduce", inputs=inputs,
                settings={"plan_config": doc["config"], "reproduce": cfg.to_json()})
    write_json(out / "results" / "plan_by_sampler.json", doc)
    return doc
