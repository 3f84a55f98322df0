"""``mdjax reproduce``: the SynthDoor benchmark end to end, every table and figure (issue 4 §5).

Stages (each resumable; a finished unit of work is a file written atomically
under ``OUT/state/`` and is never recomputed):

1. ``bench`` — generate the benchmark into ``OUT/bench`` (its ``manifest.json``,
   written last, marks it done).
2. ``gen`` — for every generative method and every shard of tasks: build the
   method's worlds, run the per-sample kernels (:func:`mdjax.generative.per_sample_statistics`)
   and store the statistics (``state/gen/<method>/shard_<k>.npz``). The
   room-prior sampler (``ours``) also plans every task of the shard with the
   four planning priors (``state/plan/shard_<k>.json``) from the same worlds,
   so its worlds are sampled once and never stored whole (N = 100 worlds of
   all tasks would be several GB).
3. ``merge`` — concatenate the generative shards and summarise them
   (:func:`mdjax.generative.summarise`) into ``OUT/results/gen``.
4. ``gate`` — the gate study (:mod:`mdjax.synthdoor.gate`) into ``OUT/results/gate``;
   then the plan shards, with each task's gate group, are summarised once
   (:func:`mdjax.planning.summarize`) into ``OUT/results/plan.json``.
5. ``report`` — tables (``experiments/paper_tables.py``), figures
   (``experiments/paper_figures.py``), ``OUT/index.html``, ``OUT/summary.json``.

Methods. Generative: ``ours`` (room-prior sampler, target-conditioned),
``no_generation``, ``uniform`` (uniform target-sized boxes in the search
volume, N draws, averaged over ``uniform_seeds`` seeds), ``centroid``,
``frontier`` (box at the doorway-side frontier), ``oracle`` (the GT cloud),
and ``noisy_oracle`` (GT with jitter and misses; a sanity check) and
``perception`` (render-backed perception chain) when available. Planning:
``uniform``, ``one_sample``, ``ours``, ``oracle`` (the planner's ``gt_oracle``).

Chamfer is the grid form (voxel centroids at h = 0.20 m, the kernel's default:
a-priori error ≤ 3√3·h, observed ≈ 0.01–0.03 m on room clouds; 10–16 ms per
sample instead of ~1 s at h = 0.05 m, where a voxel holds about one GT point)
for methods that emit scene geometry; box baselines emit no scene,
so their Chamfer is undefined ("--"), as in the paper's table.

A run directory remembers its configuration (``state/config.json``); resuming
with other settings is refused with the differing fields named (start a new
``OUT`` or pass ``force=True`` to discard the old state).
"""

from __future__ import annotations

import dataclasses
import html
import importlib.util
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from mdjax import validate
from mdjax.io import atomic_path, atomic_write_text, write_json
from mdjax.tasks import Task
from mdjax.worlds import pad_clouds

