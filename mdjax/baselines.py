"""Generative baselines of SPEC §4 (paper §5 "Generative Baselines", appendix
"Additional Result Breakdowns") as world generators.

Every baseline returns a padded world array ``f32[N M 4]`` (rows
``(x, y, z, label)``, pad rows label −1 and xyz 0), so it goes through exactly
the same metric kernels as sampled worlds. Boxes are rendered as point clouds
(:func:`render_box`): a regular grid over all six faces, corners included,
with spacing at most ``spacing`` on every axis (default 0.05 m, half the
default 0.10 m instance voxel, so one rendered box is one 26-connected
instance whose AABB is the box itself).

"Target-sized" boxes, without GT leakage. No coordinate of the task's GT box
enters any baseline (size, height or position); a baseline knows only the
queried class, the search volume, the hidden polygon and the robot start.

* **Size** (``size="class"``, the default): a class-typical size from
  :data:`CLASS_SIZES` — the midpoints of the SynthDoor generator's size
  ranges (:data:`mdjax.synthdoor.layout.SIZES`: width along the wall, depth,
  height) laid out as an axis-aligned box whose square footprint has the
  range-midpoint area (side ``sqrt(w·d)``; the orientation is unknown to a
  baseline) and the midpoint height. ``size=(sx, sy, sz)`` gives an explicit
  size. ``size="gt_leaky"`` copies GT box 0's size: it leaks GT information,
  is used by default nowhere, and exists only to reproduce the old numbers.
* **Height** (``height="rule"``, the default, the same rule for the uniform,
  centroid and frontier boxes): classes in :data:`FLOOR_STANDING` rest on the
  floor (``z_min = 0``, SPEC §2's floor-aligned frame); the others
  (microwave, tv and any class not listed) are placed where the box lies in
  the search volume's z range — the uniform baseline draws the box's bottom
  uniformly in ``[z0, z1 − h]``, the one-hypothesis boxes take the middle of
  that range; when the box is taller than the range it is centred in it.
  ``height="volume"`` applies the in-volume rule to every class.
  ``height="gt_leaky"`` uses GT box 0's z range (leaky, default nowhere).
* **Position** of the uniform baseline: x, y uniform in the task's
  ``hidden_polygon`` (the hidden part of the search region; the search
  polygon when the task has none). The centroid and frontier boxes keep
  their definitions on the search polygon (below).

Baselines:

* :func:`no_generation` — no points (all padding): p_det = 0, d = ∞.
* :func:`uniform_random` — K = 100 target-sized boxes, xy centre uniform in
  the hidden polygon (rejection sampling from its bounding rectangle), one
  box per world; seeded. Several seeds are independent draws of the same
  law: pool them (:func:`pool_seeds` concatenates along the sample axis) and
  compute one interval on the pooled sample, never an average of per-seed
  interval endpoints.
* :func:`centroid_box` — one target-sized box at the polygon's area centroid.
* :func:`frontier_box` — the doorway-side frontier (Yamauchi 1997): the first
  hidden space the robot meets on entering. Definition used here: take the
  search-polygon edge closest to the doorway point (the robot start
  ``task.start[:2]`` unless ``doorway`` is given), the closest point q on
  that edge, and place the target-sized box inside the polygon touching the
  edge at q (centre ``q + n · h``, n the inward unit normal of the edge and
  ``h = ½ (|n_x| w_x + |n_y| w_y)`` the box's half-extent along n).
* :func:`object_everywhere` — the queried label filling the search volume: a
  regular 3D grid (spacing 0.08 m, below the voxel so it is one instance)
  clipped to polygon × z.
* :func:`everything_everywhere` — the same grid once for every object class.
* :func:`gt_oracle` — the GT: the task's GT cloud when it has points of the
  queried class; otherwise GT box 0 rendered with the queried label (plus the
  GT cloud, when given, as geometry).

One-hypothesis controls (:data:`DETERMINISTIC`) return N = 1: evaluate them
with ``GenConfig(deterministic=True)`` so that no Monte-Carlo interval, p_det
over copies or copy-counted statistic is reported (``num_samples`` still
tiles copies for callers that need a fixed shape; the paper does not count
copies as independent samples).
"""

from __future__ import annotations

import math

import numpy as np

from mdjax import validate
from mdjax.tasks import SearchVolume, Task
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import pad_clouds

