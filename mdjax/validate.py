"""Eager, host-side validation. Every check raises ``ValueError`` naming the field.

These run before any jit boundary: kernels never check values.

Coordinates (points, boxes, polygons, poses) must be finite and within
``±COORD_LIMIT`` metres of the origin: a building-scale bound that keeps
float32 resolution at about a millimetre and every grid index in range. A
value beyond it is a unit or export error, refused with its index rather
than computed into an overflow or a silently dropped number.
"""

from __future__ import annotations

import math
from typing import NoReturn, Sequence

import numpy as np

from mdjax.vocab import DEFAULT_VOCAB, Vocabulary


#: Largest accepted |coordinate| in metres (see the module docstring).
COORD_LIMIT = 1.0e4


def fail(field: str, expected: str, actual) -> NoReturn:
    """Raises ``ValueError("<field>: expected <expected>, got <actual>")``."""
    raise ValueError(f"{field}: expected {expected}, got {actual}")


def _float_array(values, field: str, expected: str) -> np.ndarray:
    """``np.asarray(values, float64)``, with a bad entry (a string, a ragged list) refused by name."""
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        fail(field, expected, f"{values!r:.200} ({e})")


def _check_bound(arr: np.ndarray, field: str) -> None:
    far = np.abs(arr) > COORD_LIMIT
    if far.any():
        idx = tuple(int(i) for i in np.argwhere(far)[0])
        fail(field, f"coordinates within +-{COORD_LIMIT:g} m (validate.COORD_LIMIT)",
             f"{float(arr[idx]):g} at index {idx}")


def _points_fast_ok(arr: np.ndarray, vocab: Vocabulary) -> bool:
    """True only for arrays :func:`as_points` accepts, in four reductions and one integer copy of the
    labels (its full checks make ~8 passes with temporaries: 65 ms for 100 worlds of 20 000 points,
    this ~13 ms):
    every coordinate, padding rows included, finite and within the bound (a NaN fails the comparisons),
    labels integral and in ``[pad, num_labels)`` with ``pad = -1`` (so exactly ``{-1} ∪ [0, L)``).
    False sends the array through the full checks, which name the first offending entry."""
    if vocab.pad != -1 or arr.size == 0 or vocab.num_labels > COORD_LIMIT:
        return False
    # over all four columns, contiguous (4x faster than the strided xyz view): labels in [-1, L) with
    # L <= COORD_LIMIT cannot move either bound past the limit
    lo, hi = float(np.min(arr)), float(np.max(arr))
    if not (-COORD_LIMIT <= lo and hi <= COORD_LIMIT):
        return False
    lab = arr[..., 3]
    lmin, lmax = float(np.min(lab)), float(np.max(lab))
    if not (-1.0 <= lmin and lmax < vocab.num_labels):
        return False
    return bool(np.array_equal(lab.astype(np.int32), lab))


def as_points(points, *, field: str = "points", ranks: Sequence[int] = (2, 3, 4),
              vocab: Vocabulary = DEFAULT_VOCAB) -> np.ndarray:
    """Checks a padded point array and returns it as float32 numpy.

    Accepts ``[M 4]``, ``[N M 4]`` or ``[T N M 4]`` (as allowed by ``ranks``).
    Requires: a real floating or integer dtype, last axis 4, no empty axis,
    every coordinate finite (padding rows included), labels integral and in
    ``{vocab.pad} ∪ [0, vocab.num_labels)``.
    """
    arr = np.asarray(points)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        fail(field, "a float32 array", f"dtype {arr.dtype}")
    if arr.ndim not in ranks:
        fail(field, f"rank in {tuple(ranks)} with last axis 4 (x, y, z, label)", f"shape {arr.shape}")
    if arr.shape[-1] != 4:
        fail(field, "last axis of size 4 (x, y, z, label)", f"shape {arr.shape}")
    names = {1: "M", 2: "N", 3: "T"}
    for ax in range(arr.ndim - 1):
        if arr.shape[ax] == 0:
            name = names.get(arr.ndim - 1 - ax, f"axis {ax}")
            fail(f"{field}.shape[{ax}] ({name})", "at least 1", f"shape {arr.shape}")
    arr = arr.astype(np.float32, copy=False)
    if _points_fast_ok(arr, vocab):
        return arr
    finite = np.isfinite(arr)
    if not finite.all():
        idx = tuple(int(i) for i in np.argwhere(~finite)[0])
        fail(field, "finite coordinates and labels", f"{arr[idx]} at index {idx}")
    lab = arr[..., 3]
    real = lab != vocab.pad
    _check_bound(np.where(real[..., None], arr[..., :3], 0.0), field)
    if not np.all(lab == np.round(lab)):
        idx = tuple(int(i) for i in np.argwhere(lab != np.round(lab))[0])
        fail(f"{field}[..., 3] (label)", "integer labels", f"{lab[idx]} at index {idx}")
    bad = (lab != vocab.pad) & ((lab < 0) | (lab >= vocab.num_labels))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        fail(f"{field}[..., 3] (label)", f"a label in {{{vocab.pad}}} ∪ [0, {vocab.num_labels - 1}]",
             f"{lab[idx]} at index {idx}")
    return arr