GEN_METHODS = ("ours", "no_generation", "uniform", "centroid", "frontier", "oracle", "noisy_oracle", "perception")
#: Methods reported in ``summary.json`` (the issue's list) — the others are extra rows.
SUMMARY_GEN = ("ours", "no_generation", "uniform", "centroid", "frontier", "oracle")
PLAN_METHODS = ("uniform", "one_sample", "ours", "oracle")
#: Methods whose N worlds are N copies of one world: evaluated on one copy, statistics tiled to N
#: (identical to evaluating the copies: every statistic is per sample, every reduction over samples).
DETERMINISTIC = ("no_generation", "centroid", "frontier", "oracle")
#: Methods that emit scene geometry (Chamfer defined).
SCENE_METHODS = ("ours", "oracle", "noisy_oracle", "perception")


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Settings of a reproduce run.

    Attributes:
      contexts: benchmark contexts (10 queries each).
      samples: N worlds per task.
      seed: benchmark, sampler and planner seed.
      shard_tasks: tasks per shard (the unit of resumable work).
      uniform_seeds: seeds the uniform baseline is averaged over.
      plan: run the planning evaluation.
      gate: run the gate study.
      plan_nodes, plan_k: PRM size.
      methods: generative methods to run (subset of :data:`GEN_METHODS`).
      perception_samples: N for the perception-backed sampler (its worlds are
        the slowest to make: ~0.4 s CPU each, render + lift); ``None``: ``samples``.
      width, height: benchmark render size.
      chamfer_voxel: grid Chamfer voxel h.
      max_points: cap on points per sampled world (None: no cap).
      qualitative: number of tasks whose target-support data are kept for plots.
    """

    contexts: int = 100
    samples: int = 100
    seed: int = 0
    shard_tasks: int = 8
    uniform_seeds: int = 3
    plan: bool = True
    gate: bool = True
    plan_nodes: int = 3000
    plan_k: int = 30
    methods: tuple[str, ...] = ("ours", "no_generation", "uniform", "centroid", "frontier", "oracle",
                                "noisy_oracle", "perception")
    perception_samples: int | None = 10
    width: int = 320
    height: int = 256
    chamfer_voxel: float = 0.20
    max_points: int | None = None
    qualitative: int = 6

    def __post_init__(self):
        for f in ("contexts", "samples", "shard_tasks", "uniform_seeds", "plan_nodes", "plan_k", "width", "height"):
            validate.as_ints([getattr(self, f)], field=f, minimum=1)
        validate.as_ints([self.seed], field="seed", minimum=0)
        validate.as_ints([self.qualitative], field="qualitative", minimum=0)
        validate.as_positive(self.chamfer_voxel, field="chamfer_voxel")
        if self.max_points is not None:
            validate.as_ints([self.max_points], field="max_points", minimum=1)
        if self.perception_samples is not None:
            validate.as_ints([self.perception_samples], field="perception_samples", minimum=1)
        bad = [m for m in self.methods if m not in GEN_METHODS]
        if bad or not self.methods:
            validate.fail("methods", f"a non-empty subset of {GEN_METHODS}", list(self.methods))
        if "ours" not in self.methods:
            validate.fail("methods", "a list that includes 'ours' (the planner uses its worlds)", list(self.methods))

    @classmethod
    def quick(cls, **overrides) -> "ReproduceConfig":
        """The ``--quick`` variant: 10 contexts, N = 32, 3 uniform seeds, 1500 PRM nodes."""
        base = dict(contexts=10, samples=32, uniform_seeds=3, plan_nodes=1500, perception_samples=8)
        base.update(overrides)
        return cls(**base)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["methods"] = list(self.methods)
        return d


# -- small helpers ------------------------------------------------------------------
def _experiments_module(name: str):
    """Loads ``experiments/<name>.py`` by path (experiments/ is a folder of scripts, not a package)."""
    path = Path(__file__).resolve().parent.parent / "experiments" / f"{name}.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(f"mdjax_experiments_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _save_npz(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _load_npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _shards(num: int, size: int) -> list[tuple[int, int]]:
    return [(lo, min(lo + size, num)) for lo in range(0, num, size)]


def _gen_shard_path(state: Path, method: str, shard: int, uniform_seed: int | None = None) -> Path:
    """``state/gen/<method>/shard_<k>.npz`` (``shard_<k>_seed<u>.npz`` for the uniform baseline's seeds)."""
    name = f"shard_{shard:03d}" + (f"_seed{uniform_seed}" if method == "uniform" else "")
    return state / "gen" / method / f"{name}.npz"


def _plan_shard_path(state: Path, shard: int) -> Path:
    return state / "plan" / f"shard_{shard:03d}.json"


def _bar(total, desc, progress, unit="shard"):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)


def _context_of(task_id: str) -> str:
    return task_id.split("_", 1)[0]


