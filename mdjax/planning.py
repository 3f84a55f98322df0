"""Sampled-belief planning of one task and of many (SPEC §5, paper appendix C).

Pipeline per task::

    occupancy / C-space (N worlds)  ->  PRM roadmap + all-edge × all-world bits
    -> max-success search (kernels.search)  ->  replay against GT (kernels.replay)

Methods (SPEC §5), all on **one roadmap** (same robot, seed, nodes, edges and
interpolation), differing only in "the edge and goal weights induced by the
selected prior" (paper appendix C): the roadmap is built once on the Ours
C-space and re-scored with :func:`mdjax.collide.recheck_roadmap` for each
other prior.

- ``uniform``: the visible scene plus one target location drawn uniformly in
  the search polygon (rejection sampling, seeded by ``seed`` and the task
  index). The target is a column of target-labelled points *above* the
  robot's height band, so it marks goal cells without adding an obstacle: the
  uniform prior knows nothing about hidden occupancy.
- ``one_sample``: the first sampled world (fused with the visible scene).
- ``ours``: all N sampled worlds (fused with the visible scene).
- ``gt_oracle``: the GT world.

Search: :func:`kernels.search.greedy_search` (default; ``refine`` goal-masked
passes) or :func:`kernels.search.exact_search`. Start worlds: the worlds in
which the start pose is free. p_plan is ``count / N`` with a Hoeffding
interval (:func:`mdjax.bounds.interval`); it is optimistic for the chosen
path (the path was selected on the same worlds). ``p_plan_holdout``: the
worlds are split by a seeded permutation into a planning part (``1 −
holdout``) and a held-out part; a second search on the planning part only
gives a path whose success rate on the held-out worlds is an unbiased
estimate with a valid Hoeffding interval. Undefined when N < 2.

No path: when no path succeeds in any planning world the method returns
``found = False`` and p_plan = 0; for replay the robot stays at the start (a
one-pose trajectory), so every replay metric stays defined.

Replay (:mod:`kernels.replay`): the planned path's checked poses
(:func:`mdjax.collide.path_poses`) are checked against the GT world's
C-space; d_traj is the discrete Fréchet distance to the GT-oracle path
(NaN when GT has no path); SPL uses the GT-oracle path length.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels import replay as kr
from mdjax_kernels import search as ks
from mdjax import bounds, validate
from mdjax import collide as C
from mdjax.tasks import SearchVolume, Task
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary

METHODS = ("uniform", "one_sample", "ours", "gt_oracle")
BASELINES = ("uniform", "one_sample")
PAIRED_METRICS = ("p_tgt", "p_coll", "safe_reach", "d_tgt", "chi_gt", "c_f", "spl", "d_traj")
#: Replay pose buffers are padded to a multiple of this (bounded recompiles).
POSE_BUCKET = 256


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Parameters shared by every method (validated on construction).

    Attributes:
      robot, grid: collision configurations (:mod:`mdjax.collide`).
      num_nodes, k, seed: PRM size, neighbours, seed (3000 / 30 / 0 by default).
      trans_step, rot_step: edge interpolation (0.05 m, 0.10 rad).
      goal_radius: planning reach radius (0.25 m).
      success_threshold: GT replay success distance (1.0 m).
      delta: miss probability of the Hoeffding intervals.
      holdout: fraction of the worlds held out for ``p_plan_holdout``.
      search: ``"greedy"`` or ``"exact"``.
      refine: greedy goal-masked refinement passes.
      max_labels: exact search label budget.
    """

    robot: C.RobotConfig = C.RobotConfig()
    grid: C.GridConfig = C.GridConfig()
    num_nodes: int = 3000
    k: int = C.DEFAULT_K
    seed: int = 0
    trans_step: float = 0.05
    rot_step: float = 0.10
    goal_radius: float = 0.25
    success_threshold: float = 1.0
    delta: float = 0.05
    holdout: float = 0.5
    search: str = "greedy"
    refine: int = 2
    max_labels: int = 200_000

    def __post_init__(self):
        validate.as_ints([self.num_nodes], field="num_nodes", minimum=2)
        validate.as_ints([self.k], field="k", minimum=1)
        validate.as_positive(self.goal_radius, field="goal_radius")
        validate.as_positive(self.success_threshold, field="success_threshold")
        validate.as_delta(self.delta)
        if not 0.0 <= float(self.holdout) < 1.0:
            validate.fail("holdout", "a fraction in [0, 1)", self.holdout)
        if self.search not in ("greedy", "exact"):
            validate.fail("search", "'greedy' or 'exact'", self.search)
        validate.as_ints([self.refine], field="refine", minimum=0)
        validate.as_ints([self.max_labels], field="max_labels", minimum=1)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        return d