BOX_SPACING = 0.05
FILL_SPACING = 0.08
HEIGHTS = ("rule", "volume", "gt_leaky")
SIZES = ("class", "gt_leaky")

#: Baselines that are one hypothesis each (no Monte-Carlo interval).
DETERMINISTIC = ("no_generation", "centroid_box", "frontier_box", "object_everywhere",
                 "everything_everywhere", "gt_oracle")

#: Midpoints of the SynthDoor size ranges (width along the wall, depth, height), metres.
_RANGE_MIDPOINTS = {
    "bed": (1.35, 2.00, 0.525), "cabinet": (1.10, 0.50, 0.95), "chair": (0.51, 0.525, 0.925),
    "microwave": (0.50, 0.385, 0.29), "plant": (0.425, 0.425, 1.00), "refrigerator": (0.75, 0.70, 1.75),
    "shelf": (0.90, 0.34, 1.50), "sink": (0.70, 0.525, 0.86), "table": (1.30, 0.80, 0.74),
    "tv": (1.05, 0.09, 0.65),
}
#: Class-typical AABB size (sx, sy, sz) in metres: a square footprint of the midpoint area, midpoint height.
CLASS_SIZES = {k: (math.sqrt(w * d), math.sqrt(w * d), h) for k, (w, d, h) in _RANGE_MIDPOINTS.items()}
#: Classes whose box rests on the floor (z_min = 0) under ``height="rule"``.
FLOOR_STANDING = ("bed", "cabinet", "chair", "plant", "refrigerator", "shelf", "sink", "table")


# -- rendering --------------------------------------------------------------
def _axis(lo: float, hi: float, spacing: float) -> np.ndarray:
    n = max(1, int(math.ceil((hi - lo) / spacing - 1e-9)) + 1)
    return np.linspace(lo, hi, n)


def render_box(box, label: int, *, spacing: float = BOX_SPACING) -> np.ndarray:
    """Renders an AABB's surface as labelled points.

    Args:
      box: f[6] ``(xmin, ymin, zmin, xmax, ymax, zmax)`` in metres.
      label: label written in the last column.
      spacing: maximal grid step on each axis (metres, > 0).

    Returns:
      f32[Q 4] unique surface points (the 8 corners included), label ``label``.
    """
    box = validate.as_boxes(box, field="box")[0].astype(np.float64)
    spacing = validate.as_positive(spacing, field="spacing")
    axes = [_axis(box[a], box[a + 3], spacing) for a in range(3)]
    faces = []
    for a in range(3):
        b, c = [i for i in range(3) if i != a]
        gb, gc = np.meshgrid(axes[b], axes[c], indexing="ij")
        for v in (box[a], box[a + 3]):
            f = np.empty((gb.size, 3))
            f[:, a], f[:, b], f[:, c] = v, gb.ravel(), gc.ravel()
            faces.append(f)
    xyz = np.unique(np.concatenate(faces).astype(np.float32), axis=0)
    return np.concatenate([xyz, np.full((len(xyz), 1), label, np.float32)], axis=1)