# -- run directory state ---------------------------------------------------------------
def _check_state(out: Path, cfg: ReproduceConfig, force: bool) -> None:
    state = out / "state"
    path = state / "config.json"
    want = cfg.to_json()
    if path.is_file():
        have = json.loads(path.read_text())
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff and not force:
            raise ValueError(
                f"out: {out} holds a run made with other settings ({', '.join(f'{k}: {have.get(k)!r} -> {want.get(k)!r}' for k in diff)}); "
                "use another --out or --force to discard it")
        if diff and force:
            for sub in ("state", "results", "tables", "figures", "bench"):
                if (out / sub).exists():
                    shutil.rmtree(out / sub)
    state.mkdir(parents=True, exist_ok=True)
    write_json(path, want)


# -- stage 1: benchmark ------------------------------------------------------------------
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


# -- stage 2: worlds of a method ---------------------------------------------------------
def _method_samples(method: str, cfg: ReproduceConfig) -> int:
    if method == "perception" and cfg.perception_samples is not None:
        return min(cfg.perception_samples, cfg.samples)
    return cfg.samples


def _cap(world: np.ndarray, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    if max_points is None or len(world) <= max_points:
        return world
    keep = np.sort(rng.choice(len(world), size=max_points, replace=False))
    return world[keep]


def method_worlds(method: str, task: Task, rec: dict, t: int, cfg: ReproduceConfig, *, uniform_seed: int = 0
                  ) -> list[np.ndarray]:
    """The worlds of one generative method for one task (each f32[M_i 4]); one world for the
    :data:`DETERMINISTIC` methods (their N worlds are copies).

    ``t`` is the task's global index: sampler seeds are ``SeedSequence([seed, t])``,
    the same as ``mdjax synthdoor sample``.
    """
    from mdjax import baselines as B
    from mdjax.synthdoor import sampler as S

    n = _method_samples(method, cfg)
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), int(t)]))
    if method == "ours":
        ws = S.room_prior_worlds(rec, task.object, n, rng)
    elif method == "noisy_oracle":
        ws = S.noisy_oracle_worlds(rec, n, rng)
    elif method == "perception":
        from mdjax.sources import SOURCES

        return SOURCES.worlds("perception", task, rec, n, rng, max_points=cfg.max_points)
    elif method == "no_generation":
        return [np.zeros((0, 4), np.float32)]
    elif method == "uniform":
        arr = B.uniform_random(task, num_samples=n, seed=int(cfg.seed) * 1000 + uniform_seed * 100_003 + t)
        return [a[a[:, 3] >= 0] for a in arr]
    elif method == "centroid":
        a = B.centroid_box(task)[0]
        return [a[a[:, 3] >= 0]]
    elif method == "frontier":
        a = B.frontier_box(task)[0]
        return [a[a[:, 3] >= 0]]
    elif method == "oracle":
        a = B.gt_oracle(task)[0]
        return [a[a[:, 3] >= 0]]
    else:
        validate.fail("method", f"one of {GEN_METHODS}", method)
    return [_cap(w, cfg.max_points, rng) for w in ws]


def _pack_tasks(per_task: Sequence[Sequence[np.ndarray]], minimum: int = 0) -> np.ndarray:
    """Pads to ``f32[T N M 4]`` with M a bucketed size ≥ ``minimum``: a run keeps a running
    maximum per method, so consecutive shards share one shape (one compile per kernel)."""
    from mdjax_kernels.common import bucket_size

    m = max(bucket_size(max(1, max(len(w) for ws in per_task for w in ws))), minimum)
    return np.stack([pad_clouds(ws, m) for ws in per_task])


def _gen_config(method: str, cfg: ReproduceConfig):
    from mdjax.generative import PAPER_KS, PAPER_TAUS, GenConfig

    n = _method_samples(method, cfg)
    ks = tuple(k for k in PAPER_KS if k < n) + (n,)
    return GenConfig(ks=ks, taus=PAPER_TAUS, chamfer="grid" if method in SCENE_METHODS else "none",
                     chamfer_voxel=cfg.chamfer_voxel)