@dataclasses.dataclass(frozen=True)
class MethodPlan:
    """One method's plan on the shared roadmap.

    Attributes:
      path: the :class:`kernels.search.PathResult`.
      num_worlds: N of the method's prior.
      p_plan: :class:`mdjax.bounds.Estimate` (same-worlds, optimistic).
      p_plan_holdout: Estimate on held-out worlds, or None (N < 2 or holdout 0).
      success: bool[N] worlds in which the path succeeds.
      timings: seconds ``occupancy_cspace``, ``edge_checks``, ``search``.
    """

    path: ks.PathResult
    num_worlds: int
    p_plan: bounds.Estimate
    p_plan_holdout: bounds.Estimate | None
    success: np.ndarray
    timings: dict


def _sync(x):
    jax.block_until_ready(x)
    return x


def search_roadmap(rm: C.Roadmap, start_free: np.ndarray, *, config: PlanConfig = PlanConfig(),
                   world_mask: np.ndarray | None = None) -> ks.PathResult:
    """Max-success path on a roadmap.

    Args:
      rm: the roadmap (node 0 = start) with its edge and goal bits.
      start_free: bool[N] worlds in which the start pose is free.
      config: search options.
      world_mask: bool[N] worlds taking part (default: all).

    Returns:
      :class:`kernels.search.PathResult`.
    """
    n = rm.num_worlds
    mask = np.asarray(start_free, bool) & (np.ones(n, bool) if world_mask is None else np.asarray(world_mask, bool))
    init = ks.pack_bits_np(mask)
    e = rm.num_edges
    edges = np.asarray(rm.edges)[:e]
    ebits = np.asarray(rm.edge_free)[:e]
    elen = np.asarray(rm.length)[:e]
    goal = np.asarray(rm.goal)
    if config.search == "exact":
        return ks.exact_search(edges, ebits, elen, goal, init, start=0, max_labels=config.max_labels)
    nbr, eid = ks.adjacency(edges, num_nodes=rm.num_nodes)
    return ks.greedy_search(nbr, eid, ebits, elen, goal, init, start=0, refine=config.refine)


def _holdout_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    k = int(round(n * fraction))
    if fraction <= 0 or n < 2:
        return None
    k = min(max(k, 1), n - 1)
    perm = np.random.default_rng(seed).permutation(n)
    hold = np.zeros(n, bool)
    hold[perm[:k]] = True
    return ~hold, hold


def plan_method(rm: C.Roadmap, cs: C.CSpace, start, *, config: PlanConfig = PlanConfig(),
                timings: dict | None = None) -> MethodPlan:
    """Searches one prior's roadmap and estimates p_plan (same worlds and held out)."""
    timings = {} if timings is None else timings
    n = rm.num_worlds
    words = np.asarray(C.collision_words(np.asarray(start, np.float32)[None], cs, field="start"))
    start_free = ~ks.unpack_bits_np(words, num_worlds=n)[0]
    t0 = time.perf_counter()
    res = search_roadmap(rm, start_free, config=config)
    timings["search"] = time.perf_counter() - t0
    success = ks.unpack_bits_np(res.bits, num_worlds=n)
    p_plan = bounds.interval(int(success.sum()), n, method="hoeffding", delta=config.delta)
    held = None
    split = _holdout_split(n, config.holdout, config.seed)
    if split is not None:
        plan_mask, hold_mask = split
        res_h = search_roadmap(rm, start_free, config=config, world_mask=plan_mask)
        if res_h.found:
            bits = ks.path_bits(res_h.edges, int(res_h.nodes[-1]), np.asarray(rm.edge_free), np.asarray(rm.goal),
                                ks.pack_bits_np(start_free & hold_mask))
            k = int(ks.unpack_bits_np(bits, num_worlds=n).sum())
        else:
            k = 0
        held = bounds.interval(k, int(hold_mask.sum()), method="hoeffding", delta=config.delta)
    return MethodPlan(res, n, p_plan, held, success, timings)