def _inside_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Inclusive half-plane test for a CCW convex polygon (numpy)."""
    e = np.roll(polygon, -1, axis=0) - polygon
    rel = xy[:, None, :] - polygon[None]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return np.all(cross >= 0, axis=1)


def fill_volume(volume: SearchVolume, labels, *, spacing: float = FILL_SPACING) -> np.ndarray:
    """A regular 3D grid over ``polygon × [z0, z1]``, once per label.

    Args:
      volume: the search volume.
      labels: sequence of labels; the grid is repeated with each.
      spacing: maximal grid step on each axis (metres, > 0).

    Returns:
      f32[Q·len(labels) 4] grid points inside the prism.
    """
    spacing = validate.as_positive(spacing, field="spacing")
    poly = volume.polygon.astype(np.float64)
    xs = _axis(poly[:, 0].min(), poly[:, 0].max(), spacing)
    ys = _axis(poly[:, 1].min(), poly[:, 1].max(), spacing)
    zs = _axis(float(volume.z[0]), float(volume.z[1]), spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    xy = xy[_inside_polygon(xy, poly)]
    xyz = np.concatenate([np.repeat(xy, len(zs), axis=0), np.tile(zs, len(xy))[:, None]], axis=1)
    xyz = xyz.astype(np.float32)
    return np.concatenate([np.concatenate([xyz, np.full((len(xyz), 1), l, np.float32)], axis=1)
                           for l in labels])


# -- helpers ----------------------------------------------------------------
def _check_task(task, *fields: str) -> Task:
    if not isinstance(task, Task):
        validate.fail("task", "an mdjax.tasks.Task", type(task).__name__)
    task.require(*fields)
    return task


def _check_height(height: str) -> str:
    if height not in HEIGHTS:
        validate.fail("height", f"one of {HEIGHTS}", repr(height))
    return height


def box_size(task: Task, size="class", *, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """The baseline box size ``f64[3]`` (module docstring): class-typical, explicit, or ``"gt_leaky"``."""
    if isinstance(size, str):
        if size not in SIZES:
            validate.fail("size", f"one of {SIZES} or (sx, sy, sz)", repr(size))
        if size == "gt_leaky":
            gt = task.gt_boxes[0].astype(np.float64)
            return gt[3:] - gt[:3]
        name = vocab.name_of(task.label)
        if name not in CLASS_SIZES:
            validate.fail("size", f"an explicit (sx, sy, sz) for class {name!r} (no class-typical size)", size)
        return np.asarray(CLASS_SIZES[name], np.float64)
    arr = validate.as_floats(size, field="size", minimum=0.0)
    if len(arr) != 3 or min(arr) <= 0:
        validate.fail("size", "three positive extents (sx, sy, sz)", size)
    return np.asarray(arr, np.float64)


def _z_bottom_range(task: Task, sz: float, height: str, vocab: Vocabulary) -> tuple[float, float]:
    """``(lo, hi)`` of admissible box bottoms under the height rule (lo == hi: fixed)."""
    if height == "gt_leaky":
        z = float(task.gt_boxes[0, 2])
        return z, z
    if height == "rule" and vocab.name_of(task.label) in FLOOR_STANDING:
        return 0.0, 0.0
    _check_task(task, "search_volume")
    z0, z1 = (float(v) for v in task.search_volume.z)
    if z1 - z0 >= sz:
        return z0, z1 - sz
    mid = 0.5 * (z0 + z1) - 0.5 * sz
    return mid, mid


def box_at(centre_xy, size, z_bottom: float) -> np.ndarray:
    """``f32[6]`` box of ``size`` with xy centre ``centre_xy`` and bottom at ``z_bottom``."""
    s = np.asarray(size, np.float64)
    lo = np.array([centre_xy[0] - s[0] / 2, centre_xy[1] - s[1] / 2, z_bottom])
    return np.concatenate([lo, lo + s]).astype(np.float32)


def target_box_at(task: Task, centre_xy, *, height: str = "rule", size="class", z_bottom: float | None = None,
                  vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """The one-hypothesis baseline box with the given xy centre (module docstring for size and height).

    Args:
      task: the task (its class, search volume; GT box 0 only for the ``*_leaky`` options).
      centre_xy: f[2] xy centre in metres.
      height: ``"rule"`` | ``"volume"`` | ``"gt_leaky"``.
      size: ``"class"`` | ``"gt_leaky"`` | (sx, sy, sz).
      z_bottom: explicit bottom height (overrides ``height``).

    Returns:
      f32[6] box.
    """
    _check_height(height)
    s = box_size(task, size, vocab=vocab)
    if z_bottom is None:
        lo, hi = _z_bottom_range(task, float(s[2]), height, vocab)
        z_bottom = 0.5 * (lo + hi)
    return box_at(centre_xy, s, z_bottom)


def uniform_polygon(task: Task) -> np.ndarray:
    """The polygon the uniform baseline draws in: ``hidden_polygon``, else the search polygon."""
    hidden = getattr(task, "hidden_polygon", None)
    if hidden is not None:
        return np.asarray(hidden, np.float64)
    _check_task(task, "search_volume")
    return np.asarray(task.search_volume.polygon, np.float64)


def pool_seeds(worlds) -> np.ndarray:
    """Pools per-seed uniform-baseline worlds ``[f32[K_s M_s 4], ...]`` into one sample ``f32[ΣK M 4]``.

    Draws of different seeds are independent draws of the same law, so the
    pooled array is one i.i.d. sample of size ΣK: evaluate it once and report
    the one interval on it (not the mean of per-seed endpoints).
    """
    worlds = [np.asarray(w, np.float32) for w in worlds]
    if not worlds:
        validate.fail("worlds", "at least one per-seed world array", "none")
    for i, w in enumerate(worlds):
        if w.ndim != 3 or w.shape[-1] != 4:
            validate.fail(f"worlds[{i}]", "an array of shape [K, M, 4]", f"shape {w.shape}")
    m = max(w.shape[1] for w in worlds)
    return np.concatenate([pad_clouds(list(w), m) for w in worlds])


def _pack(clouds, *, num_samples: int = 1, num_points: int | None = None,
          vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Pads clouds to ``f32[N M 4]``; a single (one-hypothesis) cloud is tiled ``num_samples`` times."""
    num_samples = validate.as_ints([num_samples], field="num_samples", minimum=1)[0]
    if len(clouds) == 1 and num_samples > 1:
        clouds = clouds * num_samples
    m = max(1, max(len(c) for c in clouds))
    if num_points is None:
        num_points = m
    else:
        num_points = validate.as_ints([num_points], field="num_points", minimum=1)[0]
        if num_points < m:
            validate.fail("num_points", f">= the largest baseline cloud ({m} points)", num_points)
    return pad_clouds(clouds, num_points, vocab)