def _metrics():
    from mdjax.registry import METRICS

    return tuple(METRICS)


def _stats(tasks: Sequence[Task], points: np.ndarray, gcfg, num_samples: int, gt_size: int | None = None) -> dict:
    """Per-sample statistics ``[T N ...]``; a single world per task is tiled to ``num_samples``."""
    from mdjax.generative import per_sample_statistics
    from mdjax.worlds import Worlds

    metrics = _metrics()
    if points.shape[1] == 1 and any(m.level == "task" for m in metrics):
        points = np.repeat(points, num_samples, axis=1)   # a task-level metric may depend on N
    one = points.shape[1] == 1
    st = per_sample_statistics(tasks, Worlds.from_numpy(points), dataclasses.replace(gcfg, ks=(1,)) if one
                               else gcfg.validated(points.shape[1]), metrics, progress=False, gt_size=gt_size)
    st.pop("_chunks_run", None)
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


def _plan_config(cfg: ReproduceConfig):
    from mdjax.planning import PlanConfig

    return PlanConfig(num_nodes=cfg.plan_nodes, k=min(cfg.plan_k, cfg.plan_nodes - 1), seed=cfg.seed)


def _plan_shard(tasks, recs, worlds_per_task, offsets, pcfg, minimum: int = 0) -> list[dict]:
    from mdjax.planning import plan_task

    out = []
    for task, rec, ws, t in zip(tasks, recs, worlds_per_task, offsets):
        t0 = time.perf_counter()
        r = plan_task(task, _pack_tasks([ws], minimum)[0], task.gt_points, visible=rec["visible_points"], config=pcfg, task_index=t)
        r["wall_s"] = time.perf_counter() - t0
        r.update(room=task.room, object=task.object, split=task.split, context=_context_of(task.task_id))
        out.append(r)
    return out


def stage_gen(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task], contexts: dict, *,
              progress: bool = True) -> dict:
    """Per method and shard: worlds → per-sample statistics (and, for ``ours``, plans). Returns seconds."""
    from mdjax_kernels.common import bucket_size

    state = out / "state"
    shards = _shards(len(tasks), cfg.shard_tasks)
    seconds: dict = {}
    pcfg = _plan_config(cfg) if cfg.plan else None
    qual_ids = _qualitative_ids(tasks, cfg.qualitative)
    gt_size = bucket_size(max(len(t.gt_points) for t in tasks))
    for method in cfg.methods:
        m_run = 0
        runs = range(cfg.uniform_seeds) if method == "uniform" else [0]
        todo = []
        for s, (lo, hi) in enumerate(shards):
            for u in runs:
                f = _gen_shard_path(state, method, s, u)
                p = _plan_shard_path(state, s)
                need_plan = method == "ours" and cfg.plan and not p.is_file()
                if not f.is_file() or need_plan:
                    todo.append((s, lo, hi, u, f, p, need_plan))
        bar = _bar(len(shards) * len(runs), f"gen {method}", progress)
        bar.update(len(shards) * len(runs) - len(todo))
        for s, lo, hi, u, f, p, need_plan in todo:
            t0 = time.perf_counter()
            sub = list(tasks[lo:hi])
            recs = [contexts[_context_of(t.task_id)] for t in sub]
            ws = [method_worlds(method, t, r, lo + i, cfg, uniform_seed=u) for i, (t, r) in enumerate(zip(sub, recs))]
            t_worlds = time.perf_counter() - t0
            pts = _pack_tasks(ws, m_run)
            m_run = pts.shape[2]
            if not f.is_file():
                st = _stats(sub, pts, _gen_config(method, cfg), _method_samples(method, cfg), gt_size)
                st["seconds"] = np.array([t_worlds, time.perf_counter() - t0 - t_worlds])
                _save_npz(f, st)
            if method == "ours":
                for i, t in enumerate(sub):
                    if t.task_id in qual_ids:
                        rng = np.random.default_rng(lo + i)
                        _save_npz(out / "results" / "qualitative" / f"{t.task_id}.npz",
                                  _qualitative(t, recs[i], ws[i], rng))
            if need_plan:
                t1 = time.perf_counter()
                plans = _plan_shard(sub, recs, ws, range(lo, hi), pcfg, m_run)
                write_json(p, {"tasks": plans, "seconds": time.perf_counter() - t1})
            seconds[method] = seconds.get(method, 0.0) + time.perf_counter() - t0
            del pts
            bar.update(1)
            _clear_compiled_if_needed()
        bar.close()
    return seconds


