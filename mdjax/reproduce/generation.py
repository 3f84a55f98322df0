"""Generation and evaluation stages of a reproduce run.

* :func:`stage_bench` — the SynthDoor benchmark into ``OUT/bench`` (its ``manifest.json``, written
  last, marks it done).
* :func:`stage_gen` — per world source and shard of tasks: the source's worlds
  (:func:`method_worlds`, through :data:`mdjax.sources.SOURCES`), the per-sample kernels
  (:func:`mdjax.generative.per_sample_statistics`) into ``state/gen/<method>/shard_<k>.npz``; the
  planner's source (:data:`.config.PLAN_SOURCE`) also plans every task of the shard with the four
  planning priors (``state/plan/shard_<k>.json``) from the same worlds, so its worlds are sampled once
  and never stored whole. Every other source of :func:`.config.plans_by_sampler` is planned on with its own
  worlds (:func:`plan_by_sampler_shard`: that sampler's all-worlds prior, the roadmap built on its own
  worlds' floors, ``state/plan_by_sampler/<method>/shard_<k>.json``). A finished shard is a file written
  atomically and never recomputed.

A deterministic source (one hypothesis) is evaluated on its one world and its per-sample statistics
are tiled to N — identical to evaluating N copies, since every statistic is per sample — and never
counted as N draws. Chamfer is the grid form (voxel centroids at ``chamfer_voxel`` = 0.20 m, the
kernel's default: a-priori error <= 3*sqrt(3)*h, observed 0.01-0.03 m on room clouds) for sources that
emit scene geometry (``scene``); the others have no Chamfer ("--").
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from mdjax.io import write_json
from mdjax.reproduce.config import (
    PLAN_SOURCE,
    ReproduceConfig,
    context_of,
    gen_shard_path,
    plan_by_sampler_path,
    plan_shard_path,
    plans_by_sampler,
    progress_bar,
    save_npz,
    shards,
)
from mdjax.tasks import Task
from mdjax.worlds import pad_clouds


def stage_bench(out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict:
    """Generates ``OUT/bench`` unless its manifest says it is done with these settings."""
    from mdjax.synthdoor.generator import GENERATOR_VERSION, GeneratorConfig, write_benchmark

    bench = out / "bench"
    man = bench / "manifest.json"
    gcfg = GeneratorConfig(width=cfg.width, height=cfg.height)
    if man.is_file():
        m = json.loads(man.read_text())
        if (m.get("contexts") == cfg.contexts and m.get("seed") == cfg.seed
                and m.get("generator") == GENERATOR_VERSION and m.get("config") == dataclasses.asdict(gcfg)):
            return m
        if (out / "state" / "gen").exists():
            raise ValueError(f"out: {bench} was made by another generator version or settings than the "
                             f"results in {out / 'state'}; use another --out or --force")
    return write_benchmark(bench, contexts=cfg.contexts, seed=cfg.seed, config=gcfg, progress=progress)



def method_worlds(method: str, task: Task, rec: dict, t: int, cfg: ReproduceConfig, *, replicate: int = 0
                  ) -> list[np.ndarray]:
    """The worlds of one source for one task (each f32[M_i 4]; one world for a deterministic source).

    ``t`` is the task's global index: the source draws from ``SeedSequence([seed, t])`` (replicate
    ``u > 0`` of a replicated source: ``SeedSequence([seed, t, u])``), the same as ``mdjax synthdoor sample``.
    """
    from mdjax.sources import SOURCES

    key = [int(cfg.seed), int(t)] + ([int(replicate)] if replicate else [])
    rng = np.random.default_rng(np.random.SeedSequence(key))
    return SOURCES.worlds(method, task, rec, cfg.samples_of(method), rng, max_points=cfg.max_points)


def pack_tasks(per_task: Sequence[Sequence[np.ndarray]], minimum: int = 0) -> np.ndarray:
    """Pads to ``f32[T N M 4]`` with M a bucketed size ≥ ``minimum``: a run keeps a running
    maximum per method, so consecutive shards share one shape (one compile per kernel)."""
    from mdjax_kernels.common import bucket_size

    m = max(bucket_size(max(1, max(len(w) for ws in per_task for w in ws))), minimum)
    return np.stack([pad_clouds(ws, m) for ws in per_task])


def gen_config(method: str, cfg: ReproduceConfig):
    """The :class:`mdjax.generative.GenConfig` of a source: the paper's K below N, and N; the paper's τ."""
    from mdjax.generative import PAPER_KS, PAPER_TAUS, GenConfig
    from mdjax.sources import SOURCES

    n = cfg.samples_of(method)
    ks = tuple(k for k in PAPER_KS if k < n) + (n,)
    return GenConfig(ks=ks, taus=PAPER_TAUS, chamfer="grid" if SOURCES.get(method).scene else "none",
                     chamfer_voxel=cfg.chamfer_voxel)


def registered_metrics():
    from mdjax.registry import METRICS

    return tuple(METRICS)


def stats(tasks: Sequence[Task], points: np.ndarray, gcfg, num_samples: int, gt_size: int | None = None) -> dict:
    """Per-sample statistics ``[T N ...]``; a single world per task is tiled to ``num_samples``."""
    from mdjax.generative import per_sample_statistics
    from mdjax.worlds import Worlds

    metrics = registered_metrics()
    if points.shape[1] == 1 and any(m.level == "task" for m in metrics):
        points = np.repeat(points, num_samples, axis=1)   # a task-level metric may depend on N
    one = points.shape[1] == 1
    st = per_sample_statistics(tasks, Worlds.from_numpy(points, on_device=False), dataclasses.replace(gcfg, ks=(1,)) if one
                               else gcfg.validated(points.shape[1]), metrics, progress=False, gt_size=gt_size)
    st.pop("_chunks_run", None)
    st.pop("_devices", None)
    if one and num_samples > 1:
        st = {k: np.repeat(v, num_samples, axis=1) if v.ndim >= 2 else v for k, v in st.items()}
    return st


def _qualitative(task: Task, rec: dict, worlds: Sequence[np.ndarray], rng: np.random.Generator) -> dict:
    xy = np.concatenate([w[np.round(w[:, 3]) == task.label, :2] for w in worlds] + [np.zeros((0, 2), np.float32)])
    if len(xy) > 20_000:
        xy = xy[np.sort(rng.choice(len(xy), 20_000, replace=False))]
    return {"target_xy": xy.astype(np.float32), "gt_box": task.gt_boxes[0].astype(np.float32),
            "polygon": task.search_volume.polygon.astype(np.float32),
            "hidden_polygon": np.asarray(rec["hidden_polygon"], np.float32),
            "start": np.asarray(task.start, np.float32)}


def plan_config(cfg: ReproduceConfig):
    from mdjax.planning import PlanConfig

    return PlanConfig(num_nodes=cfg.plan_nodes, k=cfg.plan_k, seed=cfg.seed)


def _plan_shard(tasks, recs, worlds_per_task, offsets, pcfg, minimum: int = 0) -> list[dict]:
    from mdjax.planning import plan_task

    out = []
    for task, rec, ws, t in zip(tasks, recs, worlds_per_task, offsets):
        t0 = time.perf_counter()
        pts = pack_tasks([ws], minimum)[0]
        r = plan_task(task, pts, task.gt_points, visible=rec["visible_points"], config=pcfg, task_index=t)
        r["wall_s"] = time.perf_counter() - t0
        r.update(room=task.room, object=task.object, split=task.split, context=context_of(task.task_id))
        r["per_prior"] = _per_prior_plan(task, rec, pts, t, pcfg)
        out.append(r)
    return out


def _per_prior_plan(task, rec, worlds, t: int, pcfg) -> dict:
    """The baselines and the GT oracle again, each on a roadmap in its own C_F (``roadmap="per_prior"``,
    same sampler, seed and parameters; Ours is unchanged by the option), for the roadmap sensitivity
    table (:func:`mdjax.planning.roadmap_sensitivity`); paths and poses dropped to keep plan.json small."""
    from mdjax.planning import plan_task

    t0 = time.perf_counter()
    cfg = dataclasses.replace(pcfg, roadmap="per_prior", holdout=0.0)
    r = plan_task(task, worlds, task.gt_points, visible=rec["visible_points"], config=cfg, task_index=t,
                  methods=("uniform", "one_sample", "gt_oracle"))
    _compact_plan(r)
    r.update(wall_s=time.perf_counter() - t0, context=context_of(task.task_id))
    return r


def _compact_plan(r: dict) -> dict:
    """A plan_task result without paths and poses (kept small; the replay metrics stay)."""
    for m in r["methods"].values():
        m.pop("poses", None)
        m.pop("path", None)
        h = m.get("p_plan_heldout")
        if isinstance(h, dict):
            h.pop("path", None)
            h.pop("heldout_worlds", None)
    return r


#: The planner's refusals to build the shared roadmap on a source's worlds, and the no-path reason of each:
#: the start pose collides in every world (fill baselines fill the search volume), or no floor of these
#: worlds lies inside the search polygon (box baselines whose visible floor misses it).
NO_ROADMAP = {"start: expected a pose free in at least one world":
              "the start pose collides in every world of this source",
              "worlds (C_F): expected floor-labelled points":
              "empty C_F (no floor of this source's worlds inside the search polygon)"}


def _no_roadmap_plan(task, rec, pts: np.ndarray, t: int, pcfg, reason: str) -> dict:
    """The plan of a source on whose worlds plan_task refuses to build the shared roadmap (:data:`NO_ROADMAP`):
    no path in any world, so the robot stays at the start, as plan_task's no-path rule says. The
    stay-at-start GT replay is taken from plan_task's ``one_sample`` prior under ``roadmap="per_prior"`` (its
    one world is this source's first, which has the same defect, so it has no path and is replayed as the
    one-pose trajectory); renamed ``ours``, with N, p_plan_in_sample = 0/N and, for N >= 2, the held-out
    record of a planning part without a path (0 of n_h, as plan_task writes it)."""
    from mdjax import bounds
    from mdjax.planning import holdout_split, plan_task

    n = int(pts.shape[0])
    cfg = dataclasses.replace(pcfg, roadmap="per_prior", holdout=0.0)
    r = plan_task(task, pts, task.gt_points, visible=rec["visible_points"], config=cfg, task_index=t,
                  methods=("one_sample",))
    o = r["methods"].pop("one_sample")
    if o["path_found"]:
        raise AssertionError(f"task {task.task_id}: a path from a start that collides in every world")
    o.update(no_path_reason=reason, num_worlds=n, count=0,
             p_plan_in_sample={"value": 0.0, "count": 0, "n": n, "optimistic": True}, p_plan_heldout=None,
             p_plan_heldout_undefined="N < 2 or holdout = 0")
    split = holdout_split(n, pcfg.holdout, pcfg.seed)
    if split is not None:
        n_h = len(split[1])

        def iv(method):
            return {**bounds.interval(0, n_h, method=method, delta=pcfg.delta).to_json(), "covers": "mc_worlds"}

        o["p_plan_heldout"] = {
            "path_found": False, "no_path_reason": reason, "n_plan": int(len(split[0])), "n_heldout": n_h,
            "holdout": float(pcfg.holdout), "count": 0, "value": 0.0, "hoeffding": iv("hoeffding"),
            "clopper_pearson": iv("clopper_pearson"),
            "planning_part_in_sample": {"value": 0.0, "count": 0, "n": int(len(split[0])), "optimistic": True},
            "metrics": dict(o["metrics"]), "runtime_s": {}}
        o["p_plan_heldout_undefined"] = None
    r["methods"] = {"ours": o, **r["methods"]}
    rt = r["runtime_s"]
    rt["ours"] = rt.pop("one_sample")
    r.update(num_worlds=n, no_roadmap=reason)
    return r


def plan_by_sampler_shard(method: str, tasks, recs, worlds_per_task, offsets, pcfg) -> list[dict]:
    """One source's own planning of a shard: :func:`mdjax.planning.plan_task` with ``methods=("ours",)`` on
    the source's worlds (its all-worlds prior; the shared roadmap is built on those worlds' C_F, so on their
    floors), GT replay by the GT oracle plan_task always runs. A source that does not fuse the visible cloud
    itself (``fuse_visible`` False: box, fill and GT baselines) gets it fused here, as plan_task requires of
    its worlds. A deterministic source has one world: ``p_plan_heldout`` is null (no split of one world)."""
    from mdjax.planning import plan_task
    from mdjax.sources import SOURCES, visible_rows

    fuse = not SOURCES.get(method).fuse_visible
    out = []
    for task, rec, ws, t in zip(tasks, recs, worlds_per_task, offsets):
        t0 = time.perf_counter()
        if fuse:
            vis = visible_rows(rec)
            ws = [np.concatenate([w, vis]) for w in ws]
        pts = pack_tasks([ws])[0]
        try:
            r = plan_task(task, pts, task.gt_points, visible=rec["visible_points"], config=pcfg, task_index=t,
                          methods=("ours",))
        except ValueError as e:
            reason = next((v for k, v in NO_ROADMAP.items() if str(e).startswith(k)), None)
            if reason is None:
                raise
            r = _no_roadmap_plan(task, rec, pts, t, pcfg, reason)
        r = _compact_plan(r)
        r["wall_s"] = time.perf_counter() - t0
        r.update(room=task.room, object=task.object, split=task.split, context=context_of(task.task_id),
                 source=method)
        out.append(r)
    return out


@dataclasses.dataclass(frozen=True)
class _GenRun:
    """What every source's pass over the shards shares (computed once from the settings and tasks)."""

    ranges: tuple
    pcfg: object
    qual_ids: frozenset
    gt_size: int
    by_sampler: frozenset