# -- the baselines ------------------------------------------------------------
def no_generation(task: Task, *, num_samples: int = 1, num_points: int = 1,
                  vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """No generated geometry: ``f32[N M 4]`` of padding only (p_det = 0, d = ∞)."""
    _check_task(task)
    num_samples = validate.as_ints([num_samples], field="num_samples", minimum=1)[0]
    num_points = validate.as_ints([num_points], field="num_points", minimum=1)[0]
    return pad_clouds([np.zeros((0, 4), np.float32)] * num_samples, num_points, vocab)


def sample_in_polygon(polygon: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points uniform in a convex polygon by rejection from its bounding box.

    Returns:
      f64[count 2].
    """
    poly = np.asarray(polygon, np.float64)
    lo, hi = poly.min(0), poly.max(0)
    out = np.empty((0, 2))
    while len(out) < count:
        cand = rng.uniform(lo, hi, size=(2 * (count - len(out)) + 16, 2))
        out = np.concatenate([out, cand[_inside_polygon(cand, poly)]])
    return out[:count]


def uniform_random(task: Task, *, num_samples: int = 100, seed: int = 0, height: str = "rule", size="class",
                   spacing: float = BOX_SPACING, num_points: int | None = None,
                   vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Uniform-random hidden-volume baseline: one class-sized box per world, no GT input.

    xy centre uniform in :func:`uniform_polygon` (the hidden polygon, else the
    search polygon); the box bottom by the height rule (module docstring),
    drawn uniformly where the rule leaves a range.

    Args:
      task: needs ``search_volume`` (and reads ``hidden_polygon`` when present).
      num_samples: K boxes / worlds (paper: 100).
      seed: numpy ``default_rng`` seed.
      height: ``"rule"`` | ``"volume"`` | ``"gt_leaky"``.
      size: ``"class"`` | ``"gt_leaky"`` | (sx, sy, sz).
      spacing: box rendering step.
      num_points: pad M to this (default: the largest cloud).

    Returns:
      f32[K M 4].
    """
    _check_task(task, "search_volume")
    _check_height(height)
    k = validate.as_ints([num_samples], field="num_samples", minimum=1)[0]
    seed = validate.as_ints([seed], field="seed", minimum=0)[0]
    s = box_size(task, size, vocab=vocab)
    rng = np.random.default_rng(seed)
    xy = sample_in_polygon(uniform_polygon(task), k, rng)
    lo, hi = _z_bottom_range(task, float(s[2]), height, vocab)
    zb = rng.uniform(lo, hi, size=k) if hi > lo else np.full(k, lo)
    clouds = [render_box(box_at(xy[i], s, zb[i]), task.label, spacing=spacing) for i in range(k)]
    return _pack(clouds, num_points=num_points, vocab=vocab)


def centroid_box(task: Task, *, height: str = "rule", size="class", spacing: float = BOX_SPACING, num_samples: int = 1,
                 num_points: int | None = None, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Class-sized box at :attr:`SearchVolume.centroid` (polygon area centroid), height by the rule.

    Returns:
      f32[1 M 4] (or ``num_samples`` copies).
    """
    _check_task(task, "search_volume")
    c = task.search_volume.centroid
    box = target_box_at(task, c[:2], height=height, size=size, vocab=vocab)
    return _pack([render_box(box, task.label, spacing=spacing)], num_samples=num_samples,
                 num_points=num_points, vocab=vocab)


def frontier_point(polygon: np.ndarray, doorway) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on a CCW convex polygon's boundary to ``doorway`` and the
    inward unit normal of the edge it lies on (ties: the first edge).

    Returns:
      ``(q f64[2], n f64[2])``.
    """
    a = np.asarray(polygon, np.float64)
    b = np.roll(a, -1, axis=0)
    p = np.asarray(doorway, np.float64)[:2]
    e = b - a
    len2 = np.sum(e * e, axis=1)
    t = np.clip(np.sum((p - a) * e, axis=1) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    q = a + t[:, None] * e
    j = int(np.argmin(np.sum((q - p) ** 2, axis=1)))
    n = np.array([-e[j, 1], e[j, 0]]) / math.sqrt(len2[j])     # left normal = inward for CCW
    return q[j], n


def frontier_box(task: Task, *, doorway=None, height: str = "rule", size="class", spacing: float = BOX_SPACING,
                 num_samples: int = 1, num_points: int | None = None,
                 vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Doorway-side frontier box (module docstring for the definition).

    Args:
      task: needs ``search_volume`` and (unless ``doorway``) ``start``.
      doorway: f[2] doorway point; default ``task.start[:2]``.

    Returns:
      f32[1 M 4] (or ``num_samples`` copies).
    """
    _check_task(task, "search_volume")
    if doorway is None:
        _check_task(task, "start")
        doorway = task.start[:2]
    d = np.asarray(doorway, np.float64)
    if d.shape not in ((2,), (3,)) or not np.isfinite(d).all():
        validate.fail("doorway", "a finite [x, y] point", doorway)
    q, n = frontier_point(task.search_volume.polygon, d)
    w = box_size(task, size, vocab=vocab)[:2]
    h = 0.5 * (abs(n[0]) * w[0] + abs(n[1]) * w[1])
    box = target_box_at(task, q + n * h, height=height, size=size, vocab=vocab)
    return _pack([render_box(box, task.label, spacing=spacing)], num_samples=num_samples,
                 num_points=num_points, vocab=vocab)


def object_everywhere(task: Task, *, spacing: float = FILL_SPACING, num_samples: int = 1,
                      num_points: int | None = None, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """The queried label on a regular grid filling the search volume.

    Returns:
      f32[1 M 4] (or ``num_samples`` copies).
    """
    _check_task(task, "search_volume")
    return _pack([fill_volume(task.search_volume, [task.label], spacing=spacing)], num_samples=num_samples,
                 num_points=num_points, vocab=vocab)


def everything_everywhere(task: Task, *, spacing: float = FILL_SPACING, num_samples: int = 1,
                          num_points: int | None = None, vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Every object class of ``vocab`` on the grid filling the search volume.

    Returns:
      f32[1 M 4] with ``|O|`` copies of the grid (or ``num_samples`` copies).
    """
    _check_task(task, "search_volume")
    return _pack([fill_volume(task.search_volume, vocab.object_labels, spacing=spacing)],
                 num_samples=num_samples, num_points=num_points, vocab=vocab)


def gt_oracle(task: Task, *, spacing: float = BOX_SPACING, num_samples: int = 1, num_points: int | None = None,
              vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """The GT oracle (module docstring).

    Returns:
      f32[1 M 4] (or ``num_samples`` copies).
    """
    _check_task(task)
    cloud = task.gt_points
    parts = []
    if cloud is not None:
        cloud = cloud[cloud[:, 3] != vocab.pad].astype(np.float32)
        parts.append(cloud)
    if cloud is None or not np.any(cloud[:, 3] == task.label):
        parts.append(render_box(task.gt_boxes[0], task.label, spacing=spacing))
    return _pack([np.concatenate(parts)], num_samples=num_samples, num_points=num_points, vocab=vocab)


__all__ = ["render_box", "fill_volume", "target_box_at", "box_size", "box_at", "uniform_polygon", "pool_seeds",
           "CLASS_SIZES", "FLOOR_STANDING", "DETERMINISTIC", "sample_in_polygon", "frontier_point",
           "no_generation", "uniform_random", "centroid_box", "frontier_box", "object_everywhere",
           "everything_everywhere", "gt_oracle"]