#: Memory maps of this process above which jax's in-process executables are dropped.
MAX_MAPS = 30_000


def _num_maps() -> int | None:
    try:
        with open("/proc/self/maps", "rb") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return None


def _clear_compiled_if_needed(limit: int = MAX_MAPS) -> bool:
    """Drops jax's in-process executables when this process holds more than ``limit`` memory
    maps. A 45-minute full run accumulated enough XLA:CPU executables (each with its own LLVM
    code mappings) to reach the kernel's 65 530 memory-map limit ("LLVM compilation error:
    Cannot allocate memory", then a segfault). Clearing only near the limit keeps the
    compiled kernels of a normal run (clearing every 8 shards made ``--quick`` 45 % slower:
    every kernel was compiled again). Where ``/proc`` is missing, nothing is cleared."""
    n = _num_maps()
    if n is None or n <= limit:
        return False
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
    return True


def _qualitative_ids(tasks: Sequence[Task], count: int) -> set[str]:
    """A few tasks for qualitative plots: alternate visibility splits, distinct contexts."""
    picked, seen = [], set()
    for want in ("partially_in_crop", "not_in_crop") * count:
        for t in tasks:
            c = _context_of(t.task_id)
            if t.split == want and c not in seen and len(picked) < count:
                picked.append(t.task_id)
                seen.add(c)
                break
    return set(picked)


# -- stage 3: merge ---------------------------------------------------------------------
def _concat(files: Sequence[Path]) -> dict:
    """Concatenates shard statistics along the task axis (``seconds`` are summed)."""
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ValueError(f"state: shard files missing ({missing[:3]}...); run the gen stage again")
    parts = [_load_npz(f) for f in files]
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "seconds"}
    out["seconds"] = np.sum([p["seconds"] for p in parts], axis=0)
    return out


def _average_reports(reports: Sequence[dict]) -> dict:
    """Averages the numeric leaves of several reports' ``aggregate`` (nulls stay null if any is null)."""

    def avg(vals):
        if all(isinstance(v, dict) for v in vals):
            return {k: avg([v[k] for v in vals]) for k in vals[0]}
        if all(isinstance(v, list) for v in vals) and len({len(v) for v in vals}) == 1:
            return [avg([v[i] for v in vals]) for i in range(len(vals[0]))]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            return float(np.mean(vals))
        return vals[0] if all(v == vals[0] for v in vals) else None

    out = dict(reports[0])
    out["aggregate"] = avg([r["aggregate"] for r in reports])
    out["aggregate"]["num_seeds"] = len(reports)
    return out


def stage_merge(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task]) -> dict:
    """Writes ``results/gen/<method>.json``; returns compute seconds per method."""
    from mdjax.generative import summarise

    state = out / "state"
    res = out / "results"
    shards = _shards(len(tasks), cfg.shard_tasks)
    seconds = {}
    for method in cfg.methods:
        gcfg = _gen_config(method, cfg).validated(_method_samples(method, cfg))
        runs = range(cfg.uniform_seeds) if method == "uniform" else [0]
        reports, sec = [], np.zeros(2)
        for u in runs:
            files = [_gen_shard_path(state, method, s, u) for s in range(len(shards))]
            st = _concat(files)
            sec += st.pop("seconds")
            reports.append(summarise(tasks, st, gcfg, _metrics()))
        rep = _average_reports(reports) if len(reports) > 1 else reports[0]
        rep["method"] = method
        rep["num_samples"] = _method_samples(method, cfg)
        seconds[method] = {"worlds": float(sec[0]), "metrics": float(sec[1])}
        rep["seconds"] = seconds[method]
        write_json(res / "gen" / f"{method}.json", rep)
    return seconds