def _gen_run(cfg: ReproduceConfig, tasks: Sequence[Task]) -> _GenRun:
    from mdjax_kernels.common import bucket_size

    return _GenRun(tuple(shards(len(tasks), cfg.shard_tasks)), plan_config(cfg) if cfg.plan else None,
                   frozenset(_qualitative_ids(tasks, cfg.qualitative)),
                   bucket_size(max(len(t.gt_points) for t in tasks)),
                   frozenset(set(plans_by_sampler(cfg)) - {PLAN_SOURCE}))


def _pending(state: Path, cfg: ReproduceConfig, method: str, g: _GenRun) -> tuple[list, int]:
    """The shards of ``method`` not yet on disk (each with what it still needs), and its shard count."""
    from mdjax.sources import SOURCES

    runs = cfg.replicates_of(method)
    replicated = SOURCES.get(method).replicated
    todo = []
    for s, (lo, hi) in enumerate(g.ranges):
        for u in runs:
            f = gen_shard_path(state, method, s, u, replicated=replicated)
            p = plan_shard_path(state, s)
            need_plan = method == PLAN_SOURCE and cfg.plan and not p.is_file()
            q = plan_by_sampler_path(state, method, s)
            need_own = method in g.by_sampler and u == 0 and not q.is_file()   # replicate 0's worlds
            if not f.is_file() or need_plan or need_own:
                todo.append((s, lo, hi, u, f, p, need_plan, q, need_own))
    return todo, len(g.ranges) * len(runs)


