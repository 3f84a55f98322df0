"""The reproduce pipeline: :data:`STAGES`, run in order by :func:`reproduce`.

Each stage is a function of a :class:`Run` (the run directory, its configuration, the benchmark once
loaded, the runtime record) that reads files under ``OUT`` and writes files under ``OUT``; each is
resumable (a finished unit of work is a file written atomically and never recomputed):

1. ``bench`` — :func:`.generation.stage_bench`: ``OUT/bench``.
2. ``gen`` — :func:`.generation.stage_gen`: per source and shard, ``state/gen/<method>/shard_<k>.npz``
   and the plan shards ``state/plan/shard_<k>.json``.
3. ``merge`` — :func:`.merge.stage_merge`: ``results/gen/<method>.json``.
4. ``gate`` — :func:`.gate.stage_gate`: ``results/gate``.
5. ``plan`` — :func:`.merge.merge_plans`: ``results/plan.json`` (after the gate: each task carries its
   gate group).
6. ``report`` — :func:`.report.stage_report`: tables, figures, ``summary.json``, ``index.html``.

Adding a stage is one :class:`Stage` inserted in :data:`STAGES`; adding a table, figure or other
output of the report is one entry of :data:`mdjax.reproduce.report.OUTPUTS` (or of ``TABLES`` /
``FIGURES``); adding a sampler is one registered world source (:mod:`mdjax.sources`).

A run directory remembers its configuration (``state/config.json``); resuming with other settings is
refused with the differing fields named (start a new ``OUT`` or pass ``force=True`` to discard the old
state).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from mdjax.io import write_json
from mdjax.reproduce.config import PLAN_METHODS, ReproduceConfig, check_state


@dataclasses.dataclass
class Run:
    """What the stages share: the run directory, settings, the benchmark once loaded, the runtime record."""

    out: Path
    cfg: ReproduceConfig
    progress: bool
    log: Callable[[str], None]
    runtime: dict
    tasks: list | None = None
    contexts: dict | None = None
    gate: dict | None = None
    summary: dict | None = None
    workers: int = 1

    def save_runtime(self) -> None:
        write_json(self.out / "state" / "runtime.json", self.runtime)


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    fn: Callable[[Run], None]


def _bench(run: Run) -> None:
    from mdjax.reproduce.generation import stage_bench
    from mdjax.synthdoor.sampler import load_benchmark

    t0 = time.perf_counter()
    man = stage_bench(run.out, run.cfg, progress=run.progress)
    run.runtime["bench_s"] = man.get("seconds", time.perf_counter() - t0)
    run.log(f"bench: {man['contexts']} contexts, {man['queries']} queries, {man['tasks']} tasks")
    run.tasks, run.contexts = load_benchmark(run.out / "bench")


def _gen(run: Run) -> None:
    from mdjax.reproduce.workers import run_sources

    t0 = time.perf_counter()
    run_sources(run.out, run.cfg, run.tasks, run.contexts, workers=run.workers, progress=run.progress)
    run.runtime["gen_stage_wall_s_this_call"] = time.perf_counter() - t0
    run.runtime["gen_workers_this_call"] = run.workers
    run.save_runtime()


def _merge(run: Run) -> None:
    from mdjax.reproduce.merge import stage_merge

    run.runtime["compute_s"] = stage_merge(run.out, run.cfg, run.tasks)
    run.log("merged results")


def _gate(run: Run) -> None:
    from mdjax.reproduce.gate import stage_gate

    run.gate = stage_gate(run.out, run.cfg, progress=run.progress)


def _plan(run: Run) -> None:
    from mdjax.reproduce.gate import gate_groups
    from mdjax.reproduce.merge import merge_plans

    if not run.cfg.plan:
        return
    groups = gate_groups(run.out) if run.gate is not None else None
    p, run.runtime["compute_s"]["plan"] = merge_plans(run.out, run.cfg, run.tasks, gate_groups=groups)
    rts = [r["runtime_s"] for r in p["tasks"]]
    run.runtime["plan_per_task_s"] = {
        "roadmap_build": float(np.mean([r["roadmap_build"] for r in rts])),
        **{m: {k: float(np.mean([r[m][k] for r in rts])) for k in rts[0][m]} for m in PLAN_METHODS if m in rts[0]},
        "wall": float(np.mean([r.get("wall_s", np.nan) for r in p["tasks"]])),
    }


def _report(run: Run) -> None:
    from mdjax.reproduce.report import stage_report

    run.summary = stage_report(run.out, run.cfg, run.runtime)


#: The stages, in order (module docstring).
STAGES: list[Stage] = [Stage("bench", _bench), Stage("gen", _gen), Stage("merge", _merge), Stage("gate", _gate),
                       Stage("plan", _plan), Stage("report", _report)]


def reproduce(out, cfg: ReproduceConfig = ReproduceConfig(), *, force: bool = False, progress: bool = True,
              log: Callable[[str], None] | None = None, stages=None, workers: int = 1) -> dict:
    """Runs :data:`STAGES` (module docstring); returns the summary (also ``OUT/summary.json``).

    ``workers``: processes for the gen stage (:mod:`mdjax.reproduce.workers`; ``0``: one per CPU as
    memory allows). Not a setting of the run: the files are the same for any count, so a run may be
    resumed with another.

    ``stages`` (default :data:`STAGES`) replaces the list, e.g. to run a prefix of it. ``OUT``
    is locked for the run (:class:`mdjax.runlock.RunLock`): a second process on it is refused
    with the holder's pid, and ``OUT`` naming a file is refused before any work.
    """
    from mdjax import validate
    from mdjax.runlock import RunLock

    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0:
        validate.fail("workers", "a count >= 0 (0: one per CPU as memory allows)", workers)
    with RunLock(out, field="--out"):
        return _reproduce(Path(out), cfg, force=force, progress=progress, log=log, stages=stages, workers=workers)


def _reproduce(out: Path, cfg: ReproduceConfig, *, force: bool, progress: bool, log, stages, workers: int) -> dict:
    if workers == 0:
        from mdjax.reproduce.workers import auto_workers

        workers = auto_workers(len(cfg.methods))
    out.mkdir(parents=True, exist_ok=True)
    check_state(out, cfg, force)
    rt_path = out / "state" / "runtime.json"
    run = Run(out, cfg, progress, log or (lambda s: print(s, file=sys.stderr)),
              json.loads(rt_path.read_text()) if rt_path.is_file() else {}, workers=int(workers))
    t_all = time.perf_counter()
    stage_s = run.runtime.setdefault("stages_s_this_call", {})
    for stage in STAGES if stages is None else stages:
        if stage.name == "report":
            run.runtime["total_wall_s_this_call"] = time.perf_counter() - t_all
        t0 = time.perf_counter()
        stage.fn(run)
        stage_s[stage.name] = time.perf_counter() - t0
    run.save_runtime()
    return run.summary