def merge_plans(out: Path, cfg: ReproduceConfig, tasks: Sequence[Task], *, gate_groups: dict | None = None
                ) -> tuple[dict, float]:
    """Concatenates plan shards, renames ``gt_oracle`` → ``oracle``, summarises, writes
    ``results/plan.json``; returns it and the planning compute seconds."""
    from mdjax import planning as P

    shards = _shards(len(tasks), cfg.shard_tasks)
    results, secs = [], 0.0
    for s in range(len(shards)):
        d = json.loads(_plan_shard_path(out / "state", s).read_text())
        results += d["tasks"]
        secs += d["seconds"]
    summary = P.summarize(results)
    for r in results:
        r["gate_group"] = (gate_groups or {}).get(r["task_id"])
        r["methods"]["oracle"] = r["methods"].pop("gt_oracle")
        rt = r["runtime_s"]
        if "gt_oracle" in rt:
            rt["oracle"] = rt.pop("gt_oracle")
    if "gt_oracle" in summary["means"]:
        summary["means"]["oracle"] = summary["means"].pop("gt_oracle")
    plan = {"config": _plan_config(cfg).to_json(), "tasks": results, "summary": summary}
    write_json(out / "results" / "plan.json", plan)
    return plan, secs


# -- stage 4: gate -----------------------------------------------------------------------
def stage_gate(out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict | None:
    if not cfg.gate:
        return None
    try:
        from mdjax.synthdoor.gate import gate_study
    except ImportError:
        return None
    return gate_study(out / "bench", out / "results" / "gate", seed=cfg.seed, progress=progress)


def _gate_groups(out: Path) -> dict:
    f = out / "results" / "gate" / "decisions.jsonl"
    groups = {}
    if f.is_file():
        for line in f.read_text().splitlines():
            if line.strip():
                d = json.loads(line)
                for tid in d.get("task_ids", []):
                    groups[tid] = d.get("group")
    return groups


# -- stage 5: report ---------------------------------------------------------------------
def summary_json(out: Path, cfg: ReproduceConfig, runtime: dict) -> dict:
    """``OUT/summary.json``: headline generative and planning numbers, runtime, checks."""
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
                       "num_tasks": agg["num_tasks"]}
    plan = {}
    paired = {}
    pf = res / "plan.json"
    if pf.is_file():
        p = json.loads(pf.read_text())
        for m, row in p["summary"]["means"].items():
            name = "oracle" if m == "gt_oracle" else m
            plan[name] = {"p_tgt": row["p_tgt"], "p_coll": row["p_coll"], "d_tgt": row["d_tgt"],
                          "d_traj": row["d_traj"], "chi_gt": row["chi_gt"], "C_f": row["c_f"],
                          "safe_reach": row["safe_reach"], "p_plan": row["p_plan"]}
        paired = {k: {f: v["bootstrap"][f] for f in ("p_tgt", "p_coll")} for k, v in p["summary"]["paired"].items()}
    summary = {"config": cfg.to_json(), "gen": gen, "plan": plan, "plan_paired_bootstrap": paired,
               "runtime": runtime, "checks": checks(gen, plan, paired)}
    write_json(out / "summary.json", summary)
    return summary