def gen_method(out: Path, cfg: ReproduceConfig, method: str, tasks: Sequence[Task], contexts: dict, g: _GenRun,
               on_shard=None) -> float:
    """One source's pending shards, in shard order (worlds → statistics, plans), each file written
    atomically; ``on_shard()`` after each. The padded size M is a running maximum over this source's
    shards, so the shapes (and the numbers) do not depend on which process runs the source.
    Then drops the compiled kernels if enough have accumulated (:func:`drop_compiled`). Returns seconds."""
    state = out / "state"
    todo, _ = _pending(state, cfg, method, g)
    m_run, seconds = 0, 0.0
    for s, lo, hi, u, f, p, need_plan, q, need_own in todo:
        t0 = time.perf_counter()
        sub = list(tasks[lo:hi])
        recs = [contexts[context_of(t.task_id)] for t in sub]
        ws = [method_worlds(method, t, r, lo + i, cfg, replicate=u) for i, (t, r) in enumerate(zip(sub, recs))]
        t_worlds = time.perf_counter() - t0
        pts = pack_tasks(ws, m_run)
        m_run = pts.shape[2]
        if not f.is_file():
            st = stats(sub, pts, gen_config(method, cfg), cfg.samples_of(method), g.gt_size)
            st["seconds"] = np.array([t_worlds, time.perf_counter() - t0 - t_worlds])
            save_npz(f, st)
        if method == PLAN_SOURCE:
            for i, t in enumerate(sub):
                if t.task_id in g.qual_ids:
                    rng = np.random.default_rng(lo + i)
                    save_npz(out / "results" / "qualitative" / f"{t.task_id}.npz",
                             _qualitative(t, recs[i], ws[i], rng))
        if need_plan:
            t1 = time.perf_counter()
            plans = _plan_shard(sub, recs, ws, range(lo, hi), g.pcfg, m_run)
            write_json(p, {"tasks": plans, "seconds": time.perf_counter() - t1})
        if need_own:
            t1 = time.perf_counter()
            plans = plan_by_sampler_shard(method, sub, recs, ws, range(lo, hi), g.pcfg)
            write_json(q, {"tasks": plans, "seconds": time.perf_counter() - t1, "source": method})
        seconds += time.perf_counter() - t0
        del pts
        if on_shard is not None:
            on_shard()
    if todo:
        drop_compiled()
    return seconds