def as_boxes(boxes, *, field: str = "gt_boxes") -> np.ndarray:
    """``[G 6]`` AABBs ``(xmin, ymin, zmin, xmax, ymax, zmax)`` with min ≤ max, finite."""
    arr = _float_array(boxes, field, "[xmin, ymin, zmin, xmax, ymax, zmax] numbers")
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[-1] != 6 or arr.shape[0] == 0:
        fail(field, "a non-empty list of [xmin, ymin, zmin, xmax, ymax, zmax]", f"shape {arr.shape}")
    if not np.isfinite(arr).all():
        fail(field, "finite box coordinates", arr.tolist())
    _check_bound(arr, field)
    bad = arr[:, :3] > arr[:, 3:]
    if bad.any():
        g, a = (int(i) for i in np.argwhere(bad)[0])
        fail(f"{field}[{g}]", f"min <= max on axis {'xyz'[a]}", arr[g].tolist())
    return arr.astype(np.float32)


def as_polygon(polygon, *, field: str = "search_volume.polygon") -> np.ndarray:
    """A convex polygon ``[P 2]`` (P ≥ 3), returned counter-clockwise.

    Convex means: a *simple* polygon (no two non-adjacent edges meet; this
    refuses a pentagram, whose turns all have one sign) whose turns all have
    the same direction (collinear vertices allowed).
    """
    arr = _float_array(polygon, field, "[[x, y], ...] numbers")
    if arr.ndim != 2 or arr.shape[-1] != 2 or arr.shape[0] < 3:
        fail(field, "at least 3 [x, y] vertices", f"shape {arr.shape}")
    if not np.isfinite(arr).all():
        fail(field, "finite vertices", arr.tolist())
    _check_bound(arr, field)
    nxt = np.roll(arr, -1, axis=0)
    area2 = float(np.sum(arr[:, 0] * nxt[:, 1] - nxt[:, 0] * arr[:, 1]))
    if abs(area2) < 1e-12:
        fail(field, "a polygon with non-zero area", arr.tolist())
    if area2 < 0:
        arr = arr[::-1].copy()
    p = len(arr)
    scale = max(float(np.abs(arr).max()), 1.0)
    e1 = np.roll(arr, -1, axis=0) - arr
    if (np.hypot(e1[:, 0], e1[:, 1]) <= 1e-12 * scale).any():
        i = int(np.argmax(np.hypot(e1[:, 0], e1[:, 1]) <= 1e-12 * scale))
        fail(field, "distinct consecutive vertices", f"vertex {i} repeated at {arr[i].tolist()}")
    e2 = np.roll(e1, -1, axis=0)
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    tol = 1e-9 * scale * scale
    if (cross < -tol).any():
        fail(field, "a convex polygon", f"a reflex vertex at {arr[(int(np.argmax(cross < -tol)) + 1) % p].tolist()}")
    # all turns left also holds for a star (a pentagram turns 4*pi in total): a simple
    # polygon with no right turn turns exactly 2*pi (a 180-degree spike adds pi)
    dot = e1[:, 0] * e2[:, 0] + e1[:, 1] * e2[:, 1]
    turning = float(np.sum(np.arctan2(cross, dot)))
    if abs(turning - 2 * math.pi) > 1e-6:
        fail(field, "a simple convex polygon (no self-intersection; total turn 360 degrees)",
             f"a polygon turning {math.degrees(turning):.0f} degrees: {arr.tolist()}")
    return arr.astype(np.float32)


def as_z_range(z, *, field: str = "search_volume.z") -> np.ndarray:
    arr = _float_array(z, field, "[zmin, zmax] numbers")
    if arr.shape != (2,) or not np.isfinite(arr).all() or arr[0] > arr[1]:
        fail(field, "[zmin, zmax] with zmin <= zmax", z)
    _check_bound(arr, field)
    return arr.astype(np.float32)


def as_ints(values, *, field: str, minimum: int = 1, maximum: int | None = None) -> tuple[int, ...]:
    """A non-empty list of integers within ``[minimum, maximum]``."""
    try:
        vals = tuple(int(v) for v in values)
        if any(float(v) != int(v) for v in values):
            raise TypeError
    except (TypeError, ValueError):
        fail(field, "a list of integers", values)
    if not vals:
        fail(field, "at least one value", values)
    for v in vals:
        if v < minimum or (maximum is not None and v > maximum):
            rng = f"[{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
            fail(field, f"integers in {rng}", v)
    return vals


def as_floats(values, *, field: str, minimum: float = -math.inf) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        fail(field, "a list of numbers", values)
    if not vals:
        fail(field, "at least one value", values)
    for v in vals:
        if not math.isfinite(v) or v < minimum:
            fail(field, f"finite numbers >= {minimum}", v)
    return vals


def as_delta(delta, *, field: str = "delta") -> float:
    try:
        d = float(delta)
    except (TypeError, ValueError):
        fail(field, "a number in (0, 1)", delta)
    if not 0.0 < d < 1.0:
        fail(field, "a number in (0, 1)", delta)
    return d


def as_unit(value, *, field: str) -> float:
    """A number in the closed unit interval [0, 1] (a gate threshold, a mixture weight)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        fail(field, "a number in [0, 1]", repr(value))
    if not 0.0 <= v <= 1.0:
        fail(field, "a number in [0, 1]", repr(value))
    return v


def as_positive(value, *, field: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        fail(field, "a positive number", value)
    if not (math.isfinite(v) and v > 0):
        fail(field, "a positive finite number", value)
    return v