def checks(gen: dict, plan: dict, paired: dict) -> list[dict]:
    """The issue's checks, each with the numbers and whether it holds (never raised: reported)."""
    out = []

    def add(name, ok, detail):
        out.append({"check": name, "holds": None if ok is None else bool(ok), "detail": detail})

    o = gen.get("oracle")
    if o:
        ok = (abs(o["mOPR@1m"] - 1) < 1e-9 and abs(o["bOPR@1m"] - 1) < 1e-9 and o["chamfer"] is not None
              and abs(o["chamfer"]) < 1e-6 and o["energy"] is not None and abs(o["energy"]) < 1e-6)
        add("GT oracle scores the ceiling (OPR 1, Chamfer 0, energy 0)", ok,
            {k: o[k] for k in ("mOPR@1m", "bOPR@1m", "chamfer", "energy")})
    g = gen.get("no_generation")
    if g:
        add("no generation scores 0", g["p_det"] == 0 and g["bOPR@1m"] == 0 and g["mOPR@1m"] == 0,
            {k: g[k] for k in ("p_det", "mOPR@1m", "bOPR@1m")})
    u, ours = gen.get("uniform"), gen.get("ours")
    if u and ours:
        # "far below": at most half of the room-prior sampler's bOPR@1m at K = N
        add("uniform random stays far below the room-prior sampler on bOPR@1m (uniform <= 0.5 x ours at K = N)",
            u["bOPR@1m"] <= 0.5 * ours["bOPR@1m"],
            {"uniform_bOPR@1m": u["bOPR@1m"], "ours_bOPR@1m": ours["bOPR@1m"],
             "uniform_bOPR@1m_K1": u["bOPR@1m_K1"], "ours_bOPR@1m_K1": ours["bOPR@1m_K1"]})
    if plan.get("ours"):
        for b in ("uniform", "one_sample"):
            if b not in plan:
                continue
            bt = paired.get(f"ours_vs_{b}", {})
            ok = (plan["ours"]["p_tgt"] is not None and plan[b]["p_tgt"] is not None
                  and plan["ours"]["p_coll"] is not None and plan[b]["p_coll"] is not None
                  and plan["ours"]["p_tgt"] > plan[b]["p_tgt"] and plan["ours"]["p_coll"] < plan[b]["p_coll"])
            add(f"planning with all N worlds beats {b} on p_tgt and p_coll", ok,
                {"ours": {k: plan["ours"][k] for k in ("p_tgt", "p_coll")},
                 b: {k: plan[b][k] for k in ("p_tgt", "p_coll")}, "bootstrap_95": bt})
    return out


def write_index(out: Path, summary: dict, tables: Sequence[Path], figures: Sequence[Path]) -> Path:
    """``OUT/index.html``: the checks, every table (from its CSV) and every figure."""
    import csv

    def table_html(path: Path) -> str:
        rows = list(csv.reader(path.read_text().splitlines()))
        if not rows:
            return ""
        head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c) if c else '&ndash;'}</td>" for c in r) + "</tr>"
                       for r in rows[1:])
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"

    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>mdjax reproduce</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 8px;"
             "text-align:right}th{background:#eee}img{max-width:100%;border:1px solid #ddd;margin:.5em 0}"
             ".ok{color:#070}.bad{color:#b00}</style></head><body>",
             "<h1>mdjax reproduce — SynthDoor</h1>",
             f"<p>Configuration: <code>{html.escape(json.dumps(summary['config']))}</code></p>", "<h2>Checks</h2><ul>"]
    for c in summary["checks"]:
        cls = "ok" if c["holds"] else "bad"
        parts.append(f"<li class='{cls}'><b>{'holds' if c['holds'] else 'DOES NOT HOLD'}</b>: "
                     f"{html.escape(c['check'])} <code>{html.escape(json.dumps(c['detail']))}</code></li>")
    parts.append("</ul><h2>Tables</h2>")
    for t in sorted(p for p in tables if p.suffix == ".csv"):
        stem = t.with_suffix("")
        links = " ".join(f"<a href='{html.escape(str(stem.with_suffix(s).relative_to(out)))}'>{s[1:]}</a>"
                         for s in (".md", ".csv", ".tex") if stem.with_suffix(s).is_file())
        parts.append(f"<h3>{html.escape(t.stem)}</h3><p>{links}</p>{table_html(t)}")
    parts.append("<h2>Figures</h2>")
    for f in sorted(p for p in figures if p.suffix == ".png"):
        parts.append(f"<h3>{html.escape(f.stem)}</h3><img src='{html.escape(str(f.relative_to(out)))}'>")
    parts.append(f"<h2>Runtime</h2><pre>{html.escape(json.dumps(summary['runtime'], indent=1))}</pre></body></html>")
    path = out / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path