def stage_gen(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task], contexts: dict, *,
              progress: bool = True) -> dict:
    """Per source and shard: worlds → per-sample statistics (and, for :data:`PLAN_SOURCE`, plans), in
    this process (:func:`mdjax.reproduce.workers.run_sources` spreads whole sources over processes).
    Returns seconds per source."""
    g = _gen_run(cfg, tasks)
    state = out / "state"
    pending = {m: _pending(state, cfg, m, g) for m in cfg.methods}
    seconds: dict = {}
    for method in cfg.methods:
        todo_m, total = pending[method]
        bar = progress_bar(total, f"gen {method}", progress)
        bar.update(total - len(todo_m))
        seconds[method] = gen_method(out, cfg, method, tasks, contexts, g, on_shard=lambda: bar.update(1))
        bar.close()
    return seconds


#: Executables compiled or loaded (from the persistent cache) since the last drop, above which a
#: finished source drops them all (:func:`drop_compiled`). XLA:CPU maps ~3-10 memory regions per
#: executable (3.3 measured for small ones), so the live set (at most this many plus one source's,
#: ~100-150) stays far below the kernel's 65 530 maps.
MAX_LIVE_EXECUTABLES = 1000

_LIVE = {"count": 0}


def _count_compile(event: str, duration: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":   # a compile or a persistent-cache load
        _LIVE["count"] += 1


def live_executables() -> int:
    """Executables compiled or loaded in this process since the last :func:`drop_compiled` that dropped."""
    return _LIVE["count"]


def drop_compiled(*, force: bool = False) -> bool:
    """Drops jax's in-process executables when more than :data:`MAX_LIVE_EXECUTABLES` were compiled or
    loaded since the last drop (or ``force``); called after each source. Returns whether it dropped.

    Why: a 45-minute full run once accumulated enough XLA:CPU executables (each with its own LLVM
    code mappings) to reach the kernel's 65 530 memory-map limit and segfault. The count is bounded
    by design: within one source, the generative kernels compile once per bucketed shape (task
    batch, N, M bucket, power-of-two placement / grid / loser capacities that only grow; one
    grid-Chamfer capacity per (M, P, voxel): :mod:`mdjax.generative`) and the planner's per bucketed
    grid and chunk shape (:mod:`mdjax.planning`); across sources, the executables are dropped once
    the bound is passed, so the live set never exceeds it plus one source's. Until then a source
    reuses what earlier sources compiled: dropping after every source made each source reload ~100
    executables from the persistent cache, 4-5 s of a ~15-20 s quick source.
    (It replaced a threshold on ``/proc/self/maps``.)
    """
    import gc

    import jax

    if not force and _LIVE["count"] <= MAX_LIVE_EXECUTABLES:
        return False
    jax.clear_caches()
    gc.collect()
    _LIVE["count"] = 0
    return True


def _register_counter() -> None:
    from jax import monitoring

    monitoring.register_event_duration_secs_listener(_count_compile)


_register_counter()


def _qualitative_ids(tasks: Sequence[Task], count: int) -> set[str]:
    """A few tasks for qualitative plots: alternate visibility splits, distinct contexts."""
    picked, seen = [], set()
    for want in ("partially_in_crop", "not_in_crop") * count:
        for t in tasks:
            c = context_of(t.task_id)
            if t.split == want and c not in seen and len(picked) < count:
                picked.append(t.task_id)
                seen.add(c)
                break
    return set(picked)
