"""Empirical priors with intervals: the host facade over :mod:`kernels.events`.

Everything here validates eagerly (``ValueError`` naming the field), then
calls one jitted, vmapped kernel over all worlds (and all tasks), then turns
the per-world indicators into :class:`~mdjax.bounds.Estimate` objects on the
host. For the estimators (SPEC §3)::

    p̂ = (1/N) Σ_i 1[event(w_i)]

each estimate carries a two-sided interval (``method``, ``delta``), optionally
simultaneous over a finite class (``num_hypotheses``) and widened by a
user-supplied model-mismatch term ``tv`` (see :mod:`mdjax.bounds`).

Shapes: ``worlds`` is a :class:`~mdjax.worlds.Worlds` or an array
``f32[N M 4]`` (one task: one Estimate) or ``f32[T N M 4]`` (T tasks: a list
of T Estimates). Worlds objects are trusted to be validated (their
constructors do it); raw arrays are validated here.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels import coverage as coverage_kernels
from mdjax_kernels import events
from mdjax_kernels import semantic as semantic_kernels
from mdjax import bounds, validate
from mdjax.tasks import ROOMS, SearchVolume
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds


# -- input handling ---------------------------------------------------------
def as_points(worlds, *, field: str = "worlds") -> tuple[jax.Array, Vocabulary, bool]:
    """Returns ``(points f32[T N M 4], vocab, batched)``; ``batched`` is False
    when the input was a single task ``[N M 4]`` (then T = 1)."""
    if isinstance(worlds, Worlds):
        pts, vocab = worlds.points, worlds.vocab
        if pts.ndim not in (3, 4) or pts.shape[-1] != 4:
            validate.fail(field, "points of shape [N, M, 4] or [T, N, M, 4]", f"shape {tuple(pts.shape)}")
        for ax, size in enumerate(pts.shape[:-1]):
            if size == 0:
                validate.fail(f"{field}.shape[{ax}]", "at least 1", f"shape {tuple(pts.shape)}")
        pts = jnp.asarray(pts, jnp.float32)
    else:
        vocab = DEFAULT_VOCAB
        pts = jnp.asarray(validate.as_points(worlds, field=field, ranks=(3, 4), vocab=vocab))
    batched = pts.ndim == 4
    return (pts if batched else pts[None]), vocab, batched


def as_label(label, *, vocab: Vocabulary = DEFAULT_VOCAB, field: str = "label") -> int:
    """A class name or label id -> a non-padding label id of ``vocab``."""
    if isinstance(label, str):
        try:
            return vocab.label_of(label)
        except ValueError as e:
            raise ValueError(f"{field}: {e}") from None
    if isinstance(label, (bool, np.bool_)):
        validate.fail(field, "a class name or an integer label", repr(label))
    try:
        lab = int(label)
        if float(label) != lab:
            raise ValueError
    except (TypeError, ValueError):
        validate.fail(field, "a class name or an integer label", repr(label))
    if not 0 <= lab < vocab.num_labels:
        validate.fail(field, f"a label in [0, {vocab.num_labels - 1}] ({', '.join(vocab.names)})", lab)
    return lab


def as_labels(label, num_tasks: int, *, vocab: Vocabulary = DEFAULT_VOCAB, field: str = "label") -> np.ndarray:
    """One label for all tasks, or one per task -> ``i32[T]``."""
    if isinstance(label, str) or np.ndim(label) == 0:
        return np.full(num_tasks, as_label(label, vocab=vocab, field=field), np.int32)
    labels = list(label)
    if len(labels) != num_tasks:
        validate.fail(field, f"one label or one per task ({num_tasks})", f"{len(labels)} labels")
    return np.array([as_label(l, vocab=vocab, field=f"{field}[{i}]") for i, l in enumerate(labels)], np.int32)


def as_region(region, num_tasks: int, *, field: str = "region"):
    """Parses a region (or one per task).

    Accepts an AABB ``[xmin, ymin, zmin, xmax, ymax, zmax]`` / ``f32[T 6]``,
    a :class:`~mdjax.tasks.SearchVolume` or ``{"polygon": ..., "z": ...}``
    dict, or a list of those (one per task).

    Returns:
      ``("aabb", boxes f32[T 6])`` or ``("prism", polygons f32[T P 2], z f32[T 2])``
      with polygons counter-clockwise and padded by repeating the last vertex.
    """
    def is_volume(r):
        return isinstance(r, (SearchVolume, dict))

    if is_volume(region) or (isinstance(region, (list, tuple)) and region and all(is_volume(r) for r in region)):
        vols = [region] * num_tasks if is_volume(region) else list(region)
        if len(vols) != num_tasks:
            validate.fail(field, f"one region or one per task ({num_tasks})", f"{len(vols)} regions")
        parsed = []
        for i, v in enumerate(vols):
            f = field if is_volume(region) else f"{field}[{i}]"
            if isinstance(v, SearchVolume):
                v = v.to_json()
            parsed.append(SearchVolume.parse(v, field=f))
        size = max(v.polygon.shape[0] for v in parsed)
        polys = np.stack([np.asarray(events.pad_polygon(v.polygon, size=size)) for v in parsed])
        zs = np.stack([v.z for v in parsed])
        return "prism", polys.astype(np.float32), zs.astype(np.float32)
    try:
        arr = np.asarray(region, dtype=np.float64)
    except (TypeError, ValueError):
        validate.fail(field, "an AABB [xmin, ymin, zmin, xmax, ymax, zmax] or a search volume", repr(region))
    if arr.shape == (6,):
        arr = np.broadcast_to(arr, (num_tasks, 6))
    if arr.shape != (num_tasks, 6):
        validate.fail(field, f"an AABB of shape [6] or [{num_tasks}, 6], or a search volume", f"shape {arr.shape}")
    boxes = validate.as_boxes(arr, field=field)
    return "aabb", boxes


def _estimates(ind: np.ndarray, batched: bool, **kw):
    """``bool[T N]`` indicators -> Estimate (T = 1, unbatched) or list."""
    n = ind.shape[1]
    out = [bounds.interval(int(k), n, **kw) for k in ind.sum(axis=1)]
    return out if batched else out[0]


def _bound_kwargs(delta, method, num_hypotheses, tv, n: int = 2) -> dict[str, Any]:
    # Validate before any jit: a dry run of the same checks bounds.interval runs
    # later on the real counts (n = the number of worlds N).
    kw = dict(delta=delta, method=method, num_hypotheses=num_hypotheses, tv=tv)
    bounds.interval(0, n, **kw)
    return kw


# -- jitted batch kernels ---------------------------------------------------
# [T N M 4] worlds, per-task arguments on axis 0 of T.
_detected_tn = jax.jit(jax.vmap(jax.vmap(events.detected, in_axes=(0, None)), in_axes=(0, 0)))
_in_aabb_tn = jax.jit(jax.vmap(jax.vmap(events.detected_in_aabb, in_axes=(0, None, None)), in_axes=(0, 0, 0)))
_in_prism_tn = jax.jit(jax.vmap(jax.vmap(events.detected_in_prism, in_axes=(0, None, None, None)),
                                in_axes=(0, 0, 0, 0)))


def detection_indicators(worlds, label) -> np.ndarray:
    """``bool[N]`` (or ``bool[T N]``): ``1[E_o(w_i) ≠ ∅]`` per world."""
    pts, vocab, batched = as_points(worlds)
    labels = as_labels(label, pts.shape[0], vocab=vocab)
    ind = np.asarray(_detected_tn(pts, jnp.asarray(labels)))
    return ind if batched else ind[0]


def p_det(worlds, label, *, delta: float = 0.05, method: str = "hoeffding", num_hypotheses: int = 1,
          tv: float = 0.0):
    """``p_det = (1/N) Σ_i 1[E_o(w_i) ≠ ∅]`` with its interval.

    Args:
      worlds: Worlds or f32[N M 4] / f32[T N M 4].
      label: queried class (name or label id), or one per task.
      delta, method, num_hypotheses, tv: see :func:`mdjax.bounds.interval`.

    Returns:
      Estimate (one task) or list of T Estimates.
    """
    pts, vocab, batched = as_points(worlds)
    kw = _bound_kwargs(delta, method, num_hypotheses, tv, n=pts.shape[1])
    labels = as_labels(label, pts.shape[0], vocab=vocab)
    ind = np.asarray(_detected_tn(pts, jnp.asarray(labels)))
    return _estimates(ind, batched, **kw)


def anytime_interval(indicators, *, delta: float = 0.05, stop_width: float | None = None) -> dict:
    """Anytime-valid confidence sequence for a mean of [0, 1] indicators in sample order, and the stop.

    :func:`mdjax.bounds.betting_cs` after every sample (valid at all N at once,
    so a data-dependent stopping rule keeps coverage); with ``stop_width`` the
    first N at which the width is ``<= stop_width`` and the interval there.
    Works for any per-world indicator, e.g. :func:`detection_indicators` or
    :func:`predicate_indicators` output.

    Args:
      indicators: bool/f[N] (one task) or [T N] values in [0, 1].
      delta: miss probability over all N (per task).
      stop_width: ε of the rule "stop when width <= ε" (None: no stop reported).

    Returns:
      ``{"lo", "hi"}`` arrays shaped like ``indicators`` and, with
      ``stop_width``, ``"n_stop"`` (0 = never reached), ``"lo_stop"``, ``"hi_stop"``.
    """
    x = np.asarray(indicators, np.float64)
    lo, hi = bounds.betting_cs(x, delta)
    out = {"lo": lo, "hi": hi, "covers": "mc_worlds_anytime", "delta": delta}
    if stop_width is not None:
        out["n_stop"], out["lo_stop"], out["hi_stop"] = bounds.stopping_time(lo, hi, stop_width)
    return out


def p_det_reg(worlds, label, region, *, delta: float = 0.05, method: str = "hoeffding",
              num_hypotheses: int = 1, tv: float = 0.0):
    """``p_det_reg(r) = (1/N) Σ_i 1[E_o(w_i) ∩ r ≠ ∅]`` with its interval.

    Args:
      worlds: Worlds or f32[N M 4] / f32[T N M 4].
      label: queried class (name or label id), or one per task.
      region: an AABB ``[6]`` (or ``[T 6]``), a SearchVolume / ``{"polygon",
        "z"}`` dict (convex polygon × z range), or a list of those, one per task.
      delta, method, num_hypotheses, tv: see :func:`mdjax.bounds.interval`.

    Returns:
      Estimate (one task) or list of T Estimates.
    """
    pts, vocab, batched = as_points(worlds)
    kw = _bound_kwargs(delta, method, num_hypotheses, tv, n=pts.shape[1])
    t = pts.shape[0]
    labels = jnp.asarray(as_labels(label, t, vocab=vocab))
    parsed = as_region(region, t)
    if parsed[0] == "aabb":
        ind = _in_aabb_tn(pts, labels, jnp.asarray(parsed[1]))
    else:
        ind = _in_prism_tn(pts, labels, jnp.asarray(parsed[1]), jnp.asarray(parsed[2]))
    return _estimates(np.asarray(ind), batched, **kw)


# -- generic predicates -----------------------------------------------------
@functools.lru_cache(maxsize=128)
def _lift(predicate: Callable, nargs: int, per_task: bool):
    inner = jax.vmap(predicate, in_axes=(0,) + (None,) * nargs)
    return jax.jit(jax.vmap(inner, in_axes=(0,) + ((0 if per_task else None),) * nargs))


def predicate_indicators(predicate: Callable, worlds, *args, per_task: bool = False) -> np.ndarray:
    """Evaluates ``predicate(points f32[M 4], *args) -> bool[]`` on every world.

    The predicate is vmapped over N (and T) and jitted once per
    ``(predicate, len(args), per_task)`` and argument shapes (cached: a second
    call with the same shapes does not recompile).

    Args:
      predicate: a pure per-world function returning a scalar bool.
      worlds: Worlds or f32[N M 4] / f32[T N M 4].
      *args: extra arguments (arrays / pytrees), shared by all worlds; with
        ``per_task=True`` each has a leading T axis, one slice per task.
      per_task: see ``args``.

    Returns:
      bool[N] (one task) or bool[T N].
    """
    if not callable(predicate):
        validate.fail("predicate", "a callable predicate(points, *args) -> bool", repr(predicate))
    pts, _, batched = as_points(worlds)
    t = pts.shape[0]
    if per_task:
        if not batched:
            args = tuple(jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], a) for a in args)
        for i, a in enumerate(args):
            for leaf in jax.tree_util.tree_leaves(a):
                if np.ndim(leaf) == 0 or np.shape(leaf)[0] != t:
                    validate.fail(f"args[{i}]", f"a leading task axis of size {t} (per_task=True)",
                                  f"shape {np.shape(leaf)}")
    first = jax.tree_util.tree_map(lambda a: a[0], args) if per_task else args
    try:
        out = jax.eval_shape(predicate, jax.ShapeDtypeStruct(pts.shape[-2:], jnp.float32), *first)
    except Exception as e:  # the predicate does not trace for these shapes
        raise ValueError(f"predicate: could not be evaluated on one world [M, 4] with the given args ({e})") from e
    if not (hasattr(out, "shape") and out.shape == () and out.dtype == jnp.bool_):
        validate.fail("predicate", "a scalar bool output per world", f"{getattr(out, 'dtype', type(out))}"
                      f"{list(getattr(out, 'shape', ()))}")
    ind = np.asarray(_lift(predicate, len(args), bool(per_task))(pts, *args))
    return ind if batched else ind[0]


def empirical_prior(predicate: Callable, worlds, *args, per_task: bool = False, delta: float = 0.05,
                    method: str = "hoeffding", num_hypotheses: int = 1, tv: float = 0.0):
    """The empirical prior ``q̂^N_sem = (1/N) Σ_i 1_sem(w_i)`` of any per-world event.

    Paper appendix B, "empirical prior": for i.i.d. worlds from the model law
    Q, ``P(|q̂ − Q(A)| ≥ ε) ≤ 2 exp(−2Nε²)``; the returned interval adds the
    user's ``tv`` for the gap to the true law.

    Args:
      predicate: ``predicate(points f32[M 4], *args) -> bool[]``, pure jnp.
      worlds: Worlds or f32[N M 4] / f32[T N M 4].
      *args: predicate arguments (see :func:`predicate_indicators`).
      per_task: whether ``args`` carry a leading task axis.
      delta, method, num_hypotheses, tv: see :func:`mdjax.bounds.interval`.

    Returns:
      Estimate (one task) or list of T Estimates.
    """
    pts, vocab, batched = as_points(worlds)          # validated once; Worlds is trusted below
    kw = _bound_kwargs(delta, method, num_hypotheses, tv, n=pts.shape[1])
    ind = predicate_indicators(predicate, Worlds(pts if batched else pts[0], vocab), *args, per_task=per_task)
    return _estimates(ind if batched else ind[None], batched, **kw)


# -- first-hit coverage -----------------------------------------------------
def _joint_hits_task(points, label, polygon, z, floor_label):
    return coverage_kernels.joint_hits(points, label, polygon, z, floor_label=floor_label)


_joint_hits_tn = jax.jit(jax.vmap(_joint_hits_task, in_axes=(0, 0, 0, 0, None)))
_coverage_jit = jax.jit(coverage_kernels.first_hit_coverage)


def first_hit_coverage(worlds, label, volume, *, ks: Sequence[int]) -> dict[str, Any]:
    """Planner-facing first-hit coverage ``C_K`` over tasks (see :mod:`kernels.coverage`).

    Args:
      worlds: Worlds or f32[T N M 4] (or f32[N M 4]: one task), samples in order.
      label: queried class per task (name / id, or one per task).
      volume: the search volume (SearchVolume / dict), or one per task.
      ks: sample budgets K, each in [1, N].

    Returns:
      dict with ``K`` (list), ``coverage`` (list, one C_K per K), ``first``
      (first-hit index per task, ``None`` for no hit), ``median_first``,
      ``p90_first`` (``None`` when no task has a hit), ``mean_hits`` and
      ``num_tasks``.
    """
    pts, vocab, _ = as_points(worlds)
    t, n = pts.shape[0], pts.shape[1]
    ks = validate.as_ints(ks, field="K", minimum=1, maximum=n)
    labels = jnp.asarray(as_labels(label, t, vocab=vocab))
    kind, *reg = as_region(volume, t, field="volume")
    if kind != "prism":
        validate.fail("volume", "a search volume {polygon, z} (or one per task)", "an AABB")
    hits = _joint_hits_tn(pts, labels, jnp.asarray(reg[0]), jnp.asarray(reg[1]), vocab.floor)
    cov = _coverage_jit(hits, jnp.asarray(ks, jnp.int32))

    from mdjax.formats import finite_or_none as num

    return {"K": list(ks), "coverage": [float(c) for c in np.asarray(cov.coverage)],
            "first": [int(f) if f > 0 else None for f in np.asarray(cov.first)],
            "median_first": num(cov.median_first), "p90_first": num(cov.p90_first),
            "mean_hits": float(cov.mean_hits), "num_tasks": int(t)}


# -- semantic KL ----------------------------------------------------------------
def semantic_kl(model, rooms: Sequence[str], gt, *, alpha: float = 1.0,
                room_names: Sequence[str] = ROOMS, vocab: Vocabulary = DEFAULT_VOCAB) -> dict[str, Any]:
    """``D_sem`` with its per-room KL and the uniform-prior reference (see
    :mod:`kernels.semantic` for the counts used).

    Args:
      model: Worlds / f32[T N M 4] generated worlds (per-task class presence
        rates are computed), or f[T O] per-task model scores (e.g. VLM scores
        in [0, 1]) with O = the vocabulary's object classes.
      rooms: T room names, one per task (in ``room_names``).
      gt: f[T O] per-task GT class presence / counts (non-negative), or
        Worlds / f32[T N M 4] GT clouds (presence of each class in any of the N).
      alpha: smoothing α > 0.
      room_names: the room types R (order of ``by_room``).

    Returns:
      dict with ``d_sem``, ``d_sem_uniform`` (``None`` if undefined), and
      ``by_room`` / ``uniform_by_room`` mapping each room to its KL (``None``
      for rooms without tasks).
    """
    alpha = validate.as_positive(alpha, field="alpha")
    objects = tuple(vocab.object_labels)
    rooms = list(rooms) if not isinstance(rooms, str) else [rooms]
    for i, r in enumerate(rooms):
        if r not in room_names:
            validate.fail(f"rooms[{i}]", f"one of {tuple(room_names)}", repr(r))
    t = len(rooms)

    def per_task(x, field, rates: bool):
        if isinstance(x, Worlds) or np.ndim(x) in (3, 4):
            pts, _, _ = as_points(x, field=field)
            vals = semantic_kernels.presence_rates(pts, object_labels=objects) if rates else \
                jnp.any(semantic_kernels.presence(pts, object_labels=objects), axis=-2).astype(jnp.float32)
            vals = np.asarray(vals)
        else:
            vals = np.asarray(x, dtype=np.float64)
            if vals.ndim != 2 or vals.shape[1] != len(objects):
                validate.fail(field, f"per-task class values of shape [T, {len(objects)}] or worlds",
                              f"shape {vals.shape}")
            if not (np.isfinite(vals).all() and (vals >= 0).all()):
                validate.fail(field, "finite non-negative class values", "negative or non-finite values")
        if vals.shape[0] != t:
            validate.fail(field, f"one row per task ({t} rooms given)", f"{vals.shape[0]} rows")
        return jnp.asarray(vals, jnp.float32)

    model_v = per_task(model, "model", rates=True)
    gt_v = per_task(gt, "gt", rates=False)
    room_idx = jnp.asarray([list(room_names).index(r) for r in rooms], jnp.int32)
    nr = len(room_names)
    d, per, du, per_u = semantic_kernels.d_sem_of_tasks(gt_v, model_v, room_idx, num_rooms=nr, alpha=alpha)

    from mdjax.formats import finite_or_none as num

    return {"d_sem": num(d), "d_sem_uniform": num(du),
            "by_room": {r: num(v) for r, v in zip(room_names, np.asarray(per))},
            "uniform_by_room": {r: num(v) for r, v in zip(room_names, np.asarray(per_u))},
            "alpha": alpha}


__all__ = ["p_det", "p_det_reg", "anytime_interval", "empirical_prior", "first_hit_coverage", "semantic_kl", "predicate_indicators", "detection_indicators",
           "as_points", "as_label", "as_labels", "as_region"]
