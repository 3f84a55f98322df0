"""Per-world spatio-semantic events and detection rates (SPEC §3, paper §3).

Each predicate is written for **one world** ``points: f32[M 4]`` and returns
a scalar ``bool``; batches are lifted with ``vmap``. Rates are means of the
indicators over the world axis N:

* ``p_det = (1/N) Σ_i 1[E_o(w_i) ≠ ∅]`` — some valid point carries label o;
* ``p_det_reg(r) = (1/N) Σ_i 1[E_o(w_i) ∩ r ≠ ∅]`` — some valid point with
  label o lies in the region r.

Regions: an axis-aligned box ``f32[6] (xmin, ymin, zmin, xmax, ymax, zmax)``,
or a convex prism ``polygon f32[P 2]`` (counter-clockwise) × ``z f32[2]``.
Membership is *inclusive* (points on the boundary are inside). Box tests are
exact comparisons; polygon half-plane tests accept points up to ``tol``
(default 1e-5 m) outside an edge line, so that boundary points stay inside
even when XLA fuses the cross product into an FMA (which can round an exact
zero to a tiny negative number).

Polygon padding: a polygon with fewer than the static P vertices is padded by
**repeating its last vertex** (:func:`pad_polygon`). A repeated vertex makes
zero-length edges whose cross product is exactly 0, which passes the
inclusive half-plane test, and the closing edge ``v_{P−1} → v_0`` is then the
polygon's real closing edge — so no mask is needed and padding never changes
a result.

Labels are traced int32 scalars (no recompilation per queried class).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mdjax_kernels.common import label_mask, valid_mask


def pad_polygon(polygon, *, size: int):
    """Pads ``polygon: f32[P 2]`` to ``f32[size 2]`` by repeating its last vertex.

    Args:
      polygon: f32[P 2] vertices (counter-clockwise, convex), P ≤ size.
      size: static target vertex count.

    Returns:
      f32[size 2]; the same point set under :func:`in_convex_prism`.
    """
    polygon = jnp.asarray(polygon, jnp.float32)
    extra = size - polygon.shape[0]
    if extra < 0:
        raise ValueError(f"size: expected >= the polygon's {polygon.shape[0]} vertices, got {size}")
    tail = jnp.broadcast_to(polygon[-1:], (extra, 2))
    return jnp.concatenate([polygon, tail], axis=0)


def in_aabb(xyz, box):
    """Inclusive point-in-box test.

    Args:
      xyz: f32[... 3] points in metres.
      box: f32[6] ``(xmin, ymin, zmin, xmax, ymax, zmax)``, or any shape
        ``f32[... 6]`` broadcastable against ``xyz``'s leading axes.

    Returns:
      bool[...] ``∧_a lo_a ≤ x_a ≤ hi_a``.
    """
    lo, hi = box[..., :3], box[..., 3:]
    return jnp.all((xyz >= lo) & (xyz <= hi), axis=-1)


def in_convex_polygon(xy, polygon, *, tol=1e-5):
    """Inclusive point-in-convex-polygon test by half-planes.

    For a counter-clockwise polygon with edges ``a_j → b_j`` (``b_j = a_{j+1}``,
    cyclic), ``p`` is inside iff ``cross(b_j − a_j, p − a_j) ≥ −tol ‖b_j − a_j‖``
    for all j (signed distance to each edge line ≥ −tol). Padded zero-length
    edges give exactly ``0 ≥ 0``.

    Args:
      xy: f32[... 2] points.
      polygon: f32[P 2] counter-clockwise convex polygon, padded by repeating
        its last vertex (see module docstring).
      tol: boundary tolerance in metres (traced), default 1e-5.

    Returns:
      bool[...].
    """
    a = polygon
    e = jnp.roll(polygon, -1, axis=0) - a                    # [P 2]
    rel = xy[..., None, :] - a                                # [... P 2]
    cross = e[:, 0] * rel[..., 1] - e[:, 1] * rel[..., 0]     # [... P]
    slack = tol * jnp.sqrt(jnp.sum(e * e, axis=-1))           # [P]
    return jnp.all(cross >= -slack, axis=-1)


def in_convex_prism(xyz, polygon, z, *, tol=1e-5):
    """Inclusive point-in-prism test: polygon (xy) × ``[z0, z1]``.

    Args:
      xyz: f32[... 3] points in metres.
      polygon: f32[P 2] counter-clockwise convex floor polygon (padded by
        repeating the last vertex).
      z: f32[2] ``(zmin, zmax)``.
      tol: polygon boundary tolerance in metres (see :func:`in_convex_polygon`).

    Returns:
      bool[...].
    """
    inside_z = (xyz[..., 2] >= z[0]) & (xyz[..., 2] <= z[1])
    return inside_z & in_convex_polygon(xyz[..., :2], polygon, tol=tol)


def _target(points, label):
    """bool[M]: valid rows with the queried label."""
    return valid_mask(points) & label_mask(points, label)


def detected(points, label):
    """``1[E_o(w) ≠ ∅]``: some valid point carries the queried label.

    Args:
      points: f32[M 4] one world, label last; pad label −1.
      label: i32[] queried class label (traced).

    Returns:
      bool[].
    """
    return jnp.any(_target(points, label))


def detected_in_aabb(points, label, box):
    """``1[E_o(w) ∩ box ≠ ∅]`` for an axis-aligned box.

    Args:
      points: f32[M 4] one world.
      label: i32[] queried class label.
      box: f32[6] region ``(xmin, ymin, zmin, xmax, ymax, zmax)``.

    Returns:
      bool[].
    """
    return jnp.any(_target(points, label) & in_aabb(points[:, :3], box))


def detected_in_prism(points, label, polygon, z):
    """``1[E_o(w) ∩ (polygon × z) ≠ ∅]`` for a convex prism region.

    Args:
      points: f32[M 4] one world.
      label: i32[] queried class label.
      polygon: f32[P 2] counter-clockwise convex polygon (padded by repeating
        its last vertex).
      z: f32[2] ``(zmin, zmax)``.

    Returns:
      bool[].
    """
    return jnp.any(_target(points, label) & in_convex_prism(points[:, :3], polygon, z))


def _rate(indicator):
    return jnp.mean(indicator.astype(jnp.float32))


def p_det(points, label):
    """``p_det = (1/N) Σ_i detected(w_i)``.

    Args:
      points: f32[N M 4] the worlds of one task.
      label: i32[] queried class label.

    Returns:
      f32[] in [0, 1].
    """
    return _rate(jax.vmap(detected, in_axes=(0, None))(points, label))


def p_det_aabb(points, label, box):
    """``p_det_reg`` for an AABB region: ``(1/N) Σ_i detected_in_aabb(w_i)``.

    Args:
      points: f32[N M 4]; label: i32[]; box: f32[6].

    Returns:
      f32[] in [0, 1].
    """
    return _rate(jax.vmap(detected_in_aabb, in_axes=(0, None, None))(points, label, box))


def p_det_prism(points, label, polygon, z):
    """``p_det_reg`` for a convex prism region: ``(1/N) Σ_i detected_in_prism(w_i)``.

    Args:
      points: f32[N M 4]; label: i32[]; polygon: f32[P 2]; z: f32[2].

    Returns:
      f32[] in [0, 1].
    """
    return _rate(jax.vmap(detected_in_prism, in_axes=(0, None, None, None))(points, label, polygon, z))