def _inside_convex(xy: np.ndarray, poly: np.ndarray) -> bool:
    """Point in a counter-clockwise convex polygon (boundary included)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (xy[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (xy[0] - a[:, 0])
    return bool((cross >= 0).all())


def uniform_world(volume: SearchVolume, label: int, visible: np.ndarray | None, *, robot: C.RobotConfig,
                  seed: int) -> np.ndarray:
    """f32[M 4] the Uniform prior's world: visible cloud + one uniform target.

    The target is a 3×3 grid of points, 4 cm apart, at ``z = robot.height +
    0.05`` (above the band: a goal marker, not an obstacle) around an ``(x, y)``
    drawn uniformly in the polygon by rejection sampling.
    """
    rng = np.random.default_rng(seed)
    poly = volume.polygon.astype(np.float64)
    lo, hi = poly.min(0), poly.max(0)
    xy = None
    for _ in range(10_000):
        cand = rng.uniform(lo, hi)
        if _inside_convex(cand, poly):
            xy = cand
            break
    if xy is None:  # degenerate sliver: its centroid
        xy = poly.mean(0)
    g = np.array([-0.04, 0.0, 0.04])
    off = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    z = float(robot.height) + 0.05
    tgt = np.concatenate([xy[None] + off, np.full((9, 1), z), np.full((9, 1), float(label))], 1).astype(np.float32)
    if visible is None or len(visible) == 0:
        return tgt
    return np.concatenate([np.asarray(visible, np.float32), tgt], 0)


def _replay(poses: np.ndarray, gt_cs: C.CSpace, task: Task, oracle_length: float, threshold: float):
    n = poses.shape[0]
    collide = C.collides(poses, gt_cs, check_volume=False)[:, 0]
    lp = max(POSE_BUCKET, -(-n // POSE_BUCKET) * POSE_BUCKET)
    pp = np.zeros((lp, 3), np.float32)
    pp[:n] = poses
    pp[n:] = poses[-1]
    cc = np.zeros(lp, bool)
    cc[:n] = collide
    boxes = task.gt_boxes
    m = kr.replay_metrics(jnp.asarray(pp), jnp.int32(n), jnp.asarray(cc), jnp.asarray(boxes),
                          jnp.ones(len(boxes), bool), jnp.float32(oracle_length), threshold=threshold)
    return m, pp, n


def _frechet(pp, n, qq, m) -> float:
    lp = max(pp.shape[0], qq.shape[0])
    lp = max(POSE_BUCKET, -(-lp // POSE_BUCKET) * POSE_BUCKET)  # bucketed: bounded recompiles
    a = np.zeros((lp, 2), np.float32)
    b = np.zeros((lp, 2), np.float32)
    a[: pp.shape[0]] = pp[:, :2]
    b[: qq.shape[0]] = qq[:, :2]
    return float(kr.frechet(jnp.asarray(a), jnp.int32(n), jnp.asarray(b), jnp.int32(m)))


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def plan_task(task: Task, worlds, gt_points: np.ndarray, *, visible: np.ndarray | None = None,
              config: PlanConfig = PlanConfig(), task_index: int = 0, vocab: Vocabulary = DEFAULT_VOCAB,
              methods: Sequence[str] = METHODS) -> dict:
    """Plans one task with every method and replays each path against GT.

    Args:
      task: the task (needs ``search_volume`` and ``start``).
      worlds: :class:`mdjax.worlds.Worlds` or f32[N M 4] sampled worlds, the
        visible scene already fused (see :func:`mdjax.io.load_worlds`).
      gt_points: f32[P 4] the GT room cloud.
      visible: f32[V 4] observed cloud for the Uniform prior (None: none).
      config: :class:`PlanConfig`.
      task_index: seeds the Uniform prior's target draw (``seed + index``).
      methods: subset of :data:`METHODS` (``ours`` and ``gt_oracle`` are always run).

    Returns:
      A JSON-ready dict: ``task_id``, ``num_worlds``, ``p_det``, ``roadmap``
      (size), ``runtime_s`` (``roadmap_build`` shared, then per method
      ``occupancy_cspace``, ``edge_checks``, ``search``), ``methods`` (per
      method: ``found``, ``path`` node ids, ``poses``, ``count``, ``p_plan``,
      ``p_plan_holdout``, replay ``metrics`` and ``d_traj``). Undefined
      values are ``None``.
    """
    task.require("search_volume", "start")
    for m in methods:
        if m not in METHODS:
            validate.fail("methods", f"names in {METHODS}", m)
    methods = tuple(m for m in METHODS if m in set(methods) | {"ours", "gt_oracle"})
    pts = np.asarray(getattr(worlds, "points", worlds), np.float32)
    pts = validate.as_points(pts, field=f"task {task.task_id!r} worlds", ranks=(3,), vocab=vocab)
    gt = validate.as_points(gt_points, field=f"task {task.task_id!r} gt_points", ranks=(2,), vocab=vocab)
    n = pts.shape[0]
    vol, label = task.search_volume, task.label
    kw = dict(robot=config.robot, grid=config.grid, vocab=vocab)
    timings: dict = {}
    # Ours: C-space of all N worlds, the shared roadmap.
    t0 = time.perf_counter()
    cs_ours = _sync(C.build_cspace(pts, vol, label=label, **kw))
    t_ours_cs = time.perf_counter() - t0
    rm_t: dict = {}
    rm = C.build_roadmap(cs_ours, task.start, num_nodes=config.num_nodes, k=min(config.k, config.num_nodes - 1),
                         seed=config.seed, radius=config.goal_radius, trans_step=config.trans_step,
                         rot_step=config.rot_step, timings=rm_t)
    timings["roadmap_build"] = rm_t["roadmap_build"]
    index = C.edge_index(rm)
    priors = {"ours": (cs_ours, rm, {"occupancy_cspace": t_ours_cs, "edge_checks": rm_t["edge_checks"]})}
    world_of = {"one_sample": pts[:1], "gt_oracle": gt[None],
                "uniform": uniform_world(vol, label, visible, robot=config.robot,
                                         seed=config.seed + task_index)[None]}
    for m in methods:
        if m == "ours":
            continue
        t0 = time.perf_counter()
        cs = _sync(C.build_cspace(world_of[m], vol, label=label, require_floor=False, **kw))
        t1 = time.perf_counter()
        rmm = _sync(C.recheck_roadmap(rm, cs, radius=config.goal_radius))
        priors[m] = (cs, rmm, {"occupancy_cspace": t1 - t0, "edge_checks": time.perf_counter() - t1})
    plans = {}
    for m in methods:
        cs, rmm, tm = priors[m]
        plans[m] = plan_method(rmm, cs, task.start, config=config, timings=tm)
    # Replay against GT.
    gt_cs = priors["gt_oracle"][0]
    start = np.asarray(task.start, np.float32)[None]

    def poses_of(plan):
        return C.path_poses(rm, plan.path.nodes, index=index) if plan.path.found else start

    oracle = plans["gt_oracle"]
    oracle_len = oracle.path.length if oracle.path.found else math.nan
    oracle_poses = poses_of(oracle)
    out_methods = {}
    for m in methods:
        plan = plans[m]
        poses = poses_of(plan)
        met, pp, k = _replay(poses, gt_cs, task, oracle_len, config.success_threshold)
        d_traj = _frechet(poses, k, oracle_poses, oracle_poses.shape[0]) if oracle.path.found else math.nan
        metrics = {f: _num(getattr(met, f)) for f in kr.ReplayMetrics._fields if f != "category"}
        metrics["category"] = kr.CATEGORIES[int(met.category)]
        metrics["d_traj"] = _num(d_traj)
        out_methods[m] = {
            "found": bool(plan.path.found), "path": plan.path.nodes.tolist(),
            "poses": np.round(poses, 5).tolist(), "num_worlds": plan.num_worlds, "count": int(plan.path.count),
            "planned_length": _num(plan.path.length),
            "p_plan": plan.p_plan.to_json(),
            "p_plan_holdout": None if plan.p_plan_holdout is None else plan.p_plan_holdout.to_json(),
            "metrics": metrics, "runtime_s": dict(plan.timings),
        }
    p_det = float(np.mean([(np.round(w[:, 3]) == label).any() for w in pts]))
    return {
        "task_id": task.task_id, "num_worlds": n, "p_det": p_det,
        "roadmap": {"num_nodes": int(rm.num_nodes), "num_edges": int(rm.num_edges)},
        "runtime_s": {"roadmap_build": timings["roadmap_build"],
                      **{m: dict(plans[m].timings) for m in methods}},
        "methods": out_methods,
    }


def summarize(results: Sequence[dict], *, key=None, num_resamples: int = 10_000) -> dict:
    """Method means, paired bootstrap intervals, paired counts and outcome
    transitions of Ours against each baseline over tasks.

    Args:
      results: :func:`plan_task` outputs.
      key: PRNG key for the bootstrap (default ``jax.random.key(0)``).
      num_resamples: bootstrap resamples.
    """
    key = jax.random.key(0) if key is None else key
    methods = [m for m in METHODS if all(m in r["methods"] for r in results)]

    def col(m, f):
        return np.array([np.nan if r["methods"][m]["metrics"][f] is None else r["methods"][m]["metrics"][f]
                         for r in results], np.float32)

    means = {}
    for m in methods:
        means[m] = {f: _num(np.nanmean(col(m, f))) if np.isfinite(col(m, f)).any() else None
                    for f in PAIRED_METRICS + ("length",)}
        means[m]["p_plan"] = float(np.mean([r["methods"][m]["p_plan"]["value"] for r in results]))
    paired = {}
    for b in (x for x in BASELINES if x in methods):
        boot = {}
        for i, f in enumerate(PAIRED_METRICS):
            a, c = col("ours", f), col(b, f)
            mask = np.isfinite(a) & np.isfinite(c)
            pt, lo, hi = kr.paired_bootstrap(jax.random.fold_in(key, i), jnp.asarray(a), jnp.asarray(c),
                                             jnp.asarray(mask), num_resamples=num_resamples)
            boot[f] = {"mean_delta": _num(pt), "lo": _num(lo), "hi": _num(hi), "num_tasks": int(mask.sum())}

        def metrics_of(m):
            cat = np.array([kr.CATEGORIES.index(r["methods"][m]["metrics"]["category"]) for r in results], np.int32)
            f = {g: jnp.asarray(np.nan_to_num(col(m, g), nan=np.inf if g == "d_tgt" else 0.0))
                 for g in ("p_tgt", "p_coll", "safe_reach", "d_tgt", "chi_gt", "c_f", "length", "spl")}
            return kr.ReplayMetrics(category=jnp.asarray(cat), **f), cat

        mo, co = metrics_of("ours")
        mb, cb = metrics_of(b)
        counts = kr.paired_counts(mo, mb)
        table = np.asarray(kr.transition_table(jnp.asarray(cb), jnp.asarray(co)))
        paired[f"ours_vs_{b}"] = {
            "bootstrap": boot, "counts": {k: int(v) for k, v in counts._asdict().items()},
            "transitions": {"rows": f"{b} category", "cols": "ours category", "labels": list(kr.CATEGORIES),
                            "table": table.tolist()},
        }
    return {"num_tasks": len(results), "means": means, "paired": paired, "level": 0.95,
            "num_resamples": num_resamples}
