"""Semantic KL ``D_sem`` between room–object distributions (SPEC §4, paper
eq. ``semantic_label_kl_main``).

For room types r ∈ R and object classes o ∈ O (the ten target classes)::

    p_{r,α}(o) = (c_{r,o} + α) / (Σ_{o'} c_{r,o'} + α |O|)          (α = 1)
    KL_r       = Σ_o p^GT_{r,α}(o) log(p^GT_{r,α}(o) / p^model_{r,α}(o))   (nats)
    D_sem      = (1/|R'|) Σ_{r ∈ R'} KL_r

with ``R'`` the rooms present in the evaluation (``room_mask``).

Which counts (a choice, written down here): the paper smooths GT counts
``n^GT_{r,o}`` and per-query model scores ``s_{r,o}`` (the VLM's
crop-conditioned score, a probability per query). For generated worlds we use
the same scale — one unit per task and class:

* model: ``c^model_{r,o} = Σ_{t: room(t) = r} q̂_t(o)`` with
  ``q̂_t(o) = (1/N) Σ_i 1[class o present in w_t^i]`` the per-sample
  *presence* rate of class o among task t's worlds (:func:`presence_rates`);
  each task contributes at most 1 per class, like a VLM score;
* GT: ``c^GT_{r,o} = Σ_{t: room(t) = r} g_t(o)`` with ``g_t(o) ∈ {0, 1}`` GT
  presence (e.g. :func:`presence` of the GT room cloud, or the dataset's
  room–object presence flags). A VLM score table ``s_{t,o}`` can be passed in
  the model slot unchanged.

Deduplicate contexts (one crop shared by several instance tasks) before
summing if each context should count once.

Reference: a *uniform object prior* (``p^model_r(o) = 1/|O|``) gives
``D_sem^unif = mean_r KL(p^GT_r ‖ U)`` (:func:`d_sem_uniform`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mdjax_kernels.common import labels as _labels
from mdjax_kernels.common import valid_mask

#: The ten target-class labels of the default vocabulary (1..10).
DEFAULT_OBJECT_LABELS = tuple(range(1, 11))


def presence(points, *, object_labels=DEFAULT_OBJECT_LABELS):
    """Which classes appear in one world.

    Args:
      points: f32[... M 4] worlds, label last; pad label −1.
      object_labels: static tuple of the |O| class labels (columns of the output).

    Returns:
      bool[... O] ``1[∃ valid point with label o]``.
    """
    lab = jnp.where(valid_mask(points), _labels(points), -1)          # [... M]
    classes = jnp.asarray(object_labels, jnp.int32)                   # [O]
    return jnp.any(lab[..., :, None] == classes, axis=-2)


def presence_rates(points, *, object_labels=DEFAULT_OBJECT_LABELS):
    """Per-task class presence rate ``q̂_t(o) = (1/N) Σ_i 1[o ∈ w_t^i]``.

    Args:
      points: f32[... N M 4] worlds (N the sample axis).
      object_labels: static tuple of class labels.

    Returns:
      f32[... O] in [0, 1].
    """
    return jnp.mean(presence(points, object_labels=object_labels).astype(jnp.float32), axis=-2)


def room_counts(values, room, *, num_rooms: int):
    """Sums per-task class values into per-room counts.

    ``c_{r,o} = Σ_t 1[room_t = r] · values_{t,o}`` (a one-hot contraction, so
    it is jittable and exact).

    Args:
      values: f32[T O] per-task class values (presence rates / flags / scores).
      room: i32[T] room index in [0, num_rooms) per task (out-of-range rows
        contribute nothing).
      num_rooms: static number of room types |R|.

    Returns:
      f32[R O] counts.
    """
    onehot = jax.nn.one_hot(room, num_rooms, dtype=jnp.float32)     # [T R]
    return onehot.T @ values.astype(jnp.float32)


def rooms_present(room, *, num_rooms: int):
    """``bool[R]``: rooms with at least one task (the default ``room_mask``)."""
    return jnp.sum(jax.nn.one_hot(room, num_rooms, dtype=jnp.float32), axis=0) > 0


def smoothed(counts, *, alpha=1.0):
    """Additive (Laplace) smoothing: ``(c + α) / (Σ c + α |O|)`` per row.

    Args:
      counts: f32[... O] non-negative counts.
      alpha: smoothing pseudo-count α > 0 (traced).

    Returns:
      f32[... O] rows summing to 1.
    """
    c = counts.astype(jnp.float32) + alpha
    return c / jnp.sum(c, axis=-1, keepdims=True)


def kl(p, q):
    """``KL(p ‖ q) = Σ_o p_o log(p_o / q_o)`` in nats, with ``0 log 0 = 0``.

    Args:
      p: f32[... O] distribution; q: f32[... O] distribution (q > 0 where p > 0).

    Returns:
      f32[...].
    """
    pos = p > 0
    ratio = jnp.where(pos, p, 1.0) / jnp.where(pos, q, 1.0)
    return jnp.sum(jnp.where(pos, p * jnp.log(ratio), 0.0), axis=-1)


def kl_by_room(gt_counts, model_counts, *, alpha=1.0):
    """Per-room ``KL(p^GT_{r,α} ‖ p^model_{r,α})`` (the "semantic KL by room" figure).

    Args:
      gt_counts: f32[R O] GT room–object counts.
      model_counts: f32[R O] model room–object counts (same scale, see module).
      alpha: smoothing α (default 1).

    Returns:
      f32[R] in nats.
    """
    return kl(smoothed(gt_counts, alpha=alpha), smoothed(model_counts, alpha=alpha))


def d_sem(gt_counts, model_counts, room_mask, *, alpha=1.0):
    """``D_sem = (1/|R'|) Σ_{r ∈ R'} KL(p^GT_{r,α} ‖ p^model_{r,α})``.

    Args:
      gt_counts: f32[R O] GT counts.
      model_counts: f32[R O] model counts.
      room_mask: bool[R] rooms R' that enter the mean (e.g. :func:`rooms_present`).
      alpha: smoothing α (default 1).

    Returns:
      ``(d, per_room)``: f32[] the mean (NaN when no room is selected) and
      f32[R] the per-room KL, NaN for rooms outside ``room_mask``.
    """
    per_room = kl_by_room(gt_counts, model_counts, alpha=alpha)
    n = jnp.sum(room_mask.astype(jnp.float32))
    total = jnp.sum(jnp.where(room_mask, per_room, 0.0))
    d = jnp.where(n > 0, total / jnp.maximum(n, 1.0), jnp.nan)
    return d, jnp.where(room_mask, per_room, jnp.nan)


def d_sem_uniform(gt_counts, room_mask, *, alpha=1.0):
    """The uniform-object-prior reference: ``D_sem`` with ``p^model_r = 1/|O|``.

    Args:
      gt_counts: f32[R O]; room_mask: bool[R]; alpha: smoothing α.

    Returns:
      ``(d, per_room)`` as in :func:`d_sem`.
    """
    return d_sem(gt_counts, jnp.zeros_like(gt_counts, jnp.float32), room_mask, alpha=alpha)


def d_sem_of_tasks(gt_values, model_values, room, *, num_rooms: int, alpha=1.0):
    """``D_sem`` from per-task class values, with the rooms that have tasks as ``R'``.

    Args:
      gt_values, model_values: f32[T O] per-task GT / model class values (see :func:`room_counts`).
      room: i32[T] room index per task (out of range: counts nowhere).
      num_rooms: static |R|.
      alpha: smoothing α.

    Returns:
      ``(d, per_room, d_uniform, per_room_uniform)``: :func:`d_sem` and :func:`d_sem_uniform`.
    """
    gt_c = room_counts(gt_values, room, num_rooms=num_rooms)
    model_c = room_counts(model_values, room, num_rooms=num_rooms)
    mask = rooms_present(room, num_rooms=num_rooms)
    d, per = d_sem(gt_c, model_c, mask, alpha=alpha)
    du, per_u = d_sem_uniform(gt_c, mask, alpha=alpha)
    return d, per, du, per_u
