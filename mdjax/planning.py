"""Sampled-belief planning of one task and of many (SPEC §5, paper appendix C).

Pipeline per task::

    occupancy / C-space (N worlds)  ->  PRM roadmap + all-edge × all-world bits
    -> max-success search (kernels.search)  ->  replay against GT (kernels.replay)

Methods (SPEC §5). Default (``roadmap="shared"``, the paper's reading): all
methods share **one roadmap** (same robot, seed, nodes, edges and
interpolation), built in the Ours C_F (sampled floors clipped to the search
footprint) and scored for each other prior ("the edge and goal weights
induced by the selected prior", paper appendix C) in the same edge pass
(:func:`mdjax.collide.build_roadmap_and_riders`: the bits of
:func:`mdjax.collide.recheck_roadmap`, the nodes drawn from Ours' C-space). Named option ``roadmap="per_prior"``: each prior samples
its own C_F roadmap with the same sampler, seed and parameters (a prior
whose C_F is empty, or whose start pose collides, finds no path); the option
is recorded in the output's config.

- ``uniform``: the visible scene plus one target location drawn uniformly in
  the task's *hidden search region* (SPEC §5; paper "Uniform"): the
  intersection of ``hidden_polygon`` with the search polygon, by rejection
  sampling seeded by ``seed + task index``. A task without ``hidden_polygon``
  falls back to the whole search polygon; the region used is recorded per
  task (``uniform_region``). The target is a column of target-labelled points
  *above* the robot's height band, so it marks goal cells without adding an
  obstacle: the uniform prior knows nothing about hidden occupancy.
- ``one_sample``: the first sampled world (fused with the visible scene).
- ``ours``: all N sampled worlds (fused with the visible scene).
- ``gt_oracle``: the GT world.

Search: :func:`kernels.search.greedy_search` (default; ``refine`` goal-masked
passes) or :func:`kernels.search.exact_search`. Start worlds: the worlds in
which the start pose is free.

p_plan. ``p_plan_in_sample = count / N`` is the success fraction of the
chosen path on the worlds it was selected on: **optimistic** (the path
maximises it, a winner's curse), so no interval is given for it. The valid
estimate is ``p_plan_heldout``: the N worlds are split by a seeded
permutation *before anything is built* into a planning part (``1 −
holdout``) and a held-out part; a second pipeline (C-space, C_F, roadmap,
search) sees only the planning part, and its path is checked on the held-out
worlds (every checked pose free and the terminal reaching that world's
target). Its success count over the ``n_h`` held-out worlds is Binomial
given the planning part, so Hoeffding and Clopper–Pearson intervals are valid
(``covers: "mc_worlds"``: Monte-Carlo over worlds, for this task and this
path). The held-out path is also replayed against GT (``heldout.metrics``),
so the estimate can be compared with real success. Undefined (null) for
N < 2 or ``holdout = 0``.

No path: when no path succeeds in any planning world the method returns
``path_found = False`` and p_plan = 0; for replay the robot stays at the
start (a one-pose trajectory), so every replay metric stays defined — but
such a robot scores p_coll = 0, χ_GT = C_f = 1, so :func:`summarize` reports
those both over all tasks and over the tasks with a path.

Replay (:mod:`kernels.replay`): the planned path's checked poses
(:func:`mdjax.collide.path_poses`) are checked against the GT world's
C-space; d_traj is the discrete Fréchet distance to the GT-oracle path
(NaN when GT has no path); SPL uses the GT-oracle path length.

Summary intervals (:func:`summarize`), each labelled with what it covers:
``mc_worlds`` (Monte-Carlo over the worlds of one task), ``tasks`` (a
cluster bootstrap over tasks: whole clusters — by default the ``context``
field, else each task alone — are resampled) and ``family_wise``
(Bonferroni-simultaneous over a stated family).
"""

from __future__ import annotations

import dataclasses
import functools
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
from mdjax.worlds import Worlds

METHODS = ("uniform", "one_sample", "ours", "gt_oracle")
BASELINES = ("uniform", "one_sample")
PAIRED_METRICS = ("p_tgt", "p_coll", "safe_reach", "d_tgt", "chi_gt", "c_f", "spl", "d_traj")
ROADMAP_MODES = ("shared", "per_prior")
#: What each reported interval covers (the ``covers`` field of every interval).
COVERS = {"mc_worlds": "Monte-Carlo over the worlds of one task (fixed task, fixed path)",
          "tasks": "between-task: cluster bootstrap over tasks (percentile, 95 %)",
          "family_wise": "simultaneous over the stated family (Bonferroni)"}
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
      delta: miss probability of the per-task p_plan intervals.
      holdout: fraction of the worlds held out for ``p_plan_heldout`` (0: off).
        Default 0.5: an even split; the planning part keeps half the
        worlds and the held-out Hoeffding half-width at N = 100 is
        sqrt(log(2/δ)/100) ≈ 0.19.
      roadmap: ``"shared"`` (default, the paper: one roadmap in the Ours
        C_F, re-scored per prior) or ``"per_prior"`` (each prior samples its
        own C_F roadmap with the same sampler, seed and parameters).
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
    roadmap: str = "shared"
    search: str = "greedy"
    refine: int = 2
    max_labels: int = 200_000

    def __post_init__(self):
        validate.as_ints([self.num_nodes], field="num_nodes", minimum=2)
        validate.as_ints([self.k], field="k", minimum=1, maximum=int(self.num_nodes) - 1)  # no silent clamp
        C.check_roadmap_size(self.num_nodes)
        validate.as_positive(self.goal_radius, field="goal_radius")
        validate.as_positive(self.success_threshold, field="success_threshold")
        validate.as_delta(self.delta)
        if not 0.0 <= float(self.holdout) < 1.0:
            validate.fail("holdout", "a fraction in [0, 1)", self.holdout)
        if self.roadmap not in ROADMAP_MODES:
            validate.fail("roadmap", f"one of {ROADMAP_MODES}", self.roadmap)
        if self.search not in ("greedy", "exact"):
            validate.fail("search", "'greedy' or 'exact'", self.search)
        validate.as_ints([self.refine], field="refine", minimum=0)
        validate.as_ints([self.max_labels], field="max_labels", minimum=1)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        return d