def stage_report(out: Path, cfg: ReproduceConfig, runtime: dict) -> dict:
    tables, figures = [], []
    tmod = _experiments_module("paper_tables")
    if tmod is not None:
        tables += list(tmod.write_tables(out / "results", out / "tables"))
    fmod = _experiments_module("paper_figures")
    if fmod is not None:
        figures += list(fmod.write_figures(out / "results", out / "bench", out / "figures"))
    gate = out / "results" / "gate"
    if gate.is_dir():
        tables += sorted(gate.glob("*.csv"))
        figures += sorted(gate.glob("*.png"))
    summary = summary_json(out, cfg, runtime)
    write_index(out, summary, [Path(p) for p in tables], [Path(p) for p in figures])
    return summary


# -- the whole run ---------------------------------------------------------------------
def reproduce(out, cfg: ReproduceConfig = ReproduceConfig(), *, force: bool = False, progress: bool = True,
              log: Callable[[str], None] | None = None) -> dict:
    """Runs every stage (module docstring); returns the summary (also ``OUT/summary.json``)."""
    from mdjax.synthdoor.sampler import load_benchmark

    log = log or (lambda s: print(s, file=sys.stderr))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_state(out, cfg, force)
    rt_path = out / "state" / "runtime.json"
    runtime = json.loads(rt_path.read_text()) if rt_path.is_file() else {}
    t_all = time.perf_counter()

    t0 = time.perf_counter()
    man = stage_bench(out, cfg, progress=progress)
    runtime["bench_s"] = man.get("seconds", time.perf_counter() - t0)
    log(f"bench: {man['contexts']} contexts, {man['queries']} queries, {man['tasks']} tasks")
    tasks, contexts = load_benchmark(out / "bench")

    t0 = time.perf_counter()
    stage_gen(out, cfg, tasks, contexts, progress=progress)
    runtime["gen_stage_wall_s_this_call"] = time.perf_counter() - t0
    write_json(rt_path, runtime)

    t0 = time.perf_counter()
    runtime["compute_s"] = stage_merge(out, cfg, tasks)
    log("merged results")
    gate = stage_gate(out, cfg, progress=progress)
    if cfg.plan:
        p, runtime["compute_s"]["plan"] = merge_plans(out, cfg, tasks,
                                                      gate_groups=_gate_groups(out) if gate is not None else None)
    runtime["merge_gate_s"] = time.perf_counter() - t0
    if cfg.plan:
        rts = [r["runtime_s"] for r in p["tasks"]]
        runtime["plan_per_task_s"] = {
            "roadmap_build": float(np.mean([r["roadmap_build"] for r in rts])),
            **{m: {k: float(np.mean([r[m][k] for r in rts])) for k in rts[0][m]} for m in PLAN_METHODS if m in rts[0]},
            "wall": float(np.mean([r.get("wall_s", np.nan) for r in p["tasks"]])),
        }
    t0 = time.perf_counter()
    runtime["total_wall_s_this_call"] = time.perf_counter() - t_all
    summary = stage_report(out, cfg, runtime)
    runtime["report_s"] = time.perf_counter() - t0
    write_json(rt_path, runtime)
    return summary


__all__ = ["ReproduceConfig", "reproduce", "method_worlds", "checks", "summary_json", "write_index", "GEN_METHODS",
           "PLAN_METHODS"]
