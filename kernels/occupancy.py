"""Occupancy grids of sampled worlds for planning (SPEC §5, issue 3 §1).

Grid conventions (stated once, used by :mod:`kernels.collision` and
:mod:`kernels.roadmap`):

* Voxel index in the world frame: ``floor(x / voxel)`` (x, y and z alike), so
  every grid of every world and of the GT room shares one lattice.
* A 2D grid of static shape ``[H W]`` covers voxels ``origin + (i, j)``: cell
  ``(i, j)`` is the square ``[(ox + i)·v, (ox + i + 1)·v) × [(oy + j)·v,
  (oy + j + 1)·v)``. Axis 0 is x, axis 1 is y (not image order). ``origin:
  i32[2]`` is traced, ``shape`` and ``voxel`` are static, so moving a
  volume does not recompile and bucketed shapes bound the recompiles.
* Height band (robot occupancy): valid rows whose label is not the floor
  label and with ``z_lo < z <= z_hi`` (defaults 0.20 m and the robot height,
  floor at z = 0). Everything up to ``z_lo`` (floor points, rugs, floor
  noise) is dropped: the robot base cannot hit it.
* Free floor: cells holding at least one floor-labelled point (any height).
* Points outside the grid are dropped; callers size the grid with a margin
  of at least the robot's circumradius plus the goal radius around the
  search volume, so nothing that can touch a configuration in the volume is
  lost.
* Per-world masks are packed into words: bit ``i`` of word ``w`` is world
  ``32·w + i`` (``u32[... W]``, ``W = ceil(N / 32)``); bits of pad worlds
  (``n >= N``) are 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mdjax_kernels import bitset
from mdjax_kernels.common import labels, valid_mask

WORD = bitset.WORD
num_words = bitset.num_words


def _flat_cells(points, origin, *, shape, voxel):
    """Flat 2D cell index of every row (``H·W`` when outside the grid)."""
    h, w = shape
    ij = jnp.floor(points[..., :2] / voxel).astype(jnp.int32) - origin.astype(jnp.int32)
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < h) & (ij[..., 1] >= 0) & (ij[..., 1] < w)
    return jnp.where(inside, ij[..., 0] * w + ij[..., 1], h * w)


def _scatter(flat, keep, size):
    grid = jnp.zeros((size,), bool)
    return grid.at[jnp.where(keep, flat, size)].set(True, mode="drop")


def band_mask(points, *, floor_label, z_lo, z_hi):
    """Rows that occupy the robot's height band.

    Args:
      points: f32[... M 4] world-frame points, label last; pad label -1.
      floor_label: int label of floor points (traced).
      z_lo: float; rows with ``z <= z_lo`` are dropped (traced).
      z_hi: float; rows with ``z > z_hi`` are dropped (traced).

    Returns:
      bool[... M] ``valid ∧ label ≠ floor ∧ z_lo < z ≤ z_hi``.
    """
    z = points[..., 2]
    return valid_mask(points) & (labels(points) != floor_label) & (z > z_lo) & (z <= z_hi)


def world_grids(points, origin, *, shape, voxel, floor_label, target_label, z_lo, z_hi):
    """Height-band occupancy, floor and target cells of one world.

    Args:
      points: f32[M 4] world-frame points in metres, label last; pad label -1.
      origin: i32[2] voxel index of cell (0, 0).
      shape: static ``(H, W)``.
      voxel: static voxel edge in metres.
      floor_label: int floor label (traced).
      target_label: int queried label (traced); its cells are taken at any
        height. Pass -2 for none.
      z_lo, z_hi: height band in metres (traced), see :func:`band_mask`.

    Returns:
      ``(occupied, floor, target)``, each bool[H W].
    """
    size = shape[0] * shape[1]
    flat = _flat_cells(points, origin, shape=shape, voxel=voxel)
    valid = valid_mask(points)
    lab = labels(points)
    occ = _scatter(flat, band_mask(points, floor_label=floor_label, z_lo=z_lo, z_hi=z_hi), size)
    flo = _scatter(flat, valid & (lab == floor_label), size)
    tgt = _scatter(flat, valid & (lab == target_label), size)
    return occ.reshape(shape), flo.reshape(shape), tgt.reshape(shape)


def occupancy_grids(points, origin, *, shape, voxel, floor_label, target_label, z_lo, z_hi):
    """:func:`world_grids` over N worlds -> three bool[N H W] grids.

    Args:
      points: f32[N M 4] sampled worlds of one task; pad label -1.
      origin: i32[2] voxel index of cell (0, 0) (shared by all worlds).
      (the rest as in :func:`world_grids`)
    """
    fn = lambda p: world_grids(p, origin, shape=shape, voxel=voxel, floor_label=floor_label,
                               target_label=target_label, z_lo=z_lo, z_hi=z_hi)
    return jax.vmap(fn)(points)


def occupancy_3d(points, origin, *, shape, voxel, floor_label, z_lo, z_hi):
    """3D height-band voxel grid of one world.

    Args:
      points: f32[M 4] world-frame points; pad label -1.
      origin: i32[3] voxel index of voxel (0, 0, 0).
      shape: static ``(H, W, Z)``.
      voxel: static voxel edge in metres.
      floor_label, z_lo, z_hi: as in :func:`band_mask` (traced).

    Returns:
      bool[H W Z]: voxel ``(i, j, l)`` holds a band point.
    """
    ijk = jnp.floor(points[..., :3] / voxel).astype(jnp.int32) - origin.astype(jnp.int32)
    dims = jnp.asarray(shape, jnp.int32)
    inside = jnp.all((ijk >= 0) & (ijk < dims), axis=-1)
    flat = (ijk[..., 0] * shape[1] + ijk[..., 1]) * shape[2] + ijk[..., 2]
    size = shape[0] * shape[1] * shape[2]
    keep = inside & band_mask(points, floor_label=floor_label, z_lo=z_lo, z_hi=z_hi)
    return _scatter(jnp.where(inside, flat, size), keep, size).reshape(shape)


def polygon_cells(polygon, origin, *, shape, voxel):
    """Cells lying entirely inside a convex counter-clockwise polygon.

    A cell is inside iff its four corners are (convexity makes this exact),
    so any position drawn inside such a cell lies in the polygon.

    Args:
      polygon: f32[P 2] convex polygon, counter-clockwise, metres.
      origin: i32[2] voxel index of cell (0, 0).
      shape: static ``(H, W)``.
      voxel: static voxel edge in metres.

    Returns:
      bool[H W].
    """
    h, w = shape
    i = (jnp.arange(h + 1) + origin[0]).astype(jnp.float32) * voxel
    j = (jnp.arange(w + 1) + origin[1]).astype(jnp.float32) * voxel
    corners = jnp.stack(jnp.meshgrid(i, j, indexing="ij"), axis=-1)  # [H+1 W+1 2]
    inside = points_in_polygon(corners, polygon)
    return inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]


def points_in_polygon(xy, polygon):
    """bool[...]: ``xy: f32[... 2]`` inside (or on) the convex CCW ``polygon: f32[P 2]``."""
    a = polygon
    e = jnp.roll(polygon, -1, axis=0) - a
    d = xy[..., None, :] - a
    cross = e[:, 0] * d[..., 1] - e[:, 1] * d[..., 0]
    return jnp.all(cross >= -1e-6, axis=-1)


def pack_worlds(mask):
    """Packs a per-world mask whose *first* axis is the world into words.

    Args:
      mask: bool[N ...] one entry per world.

    Returns:
      u32[... W] with bit ``i`` of word ``w`` = ``mask[32·w + i]``; W = ceil(N/32)
      (:func:`mdjax_kernels.bitset.pack` of the mask with the world axis moved last).
    """
    return bitset.pack(jnp.moveaxis(jnp.asarray(mask, bool), 0, -1))


#: Inverse of :func:`pack_worlds`: ``u32[... W]`` -> ``bool[... N]`` (worlds last).
unpack_worlds = bitset.unpack


def world_mask_words(*, num_worlds):
    """u32[W] with the bits of the N real worlds set (pad worlds 0)."""
    return bitset.full(num_worlds=num_worlds)


popcount = bitset.popcount