def _no_path(num_worlds: int) -> ks.PathResult:
    words = -(-max(num_worlds, 1) // 32)
    return ks.PathResult(nodes=np.zeros(0, np.int32), edges=np.zeros(0, np.int32),
                         bits=np.zeros(words, np.uint32), count=0, length=0.0)


@dataclasses.dataclass(frozen=True)
class MethodPlan:
    """One method's plan.

    Attributes:
      path: the :class:`kernels.search.PathResult` (no path: empty nodes, count 0).
      roadmap: the roadmap the path lives on (None: no roadmap could be built,
        e.g. an empty C_F under ``roadmap="per_prior"``).
      num_worlds: N of the method's prior.
      success: bool[N] worlds in which the path succeeds.
      timings: seconds ``occupancy_cspace``, ``edge_checks``, ``search`` (and
        ``roadmap_build`` for a per-prior roadmap).
      no_path_reason: why there is no path (None when one was found).
    """

    path: ks.PathResult
    roadmap: C.Roadmap | None
    num_worlds: int
    success: np.ndarray
    timings: dict
    no_path_reason: str | None = None

    @property
    def p_plan_in_sample(self) -> dict:
        """The optimistic same-worlds success fraction (no interval: the path was selected on these worlds)."""
        return {"value": float(self.success.sum()) / self.num_worlds, "count": int(self.success.sum()),
                "n": int(self.num_worlds), "optimistic": True,
                "note": "in-sample: the path maximises this count on the same worlds (upward biased, no interval)"}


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


def holdout_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(plan_idx, hold_idx)`` sorted world indices, or None (``n < 2`` or ``fraction = 0``).

    A seeded permutation holds out ``round(n · fraction)`` worlds (at least 1,
    at most ``n − 1``). Drawn before any occupancy or roadmap is built.
    """
    if fraction <= 0 or n < 2:
        return None
    k = min(max(int(round(n * fraction)), 1), n - 1)
    perm = np.random.default_rng(seed).permutation(n)
    return np.sort(perm[k:]), np.sort(perm[:k])


def start_free_worlds(cs: C.CSpace, start) -> np.ndarray:
    """bool[N] worlds of ``cs`` in which the start pose is free."""
    words = np.asarray(C.collision_words(np.asarray(start, np.float32)[None], cs, field="start"))
    return ~ks.unpack_bits_np(words, num_worlds=cs.num_worlds)[0]


def plan_method(rm: C.Roadmap, cs: C.CSpace, start, *, config: PlanConfig = PlanConfig(),
                timings: dict | None = None) -> MethodPlan:
    """Searches one prior's roadmap (its in-sample success set included)."""
    timings = {} if timings is None else timings
    n = rm.num_worlds
    start_free = start_free_worlds(cs, start)
    t0 = time.perf_counter()
    res = search_roadmap(rm, start_free, config=config)
    timings["search"] = time.perf_counter() - t0
    success = ks.unpack_bits_np(res.bits, num_worlds=n)
    return MethodPlan(res, rm, n, success, timings, None if res.found else "no path succeeds in any world")


def _roadmap_kwargs(config: PlanConfig) -> dict:
    return dict(num_nodes=config.num_nodes, k=min(config.k, config.num_nodes - 1), seed=config.seed,
                radius=config.goal_radius, trans_step=config.trans_step, rot_step=config.rot_step)


def own_roadmap(cs: C.CSpace, start, *, config: PlanConfig = PlanConfig(),
                timings: dict | None = None) -> tuple[C.Roadmap | None, str | None]:
    """A roadmap in this C-space's own C_F (same sampler, seed and parameters as Ours').

    Returns ``(roadmap, None)``, or ``(None, reason)`` when none can be built:
    an empty C_F or a start pose that collides in every world.
    """
    if not bool(np.asarray(cs.free_floor).any()):
        return None, "empty C_F (no floor of this prior inside the search polygon)"
    if not start_free_worlds(cs, start).any():
        return None, "the start pose collides in every world of this prior"
    tm: dict = {}
    rm = C.build_roadmap(cs, start, **_roadmap_kwargs(config), timings=tm)
    if timings is not None:
        timings.update(tm)
    return rm, None


def path_success(rm: C.Roadmap, nodes, cs: C.CSpace, *, radius: float = 0.25,
                 index: dict | None = None) -> np.ndarray:
    """bool[N] worlds of ``cs`` in which a fixed path succeeds.

    Success in world n: every checked pose of the path (start included) is
    free and the terminal node reaches world n's target within ``radius``
    (:func:`kernels.roadmap.goal_words`) — the planner's objective, evaluated
    on worlds the path was not chosen on.
    """

    poses = C.path_poses(rm, nodes, index=index)
    hit = C.collides(poses, cs, check_volume=False)                    # bool[P N]
    window = int(math.ceil(radius / cs.grid.voxel)) + 1
    term = jnp.asarray(np.asarray(rm.nodes)[int(nodes[-1])][None])
    goal = _goal_words_jit(term, cs.target, cs.origin, radius, voxel=cs.grid.voxel, window=window)
    reach = ks.unpack_bits_np(np.asarray(goal), num_worlds=cs.num_worlds)[0]
    return ~hit.any(0) & reach


@functools.partial(jax.jit, static_argnames=("voxel", "window"))
def _goal_words_jit(nodes, target, origin, radius, *, voxel, window):
    from mdjax_kernels import roadmap as krm

    return krm.goal_words(nodes, target, origin, radius=radius, voxel=voxel, window=window)


def _clip_convex(poly: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection of two convex CCW polygons (Sutherland–Hodgman); f64[Q 2], maybe empty."""
    out = np.asarray(poly, np.float64)
    c = np.asarray(clip, np.float64)
    for a, b in zip(c, np.roll(c, -1, axis=0)):
        if len(out) == 0:
            break
        e = b - a
        s = e[0] * (out[:, 1] - a[1]) - e[1] * (out[:, 0] - a[0])  # >= 0: inside (left of a -> b)
        res = []
        for i in range(len(out)):
            j = (i + 1) % len(out)
            if s[i] >= 0:
                res.append(out[i])
            if (s[i] >= 0) != (s[j] >= 0):
                t = s[i] / (s[i] - s[j])
                res.append(out[i] + t * (out[j] - out[i]))
        out = np.asarray(res, np.float64).reshape(-1, 2)
    return out


def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    q = np.roll(poly, -1, axis=0)
    return float(0.5 * np.sum(poly[:, 0] * q[:, 1] - q[:, 0] * poly[:, 1]))


def _inside_convex(xy: np.ndarray, poly: np.ndarray) -> bool:
    """Point in a counter-clockwise convex polygon (boundary included)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (xy[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (xy[0] - a[:, 0])
    return bool((cross >= -1e-12).all())


def uniform_region(volume: SearchVolume, hidden: np.ndarray | None, *,
                   field: str = "hidden_polygon") -> tuple[np.ndarray, str]:
    """The Uniform prior's draw region: ``(f64[Q 2] convex CCW polygon, name)``.

    ``hidden_polygon ∩ search polygon`` when the task has a hidden polygon
    (name ``"hidden_polygon"``), else the search polygon (``"search_volume"``).

    Raises:
      ValueError: the hidden polygon does not overlap the search polygon.
    """
    poly = volume.polygon.astype(np.float64)
    if hidden is None:
        return poly, "search_volume"
    inter = _clip_convex(np.asarray(hidden, np.float64), poly)
    if _area(inter) <= 1e-6:
        validate.fail(field, "a polygon overlapping the search polygon (positive area)",
                      np.asarray(hidden).tolist())
    return inter, "hidden_polygon"


def uniform_target_xy(region: np.ndarray, seed: int) -> np.ndarray:
    """f64[2] a point uniform in a convex polygon (rejection sampling in its AABB, seeded)."""
    rng = np.random.default_rng(seed)
    lo, hi = region.min(0), region.max(0)
    for _ in range(10_000):
        cand = rng.uniform(lo, hi)
        if _inside_convex(cand, region):
            return cand
    return region.mean(0)  # degenerate sliver: its vertex mean (inside, convex)


def uniform_world(volume: SearchVolume, label: int, visible: np.ndarray | None, *, robot: C.RobotConfig,
                  seed: int, hidden: np.ndarray | None = None) -> np.ndarray:
    """f32[M 4] the Uniform prior's world: visible cloud + one uniform target.

    The target is a 3×3 grid of points, 4 cm apart, at ``z = robot.height +
    0.05`` (above the band: a goal marker, not an obstacle) around an ``(x, y)``
    drawn uniformly in :func:`uniform_region` (the hidden search region when
    ``hidden`` is given).
    """
    region, _ = uniform_region(volume, hidden)
    xy = uniform_target_xy(region, seed)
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
    boxes = np.asarray(task.gt_boxes, np.float32)
    g = max(8, 1 << max(len(boxes) - 1, 0).bit_length())  # box count bucketed: bounded recompiles
    bp = np.zeros((g, 6), np.float32)
    bp[: len(boxes)] = boxes
    m = kr.replay_metrics(jnp.asarray(pp), jnp.int32(n), jnp.asarray(cc), jnp.asarray(bp),
                          jnp.asarray(np.arange(g) < len(boxes)), jnp.float32(oracle_length), threshold=threshold)
    return m, pp, n


def _frechet(pp, n, qq, m) -> float:
    lp = max(pp.shape[0], qq.shape[0])
    lp = max(POSE_BUCKET, -(-lp // POSE_BUCKET) * POSE_BUCKET)  # bucketed: bounded recompiles
    a = np.zeros((lp, 2), np.float32)
    b = np.zeros((lp, 2), np.float32)
    a[: pp.shape[0]] = pp[:, :2]
    b[: qq.shape[0]] = qq[:, :2]
    return float(kr.frechet(jnp.asarray(a), jnp.int32(n), jnp.asarray(b), jnp.int32(m)))


from mdjax.formats import finite_or_none as _num  # noqa: E402  (JSON number or None for NaN/inf)


def _interval_json(est: bounds.Estimate, covers: str) -> dict:
    return {**est.to_json(), "covers": covers}


def _checked(points: np.ndarray, kw: dict) -> Worlds:
    """Worlds that :func:`plan_task` has validated (or built itself), handed to ``build_cspace`` as
    :class:`Worlds`, which it does not check again (~9 ms per C-space at N = 100)."""
    return Worlds(points=np.asarray(points, np.float32), vocab=kw["vocab"])


def _heldout(task: Task, pts: np.ndarray, split, *, config: PlanConfig, kw: dict) -> tuple[dict, dict]:
    """Plans Ours on the planning part only and checks the path on the held-out part.

    Returns ``(record, extra)``: the JSON record and ``{"roadmap", "nodes"}``
    for the GT replay of the held-out path.
    """
    plan_idx, hold_idx = split
    vol, label = task.search_volume, task.label
    tm: dict = {}
    t0 = time.perf_counter()
    cs_p = _sync(C.build_cspace(_checked(pts[plan_idx], kw), vol, label=label, require_floor=False, **kw))
    tm["occupancy_cspace"] = time.perf_counter() - t0
    rm_p, reason = own_roadmap(cs_p, task.start, config=config, timings=tm)
    res, nodes = None, np.zeros(0, np.int32)
    count_p = 0
    if rm_p is not None:
        t0 = time.perf_counter()
        res = search_roadmap(rm_p, start_free_worlds(cs_p, task.start), config=config)
        tm["search"] = time.perf_counter() - t0
        count_p = int(res.count)
        if res.found:
            nodes = np.asarray(res.nodes)
        else:
            reason = "no path succeeds in any planning world"
    n_h = len(hold_idx)
    t0 = time.perf_counter()
    if len(nodes):
        cs_h = _sync(C.build_cspace(_checked(pts[hold_idx], kw), vol, label=label, require_floor=False, **kw))
        succ = path_success(rm_p, nodes, cs_h, radius=config.goal_radius)
    else:
        succ = np.zeros(n_h, bool)
    tm["heldout_check"] = time.perf_counter() - t0
    k = int(succ.sum())
    rec = {
        "path_found": bool(len(nodes)), "no_path_reason": None if len(nodes) else reason,
        "n_plan": int(len(plan_idx)), "n_heldout": int(n_h), "holdout": float(config.holdout),
        "heldout_worlds": [int(i) for i in hold_idx],
        "count": k, "value": k / n_h,
        "hoeffding": _interval_json(bounds.interval(k, n_h, method="hoeffding", delta=config.delta), "mc_worlds"),
        "clopper_pearson": _interval_json(bounds.interval(k, n_h, method="clopper_pearson", delta=config.delta),
                                          "mc_worlds"),
        "planning_part_in_sample": {"value": count_p / len(plan_idx), "count": count_p, "n": int(len(plan_idx)),
                                    "optimistic": True},
        "path": nodes.tolist(), "runtime_s": tm,
    }
    return rec, {"roadmap": rm_p, "nodes": nodes}


def _singles_cspace(singles: Sequence[str], world_of: dict, vol, label, kw: dict) -> C.CSpace | None:
    """The single-world priors' worlds (one each) stacked as the worlds of one C-space (same grid,
    label, robot): world ``i`` of the stack is prior ``i``, each world's bits computed from that world
    only, so one all-edge pass gives every prior's bits exactly as a pass of its own."""
    from mdjax_kernels.common import PAD_LABEL

    if not singles:
        return None
    clouds = [np.asarray(world_of[m][0], np.float32) for m in singles]
    stack = np.zeros((len(clouds), max(len(c) for c in clouds), 4), np.float32)
    stack[..., 3] = PAD_LABEL  # pad rows: dropped by every kernel, as the unpadded world's
    for i, c in enumerate(clouds):
        stack[i, : len(c)] = c
    return C.build_cspace(_checked(stack, kw), vol, label=label, require_floor=False, **kw)


def _split_singles(both: C.Roadmap, singles: Sequence[str], share: float) -> dict:
    """``{method: (roadmap, seconds)}``: the roadmap of :func:`_singles_cspace` split into one roadmap
    per prior (bit ``i`` of word 0 is prior ``i``), each reporting ``share`` seconds."""
    free, goal = np.asarray(both.edge_free), np.asarray(both.goal)
    out = {}
    for i, m in enumerate(singles):
        bit = lambda x: jnp.asarray(((x[:, :1] >> np.uint32(i)) & np.uint32(1)).astype(np.uint32))
        out[m] = (dataclasses.replace(both, edge_free=bit(free), goal=bit(goal), num_worlds=1), share)
    return out


def plan_task(task: Task, worlds, gt_points: np.ndarray, *, visible: np.ndarray | None = None,
              config: PlanConfig = PlanConfig(), task_index: int = 0, vocab: Vocabulary = DEFAULT_VOCAB,
              methods: Sequence[str] = METHODS) -> dict:
    """Plans one task with every method and replays each path against GT.

    Args:
      task: the task (needs ``search_volume`` and ``start``; ``hidden_polygon``
        is the Uniform prior's draw region when present).
      worlds: :class:`mdjax.worlds.Worlds` or f32[N M 4] sampled worlds, the
        visible scene already fused (see :func:`mdjax.io.load_worlds`).
      gt_points: f32[P 4] the GT room cloud.
      visible: f32[V 4] observed cloud for the Uniform prior (None: none).
      config: :class:`PlanConfig`.
      task_index: seeds the Uniform prior's target draw (``seed + index``).
      methods: subset of :data:`METHODS`; ``gt_oracle`` is always run (replay needs it) and so is
        ``ours`` under the shared roadmap (it is Ours' roadmap); a per-prior run may omit ``ours``.

    Returns:
      A JSON-ready dict: ``task_id``, ``context``, ``num_worlds``, ``p_det``,
      ``roadmap`` (``mode`` and Ours' size), ``uniform_region``,
      ``runtime_s`` (``roadmap_build`` shared, then per method
      ``occupancy_cspace``, ``edge_checks``, ``search``), ``methods`` (per
      method: ``path_found`` (``found`` is the same), ``no_path_reason``,
      ``path`` node ids, ``poses``, ``count``, ``p_plan_in_sample``
      (optimistic), ``p_plan_heldout`` (Ours when N ≥ 2 and holdout > 0, else
      null), replay ``metrics`` and ``d_traj``). Undefined values are ``None``.
    """
    task.require("search_volume", "start")
    for m in methods:
        if m not in METHODS:
            validate.fail("methods", f"names in {METHODS}", m)
    methods = tuple(m for m in METHODS if m in set(methods) | {"gt_oracle"})
    if config.roadmap == "shared":  # the shared roadmap is Ours' (its C_F and worlds)
        methods = tuple(m for m in METHODS if m in set(methods) | {"ours"})
    pts = np.asarray(getattr(worlds, "points", worlds), np.float32)
    pts = validate.as_points(pts, field=f"task {task.task_id!r} worlds", ranks=(3,), vocab=vocab)
    gt = validate.as_points(gt_points, field=f"task {task.task_id!r} gt_points", ranks=(2,), vocab=vocab)
    if visible is not None and len(np.asarray(visible)) > 0:  # fused into the Uniform prior's world
        visible = validate.as_points(visible, field=f"task {task.task_id!r} visible", ranks=(2,), vocab=vocab)
    n = pts.shape[0]
    vol, label = task.search_volume, task.label
    region, region_name = uniform_region(vol, task.hidden_polygon, field=f"task {task.task_id!r}.hidden_polygon")
    # The held-out split is drawn before anything is built.
    split = holdout_split(n, config.holdout, config.seed)
    kw = dict(robot=config.robot, grid=config.grid, vocab=vocab)
    timings: dict = {}
    # Ours: C-space of all N worlds, the shared roadmap (skipped only for per-prior runs without Ours).
    priors, rm, joint, riders = {}, None, {}, ()
    timings["roadmap_build"] = 0.0
    xy = uniform_target_xy(region, config.seed + task_index)
    world_of = {"one_sample": pts[:1], "gt_oracle": gt[None],
                "uniform": uniform_world(vol, label, visible, robot=config.robot, seed=config.seed + task_index,
                                         hidden=task.hidden_polygon)[None]}
    singles = [m for m in methods if m != "ours"]
    if "ours" in methods:
        t0 = time.perf_counter()
        cs_ours = _sync(C.build_cspace(_checked(pts, kw), vol, label=label, **kw))
        t_ours_cs = time.perf_counter() - t0
        # Under the shared roadmap the single-world priors ride on Ours' edge pass (their words read by
        # the same lookups); the nodes are drawn from Ours' C-space alone.
        t0 = time.perf_counter()
        if config.roadmap == "shared" and singles:
            riders = (_sync(_singles_cspace(singles, world_of, vol, label, kw)),)
        t_riders_cs = time.perf_counter() - t0
        rm_t: dict = {}
        rm, ridden = C.build_roadmap_and_riders(cs_ours, task.start, **_roadmap_kwargs(config), timings=rm_t,
                                                riders=riders)
        timings["roadmap_build"] = rm_t["roadmap_build"]
        # each prior of the pass reports an equal share of it (the singles also their stacked C-space)
        share = rm_t["edge_checks"] / (1 + (len(singles) if ridden else 0))
        priors["ours"] = (cs_ours, rm, {"occupancy_cspace": t_ours_cs, "edge_checks": share}, None)
        if ridden:
            joint = _split_singles(ridden[0], singles, share + t_riders_cs / len(singles))
    for m in singles:
        t0 = time.perf_counter()
        if riders and len(singles) == 1:  # the stack of one prior's world is that world: its C-space as built
            cs = riders[0]
        else:
            cs = _sync(C.build_cspace(_checked(world_of[m], kw), vol, label=label, require_floor=False, **kw))
        tm = {"occupancy_cspace": time.perf_counter() - t0}
        if config.roadmap == "shared":
            rmm, reason = joint[m][0], None
            tm["edge_checks"] = joint[m][1]
        else:
            rmm, reason = own_roadmap(cs, task.start, config=config, timings=tm)
            tm.setdefault("roadmap_build", 0.0)
            tm.setdefault("edge_checks", 0.0)
        priors[m] = (cs, rmm, tm, reason)
    plans = {}
    for m in methods:
        cs, rmm, tm, reason = priors[m]
        if rmm is None:
            tm["search"] = 0.0
            plans[m] = MethodPlan(_no_path(cs.num_worlds), None, cs.num_worlds, np.zeros(cs.num_worlds, bool),
                                  tm, reason)
        else:
            plans[m] = plan_method(rmm, cs, task.start, config=config, timings=tm)
    held, held_extra = None, None
    if split is not None and "ours" in methods:
        held, held_extra = _heldout(task, pts, split, config=config, kw=kw)
    # Replay against GT.
    gt_cs = priors["gt_oracle"][0]
    start = np.asarray(task.start, np.float32)[None]

    def poses_of(roadmap, nodes):
        return C.path_poses(roadmap, nodes) if len(nodes) else start

    oracle = plans["gt_oracle"]
    oracle_len = oracle.path.length if oracle.path.found else math.nan
    oracle_poses = poses_of(oracle.roadmap, oracle.path.nodes)

    def replay(poses):
        met, pp, k = _replay(poses, gt_cs, task, oracle_len, config.success_threshold)
        d_traj = _frechet(poses, k, oracle_poses, oracle_poses.shape[0]) if oracle.path.found else math.nan
        metrics = {f: _num(getattr(met, f)) for f in kr.ReplayMetrics._fields if f != "category"}
        metrics["category"] = kr.CATEGORIES[int(met.category)]
        metrics["d_traj"] = _num(d_traj)
        return metrics

    out_methods = {}
    for m in methods:
        plan = plans[m]
        poses = poses_of(plan.roadmap, plan.path.nodes)
        found = bool(plan.path.found)
        out_methods[m] = {
            "path_found": found, "found": found, "no_path_reason": plan.no_path_reason,
            "path": np.asarray(plan.path.nodes).tolist(),
            "poses": np.round(poses, 5).tolist(), "num_worlds": plan.num_worlds, "count": int(plan.path.count),
            "planned_length": _num(plan.path.length),
            "p_plan_in_sample": plan.p_plan_in_sample,
            "p_plan_heldout": None,
            "p_plan_heldout_undefined": "N < 2 or holdout = 0" if (m != "ours" or held is None) else None,
            "metrics": replay(poses), "runtime_s": dict(plan.timings),
        }
    if held is not None:
        held["metrics"] = replay(poses_of(held_extra["roadmap"], held_extra["nodes"]))
        out_methods["ours"]["p_plan_heldout"] = held
    p_det = float(np.mean([(np.round(w[:, 3]) == label).any() for w in pts]))
    return {
        "task_id": task.task_id, "context": task.context, "num_worlds": n, "p_det": p_det,
        "roadmap": {"mode": config.roadmap, "num_nodes": None if rm is None else int(rm.num_nodes),
                    "num_edges": None if rm is None else int(rm.num_edges)},
        "uniform_region": region_name, "uniform_target_xy": [float(v) for v in xy],
        "runtime_s": {"roadmap_build": timings["roadmap_build"],
                      **{m: dict(plans[m].timings) for m in methods},
                      **({"ours_heldout": dict(held["runtime_s"])} if held is not None else {})},
        "methods": out_methods,
    }


#: Below this many clusters the summary warns that its bootstrap intervals are unreliable.
FEW_CLUSTERS = 20
#: Metrics reported over all tasks and over the tasks with a path.
MEAN_METRICS = PAIRED_METRICS + ("length",)


def cluster_ids(results: Sequence[dict], field: str = "context") -> tuple[np.ndarray, int, int]:
    """``(i32[T] cluster index, C, number of tasks that fell back to their own cluster)``.

    ``field`` names a key of each result (e.g. ``context``, ``room``;
    ``task_id``: every task alone). A task without the field is its own
    cluster.
    """
    keys, fallback = [], 0
    for r in results:
        v = r.get(field)
        if v is None:
            fallback += 1
            keys.append(("task", r["task_id"]))
        else:
            keys.append(("c", str(v)))
    uniq = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    return np.array([uniq[k] for k in keys], np.int32), len(uniq), fallback


def holm_adjust(p: np.ndarray) -> np.ndarray:
    """Holm (1979) step-down adjusted p-values (same order as ``p``)."""
    p = np.asarray(p, np.float64)
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    run = 0.0
    for rank, i in enumerate(order):
        run = max(run, min(1.0, (m - rank) * p[i]))
        adj[i] = run
    return adj


def _percentile(means: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    a = (1.0 - level) / 2.0
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanquantile(means, a, axis=0), np.nanquantile(means, 1.0 - a, axis=0)


def summarize(results: Sequence[dict], *, key=None, num_resamples: int = 10_000, cluster: str = "context",
              level: float = 0.95, delta: float = 0.05) -> dict:
    """Method means with between-task intervals, held-out p_plan, paired
    cluster-bootstrap differences of Ours against each baseline (with
    family-wise intervals), paired counts and outcome transitions.

    Args:
      results: :func:`plan_task` outputs.
      key: PRNG key for the bootstrap (default ``jax.random.key(0)``).
      num_resamples: bootstrap resamples.
      cluster: result field naming the cluster that is resampled as a whole
        (default ``context``; tasks without it, or ``"task_id"``: one task
        per cluster).
      level: coverage of the bootstrap intervals (0.95).
      delta: miss probability of the simultaneous per-task held-out statement.

    Every interval carries ``covers`` (:data:`COVERS`).
    """
    if not results:
        validate.fail("results", "at least one plan_task result", "none")
    validate.as_ints([num_resamples], field="num_resamples", minimum=1)
    if not 0.0 < float(level) < 1.0:
        validate.fail("level", "a coverage in (0, 1)", level)
    validate.as_delta(delta)
    key = jax.random.key(0) if key is None else key
    methods = [m for m in METHODS if all(m in r["methods"] for r in results)]
    cid, num_clusters, fallback = cluster_ids(results, cluster)
    t = len(results)

    def col(m, f):
        return np.array([np.nan if r["methods"][m]["metrics"][f] is None else r["methods"][m]["metrics"][f]
                         for r in results], np.float32)

    def found_of(m):
        return np.array([bool(r["methods"][m].get("path_found", r["methods"][m].get("found"))) for r in results])

    # Every column of every table is resampled with one set of cluster draws (one compile per T, C).
    cols, masks, names = [], [], []

    def add(name, values, mask):
        v = np.asarray(values, np.float32)
        cols.append(v)
        masks.append(np.broadcast_to(np.asarray(mask, bool), v.shape) & np.isfinite(v))
        names.append(name)

    hv_of = {}
    for m in methods:
        found = found_of(m)
        for f in MEAN_METRICS:
            add(("all", m, f), col(m, f), True)
            add(("path", m, f), col(m, f), found)
        add(("all", m, "path_found"), found.astype(np.float32), True)
        add(("all", m, "p_plan_in_sample"),
            np.array([r["methods"][m]["p_plan_in_sample"]["value"] for r in results], np.float32), True)
        hv = [r["methods"][m].get("p_plan_heldout") for r in results]
        if any(h is not None for h in hv):
            hv_of[m] = hv
            met = [h.get("metrics") if h is not None else None for h in hv]
            add(("held", m, "mean"), [np.nan if h is None else h["value"] for h in hv], True)
            add(("held", m, "replayed_p_tgt"), [np.nan if x is None else x["p_tgt"] for x in met], True)
            add(("held", m, "replayed_safe_reach"), [np.nan if x is None else x["safe_reach"] for x in met], True)
    pairs = [b for b in BASELINES if b in methods] if "ours" in methods else []
    for b in pairs:
        for f in PAIRED_METRICS:
            a_, b_ = col("ours", f), col(b, f)
            ok = np.isfinite(a_) & np.isfinite(b_)
            add(("pair", b, f), np.where(ok, a_ - b_, 0.0), ok)
    values, mask = np.stack(cols, 1), np.stack(masks, 1)
    point, bm = kr.cluster_bootstrap_means(key, jnp.asarray(values), jnp.asarray(mask), jnp.asarray(cid),
                                           num_clusters=num_clusters, num_resamples=num_resamples)
    point, bm = np.asarray(point), np.asarray(bm)
    lo, hi = _percentile(bm, level)
    at = {n: j for j, n in enumerate(names)}

    def iv(name):
        j = at[name]
        return {"value": _num(point[j]), "lo": _num(lo[j]), "hi": _num(hi[j]), "num_tasks": int(mask[:, j].sum()),
                "covers": "tasks", "level": level}

    means, with_path, task_iv, heldout = {}, {}, {}, {}
    for m in methods:
        all_names = MEAN_METRICS + ("path_found", "p_plan_in_sample")
        means[m] = {f: _num(point[at[("all", m, f)]]) for f in all_names}
        means[m]["p_plan"] = means[m]["p_plan_in_sample"]  # legacy alias: in-sample, optimistic
        task_iv[m] = {f: iv(("all", m, f)) for f in all_names}
        task_iv[m]["p_plan_in_sample"]["optimistic"] = True
        with_path[m] = {"num_tasks": int(found_of(m).sum()), **{f: iv(("path", m, f)) for f in MEAN_METRICS}}
        if m in hv_of:
            n_h = np.array([h["n_heldout"] for h in hv_of[m] if h is not None])
            h_fw = len(n_h)
            eps = bounds.hoeffding_eps(int(n_h.min()), delta, num_hypotheses=h_fw)
            heldout[m] = {
                "mean": iv(("held", m, "mean")), "replayed_p_tgt": iv(("held", m, "replayed_p_tgt")),
                "replayed_safe_reach": iv(("held", m, "replayed_safe_reach")),
                "all_tasks_simultaneous": {
                    "statement": "with probability >= 1 - delta, for every task at once, |p_plan_heldout - "
                                 "p_true(held-out path)| <= half_width (Hoeffding, union bound over tasks)",
                    "method": "hoeffding", "delta": delta, "num_hypotheses": h_fw,
                    "n_heldout_min": int(n_h.min()), "half_width": float(eps), "covers": "family_wise"},
            }
    # Paired differences: Ours − baseline (same cluster draws), counts, transitions.
    paired, family = {}, []
    for b in pairs:
        bs = {}
        for f in PAIRED_METRICS:
            j = at[("pair", b, f)]
            bs[f] = {"mean_delta": _num(point[j]), "lo": _num(lo[j]), "hi": _num(hi[j]),
                     "num_tasks": int(mask[:, j].sum()), "covers": "tasks", "level": level}
            if mask[:, j].any():
                col_b = bm[:, j][np.isfinite(bm[:, j])]
                nb = len(col_b)  # two-sided percentile-bootstrap p-value, floored at 1 / (B + 1)
                p = min(1.0, 2.0 * min(1 + np.sum(col_b <= 0), 1 + np.sum(col_b >= 0)) / (nb + 1)) if nb else 1.0
                family.append((f"ours_vs_{b}", f, bm[:, j], float(p)))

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
            "bootstrap": bs, "counts": {k: int(v) for k, v in counts._asdict().items()},
            "transitions": {"rows": f"{b} category", "cols": "ours category", "labels": list(kr.CATEGORIES),
                            "table": table.tolist()},
        }
    size = len(family)
    if size:
        holm = holm_adjust(np.array([p for *_, p in family]))
        fw_level = 1.0 - (1.0 - level) / size
        for (pair, f, bm_j, p), ph in zip(family, holm):
            lo, hi = _percentile(bm_j[:, None], fw_level)
            e = paired[pair]["bootstrap"][f]
            e["bonferroni"] = {"lo": _num(lo[0]), "hi": _num(hi[0]), "level_each": fw_level,
                               "covers": "family_wise"}
            e["p_value"] = p
            e["p_holm"] = float(ph)
    fam = {"members": [f"{pair}.{f}" for pair, f, *_ in family], "size": size,
           "family_wise_level": level, "method": "Bonferroni simultaneous percentile intervals (each at level "
           "1 - (1 - level)/size); Holm step-down adjusted bootstrap p-values for H0: mean delta = 0"}
    return {"num_tasks": t, "level": level, "num_resamples": num_resamples, "covers": COVERS,
            "cluster": {"field": cluster, "num_clusters": num_clusters, "tasks_without_field": fallback,
                        "note": "whole clusters are resampled; a task without the field is its own cluster",
                        "warning": (f"only {num_clusters} clusters: percentile-bootstrap intervals over so few "
                                    "clusters undercover" if num_clusters < FEW_CLUSTERS else None)},
            "means": means, "means_over": "all tasks (a method without a path stays at the start: p_coll 0, "
                                          "chi_gt = c_f = 1)",
            "task_intervals": task_iv, "means_with_path": with_path, "p_plan_heldout": heldout,
            "paired": paired, "paired_family": fam}


def calibration(results: Sequence[dict], *, method: str = "ours", num_bins: int = 5,
                outcome: str = "p_tgt") -> dict:
    """Held-out p_plan against replayed GT success of the same (held-out) path, binned.

    Tasks are binned by ``p_plan_heldout`` into ``num_bins`` equal-width bins
    on [0, 1] (the last bin closed); per bin: task count, mean predicted
    p_plan, mean replayed ``outcome`` (``p_tgt`` or ``safe_reach``) of the
    held-out path. Tasks without a held-out estimate are skipped (counted).
    Bin means carry no interval (a bin is a selected subset of tasks).
    """
    validate.as_ints([num_bins], field="num_bins", minimum=1)
    if outcome not in ("p_tgt", "safe_reach"):
        validate.fail("outcome", "'p_tgt' or 'safe_reach'", outcome)
    pred, obs, skipped = [], [], 0
    for r in results:
        h = (r.get("methods") or {}).get(method, {}).get("p_plan_heldout")
        if h is None or h.get("metrics") is None or h["metrics"].get(outcome) is None:
            skipped += 1
            continue
        pred.append(float(h["value"]))
        obs.append(float(h["metrics"][outcome]))
    pred, obs = np.asarray(pred), np.asarray(obs)
    edges = np.linspace(0.0, 1.0, num_bins + 1)
    which = np.clip(np.searchsorted(edges, pred, side="right") - 1, 0, num_bins - 1)
    bins = []
    for b in range(num_bins):
        sel = which == b
        bins.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "num_tasks": int(sel.sum()),
                     "mean_p_plan_heldout": _num(pred[sel].mean()) if sel.any() else None,
                     f"mean_replayed_{outcome}": _num(obs[sel].mean()) if sel.any() else None})
    return {"method": method, "outcome": outcome, "num_tasks": int(len(pred)), "tasks_skipped": skipped,
            "bins": bins, "note": "predicted: p_plan_heldout of the path planned on the planning part; observed: "
                                  "that path replayed against GT"}


def roadmap_sensitivity(shared: Sequence[dict], per_prior: Sequence[dict], *, key=None,
                        num_resamples: int = 10_000, cluster: str = "context", level: float = 0.95,
                        metrics: Sequence[str] = ("p_tgt", "p_coll", "chi_gt", "c_f", "safe_reach")) -> dict:
    """How much the planning table moves under ``roadmap="per_prior"``.

    Args:
      shared, per_prior: :func:`plan_task` outputs of the same tasks (same
        order by task id) under the two roadmap modes.

    Returns:
      per method and metric: mean under each mode and the paired mean
      difference ``per_prior − shared`` with a cluster-bootstrap interval
      over tasks (``covers: "tasks"``), plus ``path_found`` rates.
    """
    ids_a = [r["task_id"] for r in shared]
    if ids_a != [r["task_id"] for r in per_prior]:
        validate.fail("per_prior", "results of the same tasks in the same order as shared", "different task ids")
    key = jax.random.key(0) if key is None else key
    methods = [m for m in METHODS if all(m in r["methods"] for r in list(shared) + list(per_prior))]
    cid, num_clusters, _ = cluster_ids(shared, cluster)

    def col(rs, m, f):
        if f == "path_found":
            return np.array([float(r["methods"][m]["path_found"]) for r in rs], np.float32)
        return np.array([np.nan if r["methods"][m]["metrics"][f] is None else r["methods"][m]["metrics"][f]
                         for r in rs], np.float32)

    names, vals, masks = [], [], []
    for m in methods:
        for f in tuple(metrics) + ("path_found",):
            a, b = col(shared, m, f), col(per_prior, m, f)
            for tag, v, ok in (("shared", a, np.isfinite(a)), ("per_prior", b, np.isfinite(b)),
                               ("delta", np.where(np.isfinite(a) & np.isfinite(b), b - a, 0.0),
                                np.isfinite(a) & np.isfinite(b))):
                names.append((m, f, tag))
                vals.append(v)
                masks.append(ok)
    point, bm = kr.cluster_bootstrap_means(key, jnp.asarray(np.stack(vals, 1)), jnp.asarray(np.stack(masks, 1)),
                                           jnp.asarray(cid), num_clusters=num_clusters, num_resamples=num_resamples)
    point, bm = np.asarray(point), np.asarray(bm)
    lo, hi = _percentile(bm, level)
    table: dict = {}
    for j, (m, f, tag) in enumerate(names):
        table.setdefault(m, {}).setdefault(f, {})[tag] = {"value": _num(point[j]), "lo": _num(lo[j]),
                                                          "hi": _num(hi[j]), "covers": "tasks", "level": level}
    return {"num_tasks": len(shared), "cluster": {"field": cluster, "num_clusters": num_clusters},
            "difference": "per_prior − shared (paired by task)", "table": table}


def headline_fields(summary: dict, method: str) -> dict:
    """The planning fields a run summary reports for one method, each interval with ``covers``.

    ``path_found`` (rate over tasks), ``p_plan_in_sample`` (optimistic, no
    interval), ``p_plan_heldout`` (``value, lo, hi``: mean over tasks of the
    held-out estimate with its between-task interval; None where undefined),
    ``replayed_p_tgt_heldout_path`` and ``task_intervals`` for p_tgt, p_coll,
    χ_GT, C_f and safe reach, and the same metrics over the tasks with a path.
    """
    ti = summary["task_intervals"][method]
    h = summary.get("p_plan_heldout", {}).get(method)

    def vlh(d):
        return {k: d[k] for k in ("value", "lo", "hi", "num_tasks", "covers")}

    wp = summary["means_with_path"][method]
    keys = ("p_tgt", "p_coll", "chi_gt", "c_f", "safe_reach")
    return {
        "path_found": ti["path_found"]["value"],
        "p_plan_in_sample": {"value": ti["p_plan_in_sample"]["value"], "optimistic": True},
        "p_plan_heldout": None if h is None else vlh(h["mean"]),
        "replayed_p_tgt_heldout_path": None if h is None else vlh(h["replayed_p_tgt"]),
        "task_intervals": {k: vlh(ti[k]) for k in keys},
        "with_path": {"num_tasks": wp["num_tasks"], **{k: vlh(wp[k]) for k in keys}},
    }
