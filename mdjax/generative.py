"""Generative evaluation: every SPEC §4 metric for all tasks and samples (the jit boundary).

``evaluate_gen`` validates everything eagerly, then walks the tasks in
fixed-size chunks (at most two shapes, so two compiles: the last chunk holds
only the remaining tasks, padded by repeating one only up to a multiple of
the device count; a chunk whose estimated memory exceeds the machine's is
shrunk first, see :mod:`mdjax.resources`), and per chunk runs one jitted call each for

* placement (:mod:`kernels.instances`): ``d``, the attaining centre and the
  instance count per sample, on each world's target rows only (taken out on
  the host, :func:`target_rows`, so one executable per target capacity serves
  every M, N and source), with host-side retry when a buffer overflowed;
* the registered metrics (:mod:`mdjax.registry`), p_det among them;
* class presence for the semantic KL (:mod:`kernels.semantic`);
* Chamfer per sample against the task's GT cloud (:mod:`kernels.chamfer`).

From the per-sample statistics it then computes, each in one jitted call,
the mOPR/bOPR grid over all K × τ (:mod:`kernels.opr`), the placement energy
(overall and per budget, :mod:`kernels.energy`), first-hit coverage
(:mod:`kernels.coverage`) and D_sem. Undefined values are ``None`` in the
JSON (never 0).

Definitions and intervals (recorded in the report's ``config``):

* ``d`` is the gap to the task's own GT instance, box 0 of ``gt_boxes`` (the
  paper's ``d_ti = dist(Â_t^i, A_t)``; ``d_target="instance"``, the default).
  ``d_target="class"`` scores the nearest GT instance of the class (class-level
  search). The boxes are selected on the host (a mask over ``gt_boxes``).
  The energy always pairs the GT centre of box 0 with the sample component
  nearest box 0 (in ``"class"`` mode a second placement pass gives it).
* Every aggregate carries up to two intervals, each labelled by what it
  covers: ``mc_worlds`` — Monte-Carlo error of the sampled worlds with the
  tasks fixed (Hoeffding on the pooled [0, 1] indicators; none for unbounded
  metrics), and ``tasks`` — a percentile bootstrap over tasks, resampling
  clusters named by a task field (``cluster``, default ``context`` where
  tasks have one; each task its own cluster otherwise). Per-task intervals
  are a family of size T: each holds on its own at ``1 − delta``, and the
  ``*_family`` ones hold for all tasks at once (Bonferroni, ``num_hypotheses =
  T``, labelled ``family_wise``).
* ``deterministic=True`` (one-hypothesis baselines: N = 1 or identical copies): no Monte-Carlo
  interval and no anytime stopping; task-level intervals remain.
* ``stop_width=ε``: per task and indicator metric, an anytime-valid betting
  confidence sequence (:func:`mdjax.bounds.betting_cs`) and the N at which
  "stop when width ≤ ε" stops, with the interval there. With ``checkpoint_dir`` the per-chunk statistics are saved
with orbax after every chunk; a rerun with the same inputs and settings
(every byte, see :mod:`mdjax.checkpoint`) resumes after the last saved chunk.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels import chamfer as chamfer_k
from mdjax_kernels import energy as energy_k
from mdjax_kernels import opr as opr_k
from mdjax_kernels import semantic as semantic_k
from mdjax_kernels.events import pad_polygon
from mdjax_kernels.common import PAD_LABEL, TWIN_BACKENDS, host_twin
from mdjax_kernels.instances import CPU_MAP_BATCH, DEFAULT_GRID, LOSER_SLOTS, Placement, placement_batch
from mdjax import bounds, devices, trace_cache, validate
from mdjax.estimators import _coverage_jit
from mdjax.registry import METRICS, Metric, MetricRegistry, TaskContext, metric_values
from mdjax.tasks import ROOMS, Task
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds, bucket_size

PAPER_KS = (1, 2, 4, 8, 16, 32, 64, 100)
PAPER_TAUS = (0.25, 0.5, 1.0)
CHAMFER_MODES = ("exact", "grid", "none")
D_TARGETS = ("instance", "class")
FAMILIES = ("bonferroni", "none")
ENERGY_NOTE = ("energy is the paper's V-statistic: its expectation depends on the number of detections N, so "
               "values are not comparable across methods with different N; energy_fair is the unbiased "
               "U-statistic (comparable across N, null with fewer than 2 detections)")


@dataclasses.dataclass(frozen=True)
class GenConfig:
    """Settings of a generative evaluation (array-free, hashable).

    Attributes:
      ks: sample budgets K (each 1..N).
      taus: OPR tolerances τ in metres (each ≥ 0).
      voxel: instance-splitting voxel in metres (SPEC §4 default 0.10).
      chamfer: ``exact`` | ``grid`` | ``none``.
      chamfer_voxel: grid-mode voxel h (the error bound is in the report).
      chamfer_form: exact-mode distance evaluation: ``diff`` (coordinate
        differences, exact to float32 rounding: a GT oracle scores 0) or
        ``dot`` (|a|²+|b|²−2a·b, ~3× faster, up to ~1e-4 m off near
        coincident points).
      delta: interval miss probability.
      interval: interval method (see :mod:`mdjax.bounds`).
      alpha: D_sem smoothing.
      task_batch: tasks per jitted chunk.
      metrics: names of registered metrics to report (None: all that apply).
      d_target: ``"instance"`` (GT box 0, the paper's, default) or ``"class"``
        (nearest GT box of the class).
      deterministic: the worlds are one hypothesis (N = 1, or identical copies): no Monte-Carlo
        interval, no U-statistic energy.
      cluster: task field naming the bootstrap cluster (default ``context``;
        tasks without it are their own cluster; ``task``: no clustering).
      family: simultaneous per-task intervals: ``bonferroni`` or ``none``.
      num_resamples: bootstrap resamples for the task-level intervals.
      bootstrap_seed: their seed.
      stop_width: ε of the anytime stopping rule (None: not computed).
    """

    ks: tuple[int, ...] = PAPER_KS
    taus: tuple[float, ...] = PAPER_TAUS
    voxel: float = 0.10
    chamfer: str = "exact"
    chamfer_voxel: float = 0.05
    chamfer_form: str = "diff"
    delta: float = 0.05
    interval: str = "hoeffding"
    alpha: float = 1.0
    task_batch: int = 8
    metrics: tuple[str, ...] | None = None
    d_target: str = "instance"
    deterministic: bool = False
    cluster: str = "context"
    family: str = "bonferroni"
    num_resamples: int = 2000
    bootstrap_seed: int = 0
    stop_width: float | None = None

    def validated(self, num_worlds: int) -> "GenConfig":
        if self.d_target not in D_TARGETS:
            validate.fail("d_target", f"one of {D_TARGETS}", repr(self.d_target))
        if self.family not in FAMILIES:
            validate.fail("family", f"one of {FAMILIES}", repr(self.family))
        fields = {f.name for f in dataclasses.fields(Task)} | {"task"}
        if not isinstance(self.cluster, str) or self.cluster not in fields:
            validate.fail("cluster", f"a task field, one of {sorted(fields)}", repr(self.cluster))
        if not isinstance(self.deterministic, bool):
            validate.fail("deterministic", "True or False", self.deterministic)
        if int(self.num_resamples) < 10:
            validate.fail("num_resamples", "an integer >= 10", self.num_resamples)
        if self.stop_width is not None:
            w = validate.as_positive(self.stop_width, field="stop_width")
            if w > 1:
                validate.fail("stop_width", "a width in (0, 1]", self.stop_width)
        if self.deterministic:
            if tuple(self.ks) == PAPER_KS and num_worlds == 1:
                self = dataclasses.replace(self, ks=(1,))
            if self.stop_width is not None:
                validate.fail("stop_width", "None for deterministic worlds (nothing to stop)", self.stop_width)
        ks = validate.as_ints(self.ks, field="K", minimum=1)
        if max(ks) > num_worlds:
            validate.fail("K", f"budgets <= N = {num_worlds} (the number of sampled worlds)", max(ks))
        taus = validate.as_floats(self.taus, field="tau", minimum=0.0)
        validate.as_positive(self.voxel, field="voxel")
        validate.as_positive(self.chamfer_voxel, field="chamfer_voxel")
        validate.as_positive(self.alpha, field="alpha")
        validate.as_delta(self.delta)
        if self.chamfer not in CHAMFER_MODES:
            validate.fail("chamfer", f"one of {CHAMFER_MODES}", self.chamfer)
        if self.chamfer_form not in ("diff", "dot"):
            validate.fail("chamfer_form", "'diff' or 'dot'", self.chamfer_form)
        if self.interval not in bounds.METHODS:
            validate.fail("interval", f"one of {bounds.METHODS}", self.interval)
        if int(self.task_batch) < 1:
            validate.fail("task_batch", "a positive integer", self.task_batch)
        return dataclasses.replace(self, ks=ks, taus=taus, task_batch=int(self.task_batch),
                                   num_resamples=int(self.num_resamples))


# -- task arrays -----------------------------------------------------------------


def _pow2(n: int, minimum: int) -> int:
    """Host helper: the smallest power of two >= ``n``, at least ``minimum``."""
    return max(int(minimum), 1 << max(int(n) - 1, 0).bit_length())



def task_context(tasks: Sequence[Task], vocab: Vocabulary = DEFAULT_VOCAB) -> TaskContext:
    """Stacks what kernels need from the tasks into a :class:`TaskContext` with axis T."""
    t = len(tasks)
    # box and vertex counts padded to powers of two (masked boxes, repeated vertices): contexts of
    # different task sets (the shards of a run) share shapes, so the kernels taking them compile once
    g = _pow2(max(x.gt_boxes.shape[0] for x in tasks), 4)
    boxes = np.zeros((t, g, 6), np.float32)
    mask = np.zeros((t, g), bool)
    nverts = _pow2(max([4] + [x.search_volume.polygon.shape[0] for x in tasks if x.search_volume is not None]), 8)
    huge = np.array([[-1e9, -1e9], [1e9, -1e9], [1e9, 1e9], [-1e9, 1e9]], np.float32)
    polys = np.zeros((t, nverts, 2), np.float32)
    zs = np.zeros((t, 2), np.float32)
    has = np.zeros((t,), bool)
    region = np.tile(np.array([-np.inf] * 3 + [np.inf] * 3, np.float32), (t, 1))
    for i, x in enumerate(tasks):
        boxes[i, : len(x.gt_boxes)] = x.gt_boxes
        mask[i, : len(x.gt_boxes)] = True
        if x.search_volume is not None:
            polys[i] = np.asarray(pad_polygon(x.search_volume.polygon, size=nverts))
            zs[i] = x.search_volume.z
            has[i] = True
        else:
            polys[i] = np.asarray(pad_polygon(huge, size=nverts))
            zs[i] = (-1e9, 1e9)
        if x.score_region is not None:
            region[i] = x.score_region
    return TaskContext(
        label=jnp.asarray([x.label for x in tasks], jnp.int32), gt_boxes=jnp.asarray(boxes),
        gt_mask=jnp.asarray(mask), score_region=jnp.asarray(region), polygon=jnp.asarray(polys),
        z=jnp.asarray(zs), has_volume=jnp.asarray(has),
        floor_label=jnp.full((t,), vocab.floor, jnp.int32))


def align_tasks(tasks: Sequence[Task], task_ids: Sequence[str] | None, num_tasks: int) -> list[Task]:
    """Orders ``tasks`` like the worlds file; raises when the id sets differ."""
    if task_ids is None:
        if num_tasks != len(tasks):
            validate.fail("worlds.task_ids", f"ids for {num_tasks} tasks (the tasks file has {len(tasks)})",
                          "none in the worlds file")
        return list(tasks)
    by_id = {t.task_id: t for t in tasks}
    missing = [i for i in task_ids if i not in by_id]
    extra = sorted(set(by_id) - set(task_ids))
    if missing or extra or len(set(task_ids)) != len(task_ids):
        validate.fail("task_ids", "the same task ids in the tasks and worlds files",
                      f"only in worlds: {missing[:5]}, only in tasks: {extra[:5]}")
    return [by_id[i] for i in task_ids]


# -- jitted per-chunk work ---------------------------------------------------------


@trace_cache.cached(static_argnames=("grid", "losers"))
@functools.partial(jax.jit, static_argnames=("grid", "losers"))
def _placement(targets, label, gt_boxes, gt_mask, voxel, *, grid, losers=LOSER_SLOTS):
    """:class:`Placement` ``[W]`` of W worlds' target buffers ``targets: f32[W C 4]`` (each world's rows
    of its queried label first, padding after: :func:`target_rows`), ``label: i32[W]``, ``gt_boxes:
    f32[W G 6]``, ``gt_mask: bool[W G]``. The buffer is the capacity; nothing here depends on M, N or T,
    so every source and shard of a run shares one executable per (C, grid, losers)."""
    out = placement_batch(targets[:, None], label, gt_boxes, gt_mask, voxel=voxel, capacity=targets.shape[1],
                          presorted=False, grid=grid, losers=losers)
    return jax.tree_util.tree_map(lambda a: a[:, 0], out)


@trace_cache.cached(static_argnames=("object_labels",))
@functools.partial(jax.jit, static_argnames=("object_labels",))
def _presence(points, *, object_labels):
    return semantic_k.presence(points, object_labels=object_labels)


def placement_context(ctx: TaskContext, d_target: str) -> TaskContext:
    """The context the placement kernel sees: ``"instance"`` keeps only GT box 0 in ``gt_mask``."""
    if d_target == "class":
        return ctx
    keep = np.arange(ctx.gt_mask.shape[-1]) == 0   # numpy: a host context stays on the host
    return dataclasses.replace(ctx, gt_mask=ctx.gt_mask & keep)


#: Process-wide placement sizes per target capacity: ``{C: (grid, losers)}``. The placement kernel sees
#: only each world's target rows (:func:`target_rows`), so its shapes depend on the targets, not on M,
#: N or T: every block of worlds whose largest target count needs capacity C (a power of two) runs the
#: one executable of (C, grid, losers, block), with the grid and loser list C's earlier blocks grew to;
#: capacities are powers of two and the grid and the loser list only grow, so the number of
#: executables is bounded by design.
_PLACEMENT_SIZES: dict[int, tuple[tuple[int, int, int], int]] = {}
#: Process-wide grid-Chamfer voxel capacities ``{(M, P, voxel): capacity}`` (same reasoning).
_CHAMFER_CAPACITY: dict[tuple[int, int, float], int] = {}
MAX_LOSERS = 256
#: Hash-grid cells per placement slot chosen up front (larger tables cost memory traffic per world, a
#: smaller one sends wrapped voxels to the dense loser list, whose [P, losers] tests run every round).
#: 128: at capacity 512 on bench_metrics' rooms, grid (64, 64, 16) with 64 losers ran a chunk in 0.30 s
#: where 32 (grid (32, 32, 16), grown to 256 losers) took 0.54-0.72 s, same results (session 6).
CELLS_PER_SLOT = 128
#: Smallest target capacity (rows of :func:`target_rows`' buffer).
MIN_CAPACITY = 64
#: Worlds per placement call on one CPU device (:func:`placement_block`): 64 (8 x
#: :data:`~mdjax_kernels.instances.CPU_MAP_BATCH`; the kernel itself now steps one world at a time,
#: :data:`~mdjax_kernels.instances.CPU_MAP_GROUP`). 8 worlds per call was dispatch-bound: bench_metrics
#: on one device 236 -> 199 us per world (same run as 174 us before the host targets). Not re-tuned since
#: the kernel's one-world steps.
PLACEMENT_BLOCK = 8 * CPU_MAP_BATCH
#: Worlds per placement call and device when a call is split over several host devices: every call
#: waits for its slowest device, so fewer, larger calls (bench_metrics on 2 devices: blocks of 8 per
#: device ran ~20 % slower than one call per chunk on a loaded machine).
MESH_BLOCK = 64


#: Voxels per axis the hash grid covers without wrapping when its cell budget allows: a 12.8 m x 12.8 m x
#: 3.2 m room at the default 0.10 m voxel. Targets spanning more wrap onto the grid and their losing
#: voxels go to the loser list (grown on aliasing), so results never depend on it.
GRID_SPAN = (128, 128, 32)


def _grid_for(capacity: int) -> tuple[int, int, int]:
    """The hash grid of a target capacity, chosen from the capacity alone (so that every source and shard
    of a run with that capacity shares one executable): :data:`GRID_SPAN`, halved one axis at a time
    (keeping its proportions: the axis largest relative to its span first) while the grid has more than
    ``CELLS_PER_SLOT · capacity`` cells (at least :data:`DEFAULT_GRID`'s)."""
    g = list(GRID_SPAN)
    while g[0] * g[1] * g[2] > max(CELLS_PER_SLOT * capacity, int(np.prod(DEFAULT_GRID))) and max(g) > 2:
        g[int(np.argmax(np.array(g) / np.array(GRID_SPAN)))] //= 2
    return tuple(g)


def _sorted_bound(col, value, *, right: bool) -> np.ndarray:
    """i64[W]: ``np.searchsorted(col[w], value[w], "right" if right else "left")`` for every row of the
    row-sorted ``col: f[W M]`` at once (one vectorised bisection, ~log2(M) passes over W rows)."""
    w, m = col.shape
    rows = np.arange(w)
    lo, hi = np.zeros(w, np.int64), np.full(w, m, np.int64)
    while True:
        open_ = lo < hi
        if not open_.any():
            return lo
        mid = (lo + hi) >> 1
        c = col[rows, np.minimum(mid, m - 1)]
        go = open_ & ((c <= value) if right else (c < value))
        lo = np.where(go, mid + 1, lo)
        hi = np.where(open_ & ~go, mid, hi)


def _target_slices(flat, label, n: int, presorted: bool):
    """``(lo, count, mask)`` of the worlds ``flat: f32[W M 4]`` (``W = T·n``, task ``w // n``): each world's
    first target row and target count when presorted (``mask`` None), else the target mask (``lo`` None)."""
    lab = np.repeat(np.asarray(label).astype(flat.dtype), n)                      # [W]
    if presorted:
        col = flat[..., 3]
        lo = _sorted_bound(col, lab, right=False)
        return lo, _sorted_bound(col, lab, right=True) - lo, None
    mask = flat[..., 3] == lab[:, None]
    return None, mask.sum(axis=1), mask


def _target_capacity(count, capacity: int = MIN_CAPACITY) -> int:
    """The rows of :func:`target_rows`' buffer for these target counts: a power of two >= ``capacity``."""
    return _pow2(max(int(np.max(count, initial=0)), 1), capacity)


def _fill_rows(out, flat, ids, lo, count, mask) -> None:
    """Writes the target rows of the worlds ``ids`` (rows of ``flat``; -1: an empty padding world) into
    ``out: f32[len(ids) C 4]`` (pre-filled with padding), slot k holding the k-th target row; ``lo`` /
    ``mask`` as :func:`_target_slices` gives them."""
    real = np.flatnonzero(ids >= 0)
    if lo is not None:
        for j in real[count[ids[real]] > 0]:
            w = ids[j]
            out[j, : count[w]] = flat[w, lo[w]: lo[w] + count[w]]
        return
    j_idx, m_idx = np.nonzero(mask[ids[real]])            # world-major, rows ascending within a world
    c = count[ids[real]]
    slot = np.arange(len(j_idx)) - np.repeat(np.cumsum(c) - c, c)
    out[real[j_idx], slot] = flat[ids[real][j_idx], m_idx]


def _empty_rows(num: int, size: int) -> np.ndarray:
    out = np.zeros((num, size, 4), np.float32)
    out[..., 3] = PAD_LABEL
    return out


def target_rows(points, label, *, capacity: int = MIN_CAPACITY, presorted: bool = False):
    """Host: each world's rows of its task's queried label, in row order, at the front of a fixed buffer.

    Args:
      points: f32[T N M 4] worlds (labels integral, as :func:`mdjax.validate.as_points` checks).
      label: i32[T] queried label per task.
      capacity: the least number of rows C of the buffer; C is the smallest power of two that is at
        least this and holds every world's count.
      presorted: each world's rows are sorted by label: its targets are one slice, found by two binary
        searches instead of a pass over its M labels.

    Returns:
      ``(targets f32[T N C 4], count i64[T N])``; rows past a world's count are padding (label -1, xyz 0).

    The placement (:func:`mdjax_kernels.instances.placement`) reads nothing of a world but these rows, and
    compacts them in this order (slot k holds the k-th target row), so on ``targets`` it computes exactly
    what it computes on ``points``, with work and shapes that depend on the targets only.
    """
    pts = np.asarray(points)
    t, n, m = pts.shape[:3]
    flat = pts.reshape(t * n, m, 4)
    lo, count, mask = _target_slices(flat, label, n, presorted)
    size = _target_capacity(count, capacity)
    out = _empty_rows(t * n, size)
    _fill_rows(out, flat, np.arange(t * n), lo, count, mask)
    return out.reshape(t, n, size, 4), count.reshape(t, n)


def sizes_of(capacity: int) -> tuple[tuple[int, int, int], int]:
    """``(grid, losers)`` of a target capacity: :func:`_grid_for`'s and :data:`LOSER_SLOTS`, or the grown
    ones if an earlier block of this process grew them (:data:`_PLACEMENT_SIZES`)."""
    return _PLACEMENT_SIZES.setdefault(capacity, (_grid_for(capacity), LOSER_SLOTS))


def _grow_sizes(capacity: int, extent) -> None:
    """After an aliased block at ``capacity`` (voxel ``extent`` per axis): its loser list doubled, or once
    that is full its hash grid widened along the axes the targets outspan (:data:`_PLACEMENT_SIZES`)."""
    grid, losers = sizes_of(capacity)
    if int(np.max(extent)) > 1021:
        validate.fail("worlds", "target points spanning at most 1021 instance voxels per axis",
                      f"{int(np.max(extent))} voxels")
    if losers < min(MAX_LOSERS, capacity):
        losers *= 2
    else:
        grid = tuple(min(2 * g, 1 << int(math.ceil(math.log2(max(int(e), 1))))) if e > g else g
                     for g, e in zip(grid, extent))
    _PLACEMENT_SIZES[capacity] = (grid, losers)


#: Values of :class:`_Buffers`' ``backend``: ``"auto"`` places on the host with the compiled twin
#: (:mod:`mdjax_kernels.instances_numba`) on the CPU backend when numba is installed, else with the
#: jitted kernel (:func:`_placement`); ``"jax"`` always the kernel, ``"numba"`` always the twin.
PLACEMENT_BACKENDS = TWIN_BACKENDS
#: The backend of a :class:`_Buffers` made without one (what :func:`per_sample_statistics` uses).
PLACEMENT_BACKEND = "auto"


def _placement_twin(backend: str):
    """The numba twin's module when ``backend`` resolves to it, else None (a ValueError names a bad value)."""
    return host_twin(backend, module="instances_numba")


def _twin_block(twin, args, voxel, *, grid, losers) -> Placement:
    """:func:`_placement` of one block (``args``: its rows, labels, GT boxes and mask) by the host twin, with
    the kernel's hash grid and loser slots (they decide the labels that order exact ties, and
    ``aliased``): numpy :class:`Placement` ``[W]``, the kernel's bits."""
    rows, label, gt_boxes, gt_mask = (np.asarray(a) for a in args)
    return Placement(*twin.placement_block(rows, label, gt_boxes, gt_mask, np.float32(np.asarray(voxel)),
                                           grid=grid, losers=losers))


class _Buffers:
    """Host-side placement sizes and the blocked placement of :meth:`placement`. The worlds of a call are
    sorted by target count and cut into blocks (:func:`placement_block`); each block gets the smallest
    power-of-two capacity (at least :data:`MIN_CAPACITY`) that holds its largest count, so a block of small
    targets is not padded to the chunk's largest one. Per capacity the hash grid (:func:`_grid_for`) and
    the loser list are kept process-wide (:data:`_PLACEMENT_SIZES`), the list and then the grid grown only
    when a block reports aliasing; capacities are powers of two and the sizes only grow, so the number
    of executables stays bounded. The results do not depend on any of these sizes (tested bit for bit
    against one capacity for all worlds).

    ``backend`` (:data:`PLACEMENT_BACKENDS`; None: :data:`PLACEMENT_BACKEND`): on the CPU backend the
    blocks are placed by the compiled host twin (:mod:`mdjax_kernels.instances_numba`), the same bits
    as the kernel (``tests/test_instances_numba.py``); the jitted kernel with ``"jax"`` and on
    accelerators."""

    def __init__(self, backend: str | None = None):
        self.backend = PLACEMENT_BACKEND if backend is None else backend
        _placement_twin(self.backend)    # a bad value fails here
        self.used: dict[int, int] = {}   # capacity -> blocks run with it (the last call), either backend

    def placement(self, points, ctx, voxel, presorted, mesh=None):
        """The chunk's :class:`Placement` (numpy, leading axes ``[T N]``) of ``points: f32[T N M 4]``: each
        world's target rows are taken out on the host (as :func:`target_rows` does), the worlds sorted by
        target count (the padding to a whole number of blocks first) and placed in blocks
        (:func:`placement_block`; with ``mesh``, each block split over its devices), each block at its own
        capacity. A block without any target row is not run: its result is :func:`empty_placement`'s, the
        kernel's for it. With the compiled host twin (:attr:`backend`, :func:`_placement_twin`) each block
        is placed on the host instead, with or without ``mesh`` (one process: the mesh only splits the
        XLA work), at the same capacity and sizes, reporting the same aliasing (so ``used`` counts the
        same blocks and :data:`_PLACEMENT_SIZES` grows as with the kernel)."""
        pts = np.asarray(points)
        t, n, m = pts.shape[:3]
        w = t * n
        flat = pts.reshape(w, m, 4)
        lo, count, mask = _target_slices(flat, np.asarray(ctx.label), n, presorted)
        block = placement_block(w, devices.num_devices(mesh))
        total = int(math.ceil(w / block) * block)
        order = np.concatenate([np.full(total - w, -1), np.argsort(count, kind="stable")])

        def worlds(a):  # per-world rows in block order (a padding world: zeros, no box)
            a = np.repeat(np.asarray(a), n, axis=0)
            return np.where((order >= 0).reshape((-1,) + (1,) * (a.ndim - 1)), a[np.maximum(order, 0)],
                            np.zeros((), a.dtype))

        lab, boxes, gmask = worlds(ctx.label), worlds(ctx.gt_boxes), worlds(ctx.gt_mask)
        parts = list(empty_placement(total))
        self.used = {}
        twin = _placement_twin(self.backend)
        for b in range(0, total, block):
            ids = order[b:b + block]
            counts = count[ids[ids >= 0]]
            if not counts.any():
                continue
            cap = _target_capacity(counts)
            rows = _empty_rows(block, cap)
            _fill_rows(rows, flat, ids, lo, count, mask)
            args = (rows, lab[b:b + block], boxes[b:b + block], gmask[b:b + block])
            if twin is None:
                args = devices.put(args, mesh)
            while True:
                grid, losers = sizes_of(cap)
                if twin is not None:
                    out = _twin_block(twin, args, voxel, grid=grid, losers=losers)
                else:
                    out = devices.over_tasks(_placement, mesh, args, (voxel,), grid=grid, losers=losers)
                if not np.asarray(out.aliased).any():
                    break
                _grow_sizes(cap, np.asarray(out.extent).reshape(-1, 3).max(axis=0))
            self.used[cap] = self.used.get(cap, 0) + 1
            for k, a in enumerate(out):
                parts[k][b:b + block] = np.asarray(a)
        keep = order >= 0
        inv = np.empty(w, np.int64)
        inv[order[keep]] = np.flatnonzero(keep)
        return Placement(*(p[inv].reshape((t, n) + p.shape[1:]) for p in parts))


def placement_block(num_worlds: int, num_devices: int = 1) -> int:
    """Worlds per :func:`_placement` call for a chunk of ``num_worlds``: on one CPU device
    :data:`PLACEMENT_BLOCK` (64 worlds: one
    block size for every chunk is one executable per capacity), :data:`MESH_BLOCK` per device on several,
    or the next power of two (a multiple of the device count) when the chunk has fewer worlds; elsewhere
    every world at once (the next power of two)."""
    block = _pow2(num_worlds, 1)
    if jax.default_backend() == "cpu":
        block = min(block, PLACEMENT_BLOCK if num_devices == 1 else MESH_BLOCK * num_devices)
    return int(math.ceil(block / num_devices) * num_devices)


def empty_placement(num_worlds: int) -> Placement:
    """The kernel's :class:`Placement` ``[W]`` for worlds without a target point (numpy): d = inf, centre
    NaN, nothing detected, no instance, count 0, extent 1 voxel per axis, not aliased."""
    return Placement(np.full(num_worlds, np.inf, np.float32), np.full((num_worlds, 3), np.nan, np.float32),
                     np.zeros(num_worlds, bool), np.zeros(num_worlds, np.int32), np.zeros(num_worlds, np.int32),
                     np.ones((num_worlds, 3), np.int32), np.zeros(num_worlds, bool))


@trace_cache.cached(static_argnames=("mode", "capacity", "form"))
@functools.partial(jax.jit, static_argnames=("mode", "capacity", "form"))
def _chamfer_chunk(pts, gt, region, voxel, *, mode, capacity, form):
    """``(f32[T N], bool[T])``: per-sample Chamfer and a per-task copy of the overflow flag (so that
    every output has the task axis first, as :func:`mdjax.devices.over_tasks` needs)."""
    cd, over = chamfer_k.chamfer_tasks(pts, gt, region, voxel, mode=mode, capacity=capacity, form=form)
    return cd, jnp.broadcast_to(over, pts.shape[:1])


def chamfer_chunk(pts, gt, region, cfg: "GenConfig", mesh=None):
    """Per-sample Chamfer ``f32[T N]`` of one chunk, as ``eval gen`` computes it.

    Args:
      pts: f32[T N M 4] worlds; gt: f32[T P 4] GT clouds; region: f32[T 6] score regions
        (each placed by :func:`mdjax.devices.put` when ``mesh`` is given).
      cfg: :class:`GenConfig` (``chamfer``, ``chamfer_voxel``, ``chamfer_form``).
      mesh: the task axis is split over its devices (T a multiple of its size).

    In grid mode the voxel capacity is reused across chunks and calls (counted only the first time
    and after an overflow).
    """
    voxel = jnp.float32(cfg.chamfer_voxel)
    if cfg.chamfer != "grid":
        return devices.over_tasks(_chamfer_chunk, mesh, (pts, gt, region), (voxel,), mode=cfg.chamfer,
                                  capacity=None, form=cfg.chamfer_form)[0]
    key = (int(pts.shape[-2]), int(gt.shape[-2]), float(cfg.chamfer_voxel))
    cap = _CHAMFER_CAPACITY.get(key)
    for _ in range(3):
        if cap is None:
            cap = chamfer_k.grid_capacity(pts, gt, region=region, voxel=cfg.chamfer_voxel)
        cd, overflow = devices.over_tasks(_chamfer_chunk, mesh, (pts, gt, region), (voxel,), mode="grid",
                                          capacity=int(cap), form=cfg.chamfer_form)
        if not bool(jnp.any(overflow)):
            _CHAMFER_CAPACITY[key] = int(cap)
            return cd
        old, cap = cap, None
        cap = max(chamfer_k.grid_capacity(pts, gt, region=region, voxel=cfg.chamfer_voxel), old)
    raise RuntimeError(f"grid Chamfer: voxel capacity {cap} still overflows")


def presence_chunk(pts, object_labels: tuple, mesh=None):
    """bool[T N L]: which object classes each world of the chunk holds (task axis split over ``mesh``)."""
    return devices.over_tasks(_presence, mesh, (pts,), object_labels=object_labels)


def metrics_chunk(pts, ctx: TaskContext, metrics: tuple, mesh=None) -> dict:
    """The registered metrics' statistics of one chunk (:func:`mdjax.registry.metric_values`), task axis
    split over ``mesh``."""
    return devices.over_tasks(metric_values, mesh, (pts, ctx), metrics=metrics)


def balanced_chunk(num: int, size: int, multiple: int = 1) -> int:
    """The chunk size, at most ``size`` and a multiple of ``multiple``, for which ``num`` tasks in
    equal padded chunks waste the fewest padded tasks, with at most one chunk more than the fewest
    (ties: fewer chunks)."""
    if num <= 0:
        return size
    best = None
    first = math.ceil(num / size)
    for chunks in (first, first + 1):  # one chunk more at most
        c = int(math.ceil(num / (chunks * multiple)) * multiple)
        if c > size:
            continue
        waste = math.ceil(num / c) * c - num
        if best is None or waste < best[0]:
            best = (waste, c)
    return size if best is None else best[1]


def _chunks(num: int, size: int):
    for lo in range(0, num, size):
        yield lo, min(lo + size, num)


def _pad_index(lo: int, hi: int, size: int) -> np.ndarray:
    idx = np.arange(lo, hi)
    return np.concatenate([idx, np.full(size - len(idx), hi - 1)]) if len(idx) < size else idx


def _gt_cloud_array(tasks: Sequence[Task], vocab: Vocabulary, size: int | None = None) -> np.ndarray:
    """``f32[T P 4]`` GT clouds padded to a shared bucketed size, at least ``size`` (all padding
    for tasks without)."""
    sizes = [t.gt_points.shape[0] for t in tasks if t.gt_points is not None]
    p = bucket_size(max(sizes)) if sizes else 1
    p = max(p, int(size or 0))
    out = np.zeros((len(tasks), p, 4), np.float32)
    out[..., 3] = vocab.pad
    for i, t in enumerate(tasks):
        if t.gt_points is not None:
            out[i, : t.gt_points.shape[0]] = t.gt_points
    return out


# -- the evaluation -----------------------------------------------------------------


def per_sample_statistics(tasks: Sequence[Task], worlds: Worlds, cfg: GenConfig, metrics: tuple[Metric, ...], *,
                          checkpoint_dir=None, progress: bool = True, mesh=None, presorted: bool = False,
                          gt_size: int | None = None) -> dict:
    """Runs the per-chunk kernels; returns numpy arrays with leading axes ``[T N]``.

    ``gt_size`` pads the GT clouds to at least that many rows (callers that evaluate
    many shards keep one shape, so one compile); with it every chunk, the last
    one included, is padded to the full chunk size (the padding repeats a
    task; its rows are dropped), so every shard of a run has the same shapes.
    """
    from tqdm.auto import tqdm

    # host copies: each chunk is gathered here and placed once (a gather of a device array compiled
    # one small program per shape and leaf)
    points_all = np.asarray(worlds.points)
    t_total, n = points_all.shape[0], points_all.shape[1]
    vocab = worlds.vocab
    ctx_all = jax.tree_util.tree_map(np.asarray, task_context(tasks, vocab))
    gt_all = _gt_cloud_array(tasks, vocab, gt_size) if cfg.chamfer != "none" else None
    object_labels = vocab.object_labels
    size = cfg.task_batch
    ndev = devices.num_devices(mesh)
    size = int(math.ceil(size / ndev) * ndev)
    # the memory a chunk needs, estimated before it runs: a smaller chunk when it would not fit
    from mdjax.resources import fit_gen_chunk

    fitted = fit_gen_chunk(size, n, points_all.shape[2], 0 if gt_all is None else gt_all.shape[1], multiple=ndev)
    if fitted < size:
        print(f"eval gen: chunks of {fitted} tasks instead of {size} (estimated memory)", file=sys.stderr)
        size = fitted
    if mesh is None:  # both cores on CPU: the task axis over one host device per core (mdjax.devices),
        mesh = devices.task_mesh()  # when the chunk splits evenly over them (else one device: as asked)
        if mesh is not None and size % devices.num_devices(mesh):
            mesh = None
        ndev = devices.num_devices(mesh)
    state = {
        "d": np.full((t_total, n), np.inf, np.float32),
        "centre": np.full((t_total, n, 3), np.nan, np.float32),
        "detected": np.zeros((t_total, n), bool),
        "num_instances": np.zeros((t_total, n), np.int32),
        "presence": np.zeros((t_total, n, len(object_labels)), bool),
        "chamfer": np.full((t_total, n), np.nan, np.float32),
        **{f"metric/{m.name}": np.zeros((t_total, n) if m.level == "world" else (t_total,), np.float32)
           for m in metrics},
    }
    start_task = 0
    ckpt = None
    if checkpoint_dir is not None:
        from mdjax.checkpoint import ChunkCheckpoint, gen_fingerprint

        fp = gen_fingerprint(tasks, points_all, cfg, metrics, vocab=vocab, gt_size=gt_size, presorted=presorted)
        ckpt = ChunkCheckpoint(checkpoint_dir, fp, field="checkpoint_dir (--checkpoint)")
        restored = ckpt.restore(state)
        if restored is not None:
            start_task, state = restored  # orbax step = tasks done (independent of the chunk size)
            print(f"resuming from checkpoint {ckpt.dir}: {start_task} tasks done", file=sys.stderr)
    buffers = _Buffers()
    fixed = gt_size is not None
    if not fixed:  # balanced chunks, all of one size: the last chunk is no smaller shape (no second compile)
        size = balanced_chunk(t_total - start_task, size, ndev)
    chunks = [(start_task + lo, start_task + hi) for lo, hi in _chunks(t_total - start_task, size)]
    voxel = jnp.float32(cfg.voxel)
    bar = tqdm(total=len(chunks), desc="eval gen", unit="chunk", disable=not progress, leave=False)
    # Chamfer reads only the worlds and the GT clouds: each chunk's is started first, on a side
    # thread, so its compile (eval gen's largest, ~3 s) runs beside the placement's on the other core
    # (compiles release the GIL); the same programs on the same inputs, so the same numbers
    side = ThreadPoolExecutor(1, thread_name_prefix="mdjax-chamfer") if gt_all is not None else None
    try:
        for lo, hi in chunks:
            _chunk_statistics(lo, hi, size, points_all, ctx_all, gt_all, buffers, cfg, metrics, object_labels,
                              voxel, presorted, mesh, side, state)
            if ckpt is not None:
                ckpt.save(hi, state)
            bar.update(1)
    finally:
        if side is not None:
            side.shutdown(wait=True, cancel_futures=True)
    bar.close()
    state["_chunks_run"] = len(chunks)
    state["_devices"] = ndev
    if ckpt is not None:
        ckpt.close()
    return state


def _chunk_statistics(lo, hi, size, points_all, ctx_all, gt_all, buffers, cfg, metrics, object_labels, voxel,
                      presorted, mesh, side, state) -> None:
    """Tasks ``lo:hi`` of :func:`per_sample_statistics` (padded to ``size`` tasks), into ``state``."""
    # every chunk has the full size (the padding repeats the last task; its rows are dropped)
    idx = _pad_index(lo, hi, size)
    pts_host = points_all[idx]
    pts = devices.put(pts_host, mesh)
    ctx_host = jax.tree_util.tree_map(lambda a: a[idx], ctx_all)
    ctx = devices.put(ctx_host, mesh)
    k = hi - lo
    cham = None
    if gt_all is not None:
        gt = devices.put(gt_all[idx], mesh)
        cham = side.submit(_chamfer_host, pts, gt, ctx.score_region, cfg, mesh)
    pl = buffers.placement(pts_host, placement_context(ctx_host, cfg.d_target), voxel, presorted, mesh)
    state["d"][lo:hi] = np.asarray(pl.d)[:k]
    # the energy's sample centre: the component nearest box 0, the box whose centre is the GT centre
    pl0 = pl if cfg.d_target == "instance" else buffers.placement(
        pts_host, placement_context(ctx_host, "instance"), voxel, presorted, mesh)
    state["centre"][lo:hi] = np.asarray(pl0.centre)[:k]
    state["detected"][lo:hi] = np.asarray(pl.detected)[:k]
    state["num_instances"][lo:hi] = np.asarray(pl.num_instances)[:k]
    state["presence"][lo:hi] = np.asarray(presence_chunk(pts, object_labels, mesh))[:k]
    if metrics:
        vals = metrics_chunk(pts, ctx, metrics, mesh)
        for m in metrics:
            state[f"metric/{m.name}"][lo:hi] = np.asarray(vals[m.name])[:k]
    if cham is not None:
        state["chamfer"][lo:hi] = cham.result()[:k]


def _chamfer_host(pts, gt, region, cfg, mesh) -> np.ndarray:
    return np.asarray(chamfer_chunk(pts, gt, region, cfg, mesh))


@trace_cache.cached(static_argnames=())
@functools.partial(jax.jit, static_argnames=())
def _summaries(d, centre, detected, target, ks, taus):
    mopr_t, bopr_t = opr_k.opr_per_task(d, ks, taus)
    energy = jax.vmap(energy_k.placement_energy)(centre, detected, target)
    energy_k_ = jax.vmap(energy_k.placement_energy_budget, in_axes=(0, 0, 0, None))(centre, detected, target, ks)
    fair = jax.vmap(functools.partial(energy_k.placement_energy, estimator="fair"))(centre, detected, target)
    fair_k = jax.vmap(functools.partial(energy_k.placement_energy_budget, estimator="fair"),
                      in_axes=(0, 0, 0, None))(centre, detected, target, ks)
    best = opr_k.best_distance(d, ks)
    return mopr_t, bopr_t, energy, energy_k_, best, fair, fair_k


from mdjax.formats import finite_or_none as _num  # noqa: E402  (JSON number or None for NaN/inf)


def _nanmean(x) -> float:
    x = np.asarray(x, np.float64)
    ok = np.isfinite(x)
    return float(x[ok].mean()) if ok.any() else math.nan


def task_clusters(tasks: Sequence[Task], field: str = "context") -> tuple[list[str], str]:
    """Cluster label per task from a task field, and the field actually used.

    Tasks whose field is None are their own cluster; when no task has the
    field (or ``field == "task"``) every task is its own cluster (``"task"``).
    """
    if field == "task":
        return [f"task:{t.task_id}" for t in tasks], "task"
    vals = [getattr(t, field, None) for t in tasks]
    if all(v is None for v in vals):
        return [f"task:{t.task_id}" for t in tasks], "task"
    return [f"task:{t.task_id}" if v is None else f"{field}:{v}" for t, v in zip(tasks, vals)], field


def _mc_none(reason: str) -> dict:
    return {"value": None, "lo": None, "hi": None, "covers": "mc_worlds", "undefined": reason}


def _mc_json(est: bounds.Estimate, what: str) -> dict:
    out = est.to_json()
    out["covers"] = "mc_worlds"
    out["what"] = what
    return out


def _mc_mean(mean: np.ndarray, n: int, cfg: GenConfig, what: str):
    """Hoeffding interval(s) on a mean of ``n`` independent [0, 1] variables (tasks fixed)."""
    m = np.clip(np.asarray(mean, np.float64), 0.0, 1.0)
    lo, hi = bounds.hoeffding_interval(m, n, cfg.delta)
    lo, hi = np.asarray(lo), np.asarray(hi)
    return {"lo": lo.tolist(), "hi": hi.tolist(), "n": np.asarray(n).tolist(), "method": "hoeffding", "delta": cfg.delta,
            "covers": "mc_worlds", "what": what}


class _TaskIntervals:
    """Between-task intervals for one report: shared cluster labels, resample count and seed."""

    def __init__(self, tasks, cfg: GenConfig):
        self.labels, self.field = task_clusters(tasks, cfg.cluster)
        self.cfg = cfg

    def __call__(self, values=None, *, statistic=None, num_tasks=None, labels=None):
        out = bounds.cluster_bootstrap(values, labels if labels is not None else self.labels, statistic=statistic,
                                       num_tasks=num_tasks, delta=self.cfg.delta,
                                       num_resamples=self.cfg.num_resamples, seed=self.cfg.bootstrap_seed)
        out["cluster_field"] = self.field
        return out


def _stopping(x: np.ndarray, cfg: GenConfig) -> tuple[list[dict], dict]:
    """Per task: the anytime CS on ``x: [T N]`` and where ``width <= stop_width`` stops."""
    lo, hi = bounds.betting_cs(np.clip(x, 0.0, 1.0).astype(np.float64), cfg.delta)
    n_stop, l_s, h_s = bounds.stopping_time(lo, hi, cfg.stop_width)
    per = [{"eps": cfg.stop_width, "n_stop": int(ns) if ns > 0 else None, "stopped": bool(ns > 0),
            "lo": _num(a), "hi": _num(b), "n_max": int(x.shape[1]),
            "covers": "mc_worlds_anytime"} for ns, a, b in zip(n_stop, l_s, h_s)]
    done = n_stop[n_stop > 0]
    agg = {"eps": cfg.stop_width, "method": "betting_cs (Waudby-Smith & Ramdas 2023, hedged capital)",
           "delta": cfg.delta, "covers": "mc_worlds_anytime (per task: valid at every N, so the data-dependent "
                                         "stop is valid; not simultaneous over tasks)",
           "num_tasks": int(x.shape[0]), "num_stopped": int(done.size),
           "median_n_stop": _num(np.median(done)) if done.size else None,
           "max_n_stop": int(done.max()) if done.size else None}
    return per, agg


def summarise(tasks: Sequence[Task], stats: dict, cfg: GenConfig, metrics: tuple[Metric, ...],
              vocab: Vocabulary = DEFAULT_VOCAB) -> dict:
    """Turns per-sample statistics into the JSON report (see the CLI docstring)."""
    t_total, n = stats["d"].shape
    ks = jnp.asarray(cfg.ks, jnp.int32)
    taus = jnp.asarray(cfg.taus, jnp.float32)
    target = np.stack([0.5 * (t.gt_boxes[0, :3] + t.gt_boxes[0, 3:]) for t in tasks]).astype(np.float32)
    mopr_t, bopr_t, energy, energy_by_k, best, fair, fair_by_k = (np.asarray(a) for a in _summaries(
        jnp.asarray(stats["d"]), jnp.asarray(stats["centre"]), jnp.asarray(stats["detected"]),
        jnp.asarray(target), ks, taus))
    det = stats["detected"]
    if cfg.deterministic and n > 1 and not (np.all(det == det[:, :1]) and np.all(
            (stats["d"] == stats["d"][:, :1]) | (np.isinf(stats["d"]) & np.isinf(stats["d"][:, :1])))):
        validate.fail("deterministic", "identical copies of one world per task (a one-hypothesis baseline)",
                      "worlds that differ along the sample axis")
    p_det_t = det.mean(axis=1)
    mc = not cfg.deterministic
    if cfg.deterministic:   # one hypothesis: the U-statistic needs two independent samples
        fair = np.full_like(fair, np.nan)
        fair_by_k = np.full_like(fair_by_k, np.nan)
    no_mc = "deterministic worlds (one hypothesis): no Monte-Carlo error"
    ti = _TaskIntervals(tasks, cfg)
    det_est = (bounds.interval(det.sum(axis=1).astype(int), n, method=cfg.interval, delta=cfg.delta)
               if mc else None)
    fam_est = (bounds.interval(det.sum(axis=1).astype(int), n, method=cfg.interval, delta=cfg.delta,
                               num_hypotheses=t_total) if mc and cfg.family == "bonferroni" else None)
    cd = stats["chamfer"]
    cd_ok = np.isfinite(cd)
    cd_mean = np.where(cd_ok.any(1), np.nansum(np.where(cd_ok, cd, 0), 1) / np.maximum(cd_ok.sum(1), 1), np.nan)
    cd_min = np.where(cd_ok.any(1), np.min(np.where(cd_ok, cd, np.inf), axis=1), np.nan)
    families = {}
    if mc:
        families["per_task_p_det"] = bounds.family("per-task p_det intervals (one per task)", t_total,
                                                   delta=cfg.delta, method=cfg.family)
        agg_det = _mc_json(bounds.interval(int(det.sum()), int(det.size), method=cfg.interval, delta=cfg.delta),
                           "p_det over all T*N worlds, tasks fixed")
    else:
        agg_det = _mc_none(no_mc)
    ks_l = list(cfg.ks)
    intervals = {
        "p_det": {"value": _num(p_det_t.mean()), "mc_worlds": agg_det, "tasks": ti(p_det_t)},
        "mOPR": {"value": mopr_t.mean(0).tolist(),
                 "mc_worlds": _mc_mean(mopr_t.mean(0), t_total * np.asarray(ks_l)[:, None],
                                       cfg, "mean of T*K hit indicators") if mc else _mc_none(no_mc),
                 "tasks": ti(mopr_t)},
        "bOPR": {"value": bopr_t.mean(0).tolist(),
                 "mc_worlds": _mc_mean(bopr_t.mean(0), t_total, cfg, "mean of T best-of-K indicators")
                 if mc else _mc_none(no_mc),
                 "tasks": ti(bopr_t)},
        "energy": {"value": _num(_nanmean(energy)), "estimator": "nrg (V-statistic, paper)",
                   "mc_worlds": _mc_none("unbounded metric: no Monte-Carlo interval"), "tasks": ti(energy)},
        "energy_fair": {"value": _num(_nanmean(fair)), "estimator": "fair (U-statistic, unbiased)",
                        "mc_worlds": _mc_none("unbounded metric: no Monte-Carlo interval"), "tasks": ti(fair)},
    }
    if cfg.chamfer != "none":
        for name, vals in (("chamfer", cd_mean), ("chamfer_min", cd_min)):
            intervals[name] = {"value": _num(_nanmean(vals)),
                               "mc_worlds": _mc_none("unbounded metric: no Monte-Carlo interval"),
                               "tasks": ti(vals)}

    aggregate = {
        "num_tasks": t_total, "num_samples": n,
        "p_det": _num(p_det_t.mean()), "p_det_interval": agg_det,
        "mOPR": mopr_t.mean(0).tolist(), "bOPR": bopr_t.mean(0).tolist(),
        "energy": _num(_nanmean(energy)),
        "energy_by_K": [_num(_nanmean(energy_by_k[:, j])) for j in range(len(cfg.ks))],
        "energy_fair": _num(_nanmean(fair)),
        "energy_fair_by_K": [_num(_nanmean(fair_by_k[:, j])) for j in range(len(cfg.ks))],
        "energy_note": ENERGY_NOTE,
        # median over tasks with undetected tasks at +inf (None when more than half are undetected)
        "best_distance_by_K": [_num(np.median(best[:, j])) for j in range(len(cfg.ks))],
        "chamfer": _num(_nanmean(cd_mean)) if cfg.chamfer != "none" else None,
        "chamfer_min": _num(_nanmean(cd_min)) if cfg.chamfer != "none" else None,
        "chamfer_mode": cfg.chamfer,
        "chamfer_error_bound": (float(chamfer_k.grid_bound(cfg.chamfer_voxel)) if cfg.chamfer == "grid"
                                else None),
    }
    # semantic KL: model = per-sample presence rates, GT = presence in the GT cloud (when given)
    sem, sem_stat = _semantic(tasks, stats["presence"], cfg, vocab)
    aggregate.update(sem)
    if sem_stat is not None:
        intervals["D_sem"] = {"value": sem["D_sem"], "mc_worlds": _mc_none("no Monte-Carlo interval for D_sem"),
                              "tasks": ti(statistic=sem_stat, num_tasks=t_total)}
    # first-hit coverage over tasks with a search volume
    hit_key = "metric/joint_hit"
    vol = np.array([t.search_volume is not None for t in tasks])
    if hit_key in stats and vol.any():
        hits = stats[hit_key][vol] > 0.5
        cov = _coverage_jit(jnp.asarray(hits), ks)   # the estimator's jitted kernel (one compile cache)
        aggregate["coverage"] = {"num_tasks": int(vol.sum()), "C_K": np.asarray(cov.coverage).tolist(),
                                 "median_first": _num(cov.median_first), "p90_first": _num(cov.p90_first),
                                 "mean_hits": _num(cov.mean_hits), "num_with_hit": int(cov.num_with_hit)}
        hit_by = (np.cumsum(hits, axis=1) > 0)[:, np.asarray(ks_l) - 1].astype(np.float64)   # [T' K]
        intervals["coverage_C_K"] = {
            "value": np.asarray(cov.coverage).tolist(),
            "mc_worlds": _mc_mean(hit_by.mean(0), int(vol.sum()), cfg, "mean of T first-hit-by-K indicators")
            if mc else _mc_none(no_mc),
            "tasks": ti(hit_by, labels=[l for l, v in zip(ti.labels, vol) if v])}
    else:
        aggregate["coverage"] = None
    metric_json = {}
    task_metrics = [dict() for _ in tasks]
    for m in metrics:
        key = f"metric/{m.name}"
        need_vol = "search_volume" in m.requires
        rows = vol if need_vol else np.ones(t_total, bool)
        if not rows.any():
            metric_json[m.name] = None
            continue
        vals = stats[key]
        if m.level == "world":
            per_task = _reduce_np(vals, m.reduction)
            by_k = np.stack([_reduce_np(vals[:, :k], m.reduction) for k in cfg.ks], axis=1)
        else:
            per_task, by_k = vals, None
        entry = {"value": _num(per_task[rows].mean()), "direction": m.direction, "doc": m.doc,
                 "by_K": None if by_k is None else [_num(v) for v in by_k[rows].mean(0)]}
        ests = fams = None
        if m.indicator:
            entry["interval"] = (_mc_json(bounds.interval(int(vals[rows].sum()), int(vals[rows].size),
                                                          method=cfg.interval, delta=cfg.delta),
                                          f"{m.name} over all worlds of the scored tasks, tasks fixed")
                                 if mc else _mc_none(no_mc))
            if mc:
                ests = bounds.interval(vals.sum(axis=1).astype(int), n, method=cfg.interval, delta=cfg.delta)
                if cfg.family == "bonferroni":
                    fams = bounds.interval(vals.sum(axis=1).astype(int), n, method=cfg.interval, delta=cfg.delta,
                                           num_hypotheses=int(rows.sum()))
                families[f"per_task_{m.name}"] = bounds.family(f"per-task {m.name} intervals", int(rows.sum()),
                                                               delta=cfg.delta, method=cfg.family)
        entry["task_interval"] = ti(per_task[rows], labels=[l for l, r in zip(ti.labels, rows) if r])
        intervals[f"metric/{m.name}"] = {"value": entry["value"], "mc_worlds": entry.get("interval"),
                                         "tasks": entry["task_interval"]}
        metric_json[m.name] = entry
        for i in range(t_total):
            if rows[i]:
                te = {"value": _num(per_task[i])}
                if m.indicator:
                    te["interval"] = ests[i].to_json() | {"covers": "mc_worlds"} if ests is not None else None
                    te["interval_family"] = (fams[i].to_json() | {"covers": "family_wise"}
                                             if fams is not None else None)
                task_metrics[i][m.name] = te
            else:
                task_metrics[i][m.name] = None
    aggregate["metrics"] = metric_json
    aggregate["warnings"] = []
    if mc and n > 1 and np.all(det == det[:, :1]) and np.all(stats["presence"] == stats["presence"][:, :1]) and \
            np.all((stats["d"] == stats["d"][:, :1]) | (np.isinf(stats["d"]) & np.isinf(stats["d"][:, :1]))):
        aggregate["warnings"].append(
            "every task's worlds are identical copies along the sample axis: if they are one hypothesis "
            "(a deterministic baseline), the mc_worlds intervals treat copies as independent samples; "
            "evaluate with deterministic=True (--deterministic)")
    aggregate["intervals"] = intervals
    aggregate["families"] = families
    aggregate["interval_labels"] = {
        "mc_worlds": "Monte-Carlo error of the sampled worlds, tasks fixed",
        "tasks": f"percentile bootstrap over tasks, clusters = task field {ti.field!r} "
                 f"({len(set(ti.labels))} clusters)",
        "family_wise": "simultaneous over the family (Bonferroni union bound, num_hypotheses = family size)",
        "mc_worlds_anytime": "anytime-valid confidence sequence over worlds (valid at every N)"}

    stop_per = {}
    if cfg.stop_width is not None:
        stop_agg = {}
        series = {"p_det": det.astype(np.float64)}
        for m in metrics:
            if m.indicator and m.name != "p_det":
                series[m.name] = stats[f"metric/{m.name}"]
        for name, x in series.items():
            per, agg = _stopping(x, cfg)
            stop_agg[name] = agg
            stop_per[name] = per
        aggregate["stopping"] = stop_agg
    else:
        aggregate["stopping"] = None

    per_task_json = {}
    for i, t in enumerate(tasks):
        per_task_json[t.task_id] = {
            "room": t.room, "object": t.object, "split": t.split, "cluster": ti.labels[i],
            "p_det": _num(p_det_t[i]),
            "p_det_interval": det_est[i].to_json() | {"covers": "mc_worlds"} if det_est is not None
            else _mc_none(no_mc),
            "p_det_interval_family": (fam_est[i].to_json() | {"covers": "family_wise"}
                                      if fam_est is not None else None),
            "d": [_num(v) for v in stats["d"][i]],
            "num_instances": stats["num_instances"][i].tolist(),
            "mOPR": mopr_t[i].tolist(), "bOPR": bopr_t[i].tolist(),
            "energy": _num(energy[i]), "energy_fair": _num(fair[i]),
            "chamfer": _num(cd_mean[i]) if cfg.chamfer != "none" else None,
            "chamfer_min": _num(cd_min[i]) if cfg.chamfer != "none" else None,
            "chamfer_per_sample": [_num(v) for v in cd[i]] if cfg.chamfer != "none" else None,
            "metrics": task_metrics[i],
            "joint_hit": ((stats[hit_key][i] > 0.5).tolist() if hit_key in stats and vol[i] else None),
            "stopping": {name: per[i] for name, per in stop_per.items()} if stop_per else None,
        }
    return {"K": list(cfg.ks), "tau": list(cfg.taus), "config": dataclasses.asdict(cfg),
            "aggregate": aggregate, "tasks": per_task_json}


def _average_leaves(vals):
    """Mean of numeric leaves across several JSON trees (non-numeric leaves kept when equal, else None)."""
    if all(isinstance(v, dict) for v in vals):
        return {k: _average_leaves([v.get(k) for v in vals]) for k in vals[0]}
    if all(isinstance(v, list) for v in vals) and len({len(v) for v in vals}) == 1:
        return [_average_leaves([v[i] for v in vals]) for i in range(len(vals[0]))]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return float(np.mean(vals))
    return vals[0] if all(v == vals[0] for v in vals) else None


def pool_seed_reports(tasks: Sequence[Task], stats_list: Sequence[dict], cfg: GenConfig,
                      metrics: tuple[Metric, ...], vocab: Vocabulary = DEFAULT_VOCAB) -> dict:
    """One report for several independent seeds of the same sampler (e.g. the uniform baseline).

    Values are the mean over seeds of each seed's report (the paper averages
    metrics over seeds). Intervals are computed once on the pooled draws,
    never by averaging per-seed endpoints: ``mc_worlds`` from the pooled
    indicators (p_det and indicator metrics: all T·S·N worlds; mOPR@K: T·S·K
    hits; bOPR@K and C_K: T·S best-of-K indicators), ``tasks`` from the
    cluster bootstrap of the per-task seed-averaged values. D_sem's task
    interval uses the pooled presence rates. The per-task section is seed 0's.

    Args:
      tasks: the tasks, in the statistics' order.
      stats_list: per-seed outputs of :func:`per_sample_statistics` (same T and N).
      cfg: the validated :class:`GenConfig`; metrics: the registered metrics evaluated.
    """
    if not stats_list:
        validate.fail("stats_list", "at least one seed's statistics", "none")
    shapes = {st["d"].shape for st in stats_list}
    if len(shapes) != 1:
        validate.fail("stats_list", "seeds with the same [T, N]", sorted(shapes))
    reports = [summarise(tasks, st, cfg, metrics, vocab) for st in stats_list]
    if len(reports) == 1:
        return reports[0]
    s, (t_total, n) = len(reports), stats_list[0]["d"].shape
    out = dict(reports[0])
    agg = _average_leaves([r["aggregate"] for r in reports])
    ti = _TaskIntervals(tasks, cfg)
    ids = [t.task_id for t in tasks]

    def per_task(key):
        return np.nanmean(np.stack([np.asarray([np.nan if r["tasks"][i][key] is None else r["tasks"][i][key]
                                                for i in ids], np.float64) for r in reports]), axis=0)

    mc = not cfg.deterministic
    det = np.concatenate([st["detected"] for st in stats_list], axis=1)
    iv = agg["intervals"]
    pooled_det = (_mc_json(bounds.interval(int(det.sum()), int(det.size), method=cfg.interval, delta=cfg.delta),
                           f"p_det over all T*S*N worlds of {s} pooled seeds, tasks fixed") if mc else
                  _mc_none("deterministic worlds (one hypothesis): no Monte-Carlo error"))
    iv["p_det"] = {"value": agg["p_det"], "mc_worlds": pooled_det, "tasks": ti(per_task("p_det"))}
    agg["p_det_interval"] = pooled_det
    ks_a = np.asarray(cfg.ks)
    for name, n_mc in (("mOPR", t_total * s * ks_a[:, None]), ("bOPR", t_total * s)):
        vals = np.stack([np.asarray([r["tasks"][i][name] for i in ids], np.float64) for r in reports]).mean(0)
        iv[name] = {"value": agg[name], "mc_worlds": _mc_mean(vals.mean(0), n_mc, cfg, f"{name}, {s} seeds pooled")
                    if mc else iv[name]["mc_worlds"], "tasks": ti(vals)}
    for name in ("energy", "energy_fair", "chamfer", "chamfer_min"):
        if name in iv:
            iv[name] = dict(iv[name], value=agg[name], tasks=ti(per_task(name)))
    pooled = {k: np.concatenate([st[k] for st in stats_list], axis=1) for k in ("presence",)}
    sem, sem_stat = _semantic(tasks, pooled["presence"], cfg, vocab)
    if sem_stat is not None and "D_sem" in iv:
        iv["D_sem"] = dict(iv["D_sem"], value=agg["D_sem"], value_pooled=sem["D_sem"],
                           tasks=ti(statistic=sem_stat, num_tasks=t_total))
    for m in metrics:
        key = f"metric/{m.name}"
        if f"metric/{m.name}" not in iv or agg["metrics"].get(m.name) is None:
            continue
        need_vol = "search_volume" in m.requires
        rows = np.array([t.search_volume is not None for t in tasks]) if need_vol else np.ones(t_total, bool)
        labels = [lab for lab, r in zip(ti.labels, rows) if r]
        pt = np.stack([np.asarray([np.nan if (r["tasks"][i]["metrics"].get(m.name) is None) else
                                   (r["tasks"][i]["metrics"][m.name]["value"] if r["tasks"][i]["metrics"][m.name]
                                    ["value"] is not None else np.nan) for i in ids], np.float64)
                       for r in reports]).mean(0)
        entry = agg["metrics"][m.name]
        entry["task_interval"] = ti(pt[rows], labels=labels)
        if m.indicator:
            v = np.concatenate([st[key] for st in stats_list], axis=1)[rows]
            entry["interval"] = (_mc_json(bounds.interval(int(v.sum()), int(v.size), method=cfg.interval,
                                                          delta=cfg.delta), f"{m.name}, {s} seeds pooled")
                                 if mc else entry["interval"])
        iv[key] = {"value": entry["value"], "mc_worlds": entry.get("interval"), "tasks": entry["task_interval"]}
    if agg.get("coverage") is not None and "coverage_C_K" in iv:
        vol = np.array([t.search_volume is not None for t in tasks])
        hb = np.mean([(np.cumsum(st["metric/joint_hit"][vol] > 0.5, axis=1) > 0)[:, ks_a - 1]
                      for st in stats_list], axis=0)
        iv["coverage_C_K"] = {"value": agg["coverage"]["C_K"],
                              "mc_worlds": _mc_mean(hb.mean(0), int(vol.sum()) * s, cfg, f"C_K, {s} seeds pooled")
                              if mc else iv["coverage_C_K"]["mc_worlds"],
                              "tasks": ti(hb, labels=[lab for lab, v in zip(ti.labels, vol) if v])}
    agg["num_seeds"] = s
    agg["seed_pooling"] = ("values: mean over seeds; intervals: computed once on the pooled draws of all seeds "
                           "(not averaged endpoints)")
    out["aggregate"] = agg
    return out


def summary_intervals(report: dict, *, k_index: int = -1, tau_index: int | None = None) -> dict:
    """Compact ``{metric: {"value", "mc_worlds": [lo, hi] | None, "tasks": [lo, hi] | None}}`` of a report,
    the K × τ metrics taken at ``(k_index, tau_index)`` (default: the largest K and τ), for summary tables."""
    ivs = report["aggregate"].get("intervals") or {}
    ti = len(report["tau"]) - 1 if tau_index is None else tau_index

    def pick(x, grid):
        if x is None:
            return None
        if grid == 2:
            return x[k_index][ti]
        if grid == 1:
            return x[k_index]
        return x

    out = {}
    for name, iv in ivs.items():
        grid = 2 if name in ("mOPR", "bOPR") else 1 if name == "coverage_C_K" else 0
        row = {"value": pick(iv.get("value"), grid)}
        for cov in ("mc_worlds", "tasks"):
            r = iv.get(cov)
            lo = None if not r or r.get("lo") is None else pick(r["lo"], grid)
            hi = None if not r or r.get("hi") is None else pick(r["hi"], grid)
            row[cov] = None if lo is None or hi is None else [lo, hi]
        out[name] = row
    out["_labels"] = report["aggregate"].get("interval_labels")
    return out


def _reduce_np(vals, reduction):
    return {"mean": np.mean, "sum": np.sum, "min": np.min, "max": np.max}[reduction](vals, axis=1)


@functools.partial(jax.jit, static_argnames=("num_rooms",))
def _semantic_point(gt, model, room, alpha, *, num_rooms: int):
    """``(D_sem, per-room KL, D_sem_uniform, one-hot rooms f32[T R])`` of the presence rates ``gt``,
    ``model`` f32[T O] (rows of unknown rooms, -1, count nowhere): one compiled program (op by op,
    the summary once spent ~2 s compiling some thirty small programs)."""
    d, per_room, du, _ = semantic_k.d_sem_of_tasks(gt, model, room, num_rooms=num_rooms, alpha=alpha)
    return d, per_room, du, jax.nn.one_hot(room, num_rooms, dtype=jnp.float32)


@jax.jit
def _semantic_resampled(w, onehot, gt, model, alpha):
    """``D_sem`` f32[B] for task weights ``w`` f32[B T] (a resample of tasks: each task's contribution
    to the room counts scaled by its weight), for the task bootstrap."""
    wr = w[:, :, None] * onehot[None]                                            # [B T R]
    g = jnp.einsum("btr,to->bro", wr, gt)
    mo = jnp.einsum("btr,to->bro", wr, model)
    present = jnp.sum(wr, axis=1) > 0                                            # [B R]
    return jax.vmap(lambda a, b, c: semantic_k.d_sem(a, b, c, alpha=alpha)[0])(g, mo, present)



def _semantic(tasks, presence, cfg: GenConfig, vocab: Vocabulary):
    """``(D_sem report, weighted statistic for the task bootstrap or None)``."""
    rooms = [ROOMS.index(t.room) if t.room in ROOMS else -1 for t in tasks]
    if all(r < 0 for r in rooms):
        return {"D_sem": None, "D_sem_uniform": None, "D_sem_by_room": None}, None
    room = jnp.asarray(rooms, jnp.int32)
    model = presence.mean(axis=1).astype(np.float32)  # [T O]
    gt = np.zeros_like(model)
    labels = vocab.object_labels
    for i, t in enumerate(tasks):
        if t.gt_points is not None:
            lab = np.round(t.gt_points[:, 3]).astype(int)
            gt[i] = [float((lab == l).any()) for l in labels]
        gt[i, labels.index(t.label)] = 1.0  # the queried object is present in its room
    d, per_room, du, onehot = _semantic_point(jnp.asarray(gt), jnp.asarray(model), room,
                                              jnp.float32(cfg.alpha), num_rooms=len(ROOMS))
    gt_j, model_j, alpha = jnp.asarray(gt), jnp.asarray(model), jnp.float32(cfg.alpha)

    def statistic(w):
        return np.asarray(_semantic_resampled(jnp.asarray(w, jnp.float32), onehot, gt_j, model_j, alpha))

    return ({"D_sem": _num(d), "D_sem_uniform": _num(du),
             "D_sem_by_room": {r: _num(v) for r, v in zip(ROOMS, np.asarray(per_room))}}, statistic)


def evaluate_gen(tasks: Sequence[Task], worlds: Worlds, *, task_ids: Sequence[str] | None = None,
                 config: GenConfig = GenConfig(), registry: MetricRegistry = METRICS, checkpoint_dir=None,
                 progress: bool = True, mesh=None, presorted: bool = False, ray: str | None = None) -> dict:
    """Evaluates sampled worlds against GT tasks (SPEC §4); returns the JSON-ready report.

    Args:
      tasks: parsed tasks (:func:`mdjax.tasks.read_tasks`).
      worlds: :class:`Worlds` with points ``f32[T N M 4]`` (or ``[N M 4]`` for one task).
      task_ids: the worlds' task ids in order (None: same order as ``tasks``).
      config: :class:`GenConfig`.
      registry: metrics to report (default: the built-in registry).
      checkpoint_dir: resume/save per-chunk statistics here (orbax).
      progress: show a progress bar.
      mesh: optional ``jax.sharding.Mesh``; the task axis is sharded over its first axis.
      presorted: worlds rows are sorted by label (faster target extraction).
      ray: ``"auto"`` or a Ray cluster address: the per-sample statistics of each chunk of
        ``config.task_batch`` tasks are one Ray task (:func:`mdjax.raytools.run_remote`, retried on a
        lost worker); the summary (intervals, bootstraps) is made here from the joined arrays, so the
        report equals the one without Ray. Not with ``checkpoint_dir`` or ``mesh``.
    """
    if ray is not None and checkpoint_dir is not None:
        validate.fail("checkpoint_dir (--checkpoint)", "no checkpoint with --ray (a lost Ray task is "
                      "recomputed whole)", checkpoint_dir)
    if ray is not None and mesh is not None:
        validate.fail("mesh", "no mesh with --ray (each Ray worker uses its own devices)", mesh)
    if not isinstance(worlds, Worlds):
        worlds = Worlds.from_numpy(worlds)
    if worlds.points.ndim == 3:
        worlds = Worlds(worlds.points[None], worlds.vocab)
    t_total, n = worlds.points.shape[0], worlds.points.shape[1]
    cfg = config.validated(n)
    if cfg.deterministic and n > 1:
        pts = np.asarray(worlds.points)
        if not np.array_equal(pts, np.broadcast_to(pts[:, :1], pts.shape)):
            validate.fail("deterministic", "one world per task, or identical copies of it (a one-hypothesis "
                          "baseline; copies are not independent samples)", f"N = {n} different worlds")
    tasks = align_tasks(tasks, task_ids, t_total)
    for t in tasks:
        if not 0 <= t.label < worlds.vocab.num_labels:
            validate.fail(f"task {t.task_id!r}.object", "a label in the worlds' vocabulary", t.label)
        if t.room not in ROOMS:  # D_sem would leave the task out silently
            validate.fail(f"task {t.task_id!r}.room", f"one of {ROOMS}", repr(t.room))
    if cfg.metrics is None:
        metrics = tuple(registry)
    else:
        metrics = registry.select(cfg.metrics)
    metrics = tuple(m for m in metrics if not ("search_volume" in m.requires
                                               and all(t.search_volume is None for t in tasks)))
    if ray is not None:
        stats = _stats_on_ray(ray, tasks, worlds, cfg, metrics, presorted=presorted, progress=progress)
    else:
        stats = per_sample_statistics(tasks, worlds, cfg, metrics, checkpoint_dir=checkpoint_dir,
                                      progress=progress, mesh=mesh, presorted=presorted)
    report = summarise(tasks, stats, cfg, metrics, worlds.vocab)
    report["run"] = {"chunks_computed": stats["_chunks_run"], "task_batch": cfg.task_batch,
                     "host_devices": stats.get("_devices", 1)}
    return report


def _stats_shard(tasks, points, vocab, cfg, metrics, presorted, gt_size) -> dict:
    """One Ray task of :func:`_stats_on_ray`: the per-sample statistics of a chunk of tasks."""
    return per_sample_statistics(tasks, Worlds(jnp.asarray(points), vocab), cfg, metrics, progress=False,
                                 presorted=presorted, gt_size=gt_size)


def _stats_on_ray(address: str, tasks, worlds: Worlds, cfg: GenConfig, metrics, *, presorted: bool,
                  progress: bool) -> dict:
    """:func:`per_sample_statistics` with one Ray task per chunk of ``cfg.task_batch`` tasks, joined on the
    task axis (each task's statistics depend on that task's worlds only; every chunk pads the GT clouds
    to the whole run's size, as the run without Ray does, so Chamfer sums in the same order)."""
    from mdjax.raytools import run_remote

    pts = np.asarray(worlds.points)
    gt_size = _gt_cloud_array(tasks, worlds.vocab).shape[1] if cfg.chamfer != "none" else None
    calls = [(list(tasks[lo:hi]), pts[lo:hi]) for lo, hi in _chunks(len(tasks), cfg.task_batch)]
    parts = run_remote(address, _stats_shard, calls, shared=(worlds.vocab, cfg, metrics, presorted, gt_size),
                       desc="eval gen (ray)", progress=progress)
    out = {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0] if not k.startswith("_")}
    out["_chunks_run"] = sum(p["_chunks_run"] for p in parts)
    out["_devices"] = max(p.get("_devices", 1) for p in parts)
    return out
