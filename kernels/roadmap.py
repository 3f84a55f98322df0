"""PRM roadmap in C_F and every-edge × every-world validity bits (issue 3 §3).

* Nodes: positions drawn uniformly on free-floor cells (cells with floor
  points in at least one world that lie entirely inside the convex search
  polygon; uniform cell, then uniform inside the cell), headings uniform in
  ``[−π, π)``. ``oversample`` times more candidates than nodes are drawn and
  those free in at least one world are kept first (in draw order), so few
  nodes are wasted on poses that collide everywhere. Deterministic from the
  PRNG key. The start is node 0.
* Distance (OMPL's SE(2) default): ``‖Δxy‖ + w_rot·|wrap(Δθ)|`` with
  ``w_rot = 0.5`` m/rad. Each node is joined to its ``k`` nearest; the host
  makes the edge list undirected and unique (``i < j``).
* Interpolation: an edge ``a → b`` is checked at ``n + 1`` poses
  ``a + t·(b − a)`` with ``t = i/n`` (heading along the shortest rotation,
  wrapped to ``[−π, π)``) and ``n = max(1, ceil(‖Δxy‖/0.05),
  ceil(|Δθ|/0.10))``; padded steps repeat the end pose.
* Edge bits ``u32[E W]``: bit n of word w is world ``32w + n`` free at
  every interpolated pose (C-space verdicts, sound). Pad edges and pad
  worlds have 0 bits.
* Goal bits ``u32[V W]``: the node's centre is within ``radius`` (0.25 m)
  in the xy-plane of a target cell of that world (a voxel column holding a
  point with the queried label at any height), measured to the cell's
  square: ``dist((x, y), cell) ≤ radius``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from kernels.occupancy import world_mask_words

ROT_WEIGHT = 0.5


def wrap_angle(theta):
    """Wraps angles to ``[−π, π)``."""
    return jnp.mod(theta + math.pi, 2 * math.pi) - math.pi


def se2_distance(a, b, *, rot_weight=ROT_WEIGHT):
    """``‖Δxy‖ + w_rot·|wrap(Δθ)|`` for poses ``a, b: f32[... 3]`` (broadcast)."""
    dxy = b[..., :2] - a[..., :2]
    return jnp.sqrt(jnp.sum(dxy * dxy, -1)) + rot_weight * jnp.abs(wrap_angle(b[..., 2] - a[..., 2]))


def sample_nodes(key, floor_cells, origin, *, num, voxel):
    """Draws PRM configurations on free-floor cells.

    Args:
      key: PRNG key.
      floor_cells: bool[H W] C_F cells (floor in some world, inside polygon).
      origin: i32[2] voxel index of cell (0, 0).
      num: static number of candidates.
      voxel: static voxel edge in metres.

    Returns:
      f32[num 3] poses ``(x, y, θ)``.
    """
    h, w = floor_cells.shape
    k_cell, k_xy, k_th = jax.random.split(key, 3)
    # inverse-CDF draw of a uniform free-floor cell (O(num log HW), no [num HW] noise)
    cdf = jnp.cumsum(floor_cells.reshape(-1).astype(jnp.int32))
    r = jax.random.randint(k_cell, (num,), 0, jnp.maximum(cdf[-1], 1))
    flat = jnp.searchsorted(cdf, r, side="right").astype(jnp.int32)
    ij = jnp.stack([flat // w, flat % w], -1) + origin[None, :]
    u = jax.random.uniform(k_xy, (num, 2), minval=0.0, maxval=1.0)
    # keep strictly inside the cell so the pose's cell is the drawn cell
    xy = (ij.astype(jnp.float32) + 1e-3 + (1 - 2e-3) * u) * voxel
    th = jax.random.uniform(k_th, (num,), minval=-math.pi, maxval=math.pi)
    return jnp.concatenate([xy, th[:, None]], -1)


def select_nodes(start, candidates, coll_words, *, num_nodes, num_worlds):
    """Node 0 = start, then the first candidates free in some world.

    Args:
      start: f32[3] start pose.
      candidates: f32[C 3] candidate poses in draw order.
      coll_words: u32[C Wd] their collision words.
      num_nodes: static V (V − 1 <= C).
      num_worlds: static N.

    Returns:
      f32[V 3] nodes.
    """
    free = (~coll_words & world_mask_words(num_worlds=num_worlds)) != 0
    score = jnp.any(free, -1)
    order = jnp.argsort(~score, stable=True)[: num_nodes - 1]
    return jnp.concatenate([start[None, :], candidates[order]], 0)


def knn(nodes, *, k, rot_weight=ROT_WEIGHT):
    """k nearest neighbours under :func:`se2_distance` (self excluded).

    Args:
      nodes: f32[V 3] with headings in ``[−π, π)`` (so ``|Δθ| < 2π`` and
        ``|wrap(Δθ)| = min(|Δθ|, 2π − |Δθ|)``, cheaper than a modulo).
      k: static number of neighbours.
      rot_weight: metres per radian (traced).

    Returns:
      i32[V k] neighbour indices, nearest first.
    """
    v = nodes.shape[0]
    dxy = nodes[:, None, :2] - nodes[None, :, :2]
    dth = jnp.abs(nodes[:, None, 2] - nodes[None, :, 2])
    d = jnp.sqrt(jnp.sum(dxy * dxy, -1)) + rot_weight * jnp.minimum(dth, 2 * math.pi - dth)
    d = jnp.where(jnp.eye(v, dtype=bool), jnp.inf, d)
    _, idx = jax.lax.top_k(-d, k)
    return idx.astype(jnp.int32)


def edge_steps(a, b, *, trans_step, rot_step):
    """i32[...]: interpolation intervals n of edges ``a → b`` (see module doc)."""
    dxy = b[..., :2] - a[..., :2]
    dist = jnp.sqrt(jnp.sum(dxy * dxy, -1))
    dth = jnp.abs(wrap_angle(b[..., 2] - a[..., 2]))
    n = jnp.maximum(jnp.ceil(dist / trans_step), jnp.ceil(dth / rot_step))
    return jnp.maximum(n, 1).astype(jnp.int32)


def interpolate(a, b, n, *, steps):
    """Interpolated poses of one edge.

    Args:
      a, b: f32[3] end poses.
      n: i32 number of intervals (``<= steps − 1``).
      steps: static number of returned poses S.

    Returns:
      f32[S 3]: pose i at ``t = min(i, n)/n``; headings wrapped.
    """
    t = jnp.minimum(jnp.arange(steps), n).astype(jnp.float32) / n.astype(jnp.float32)
    dth = wrap_angle(b[2] - a[2])
    xy = a[None, :2] + t[:, None] * (b[None, :2] - a[None, :2])
    th = wrap_angle(a[2] + t * dth)
    return jnp.concatenate([xy, th[:, None]], -1)


def edge_poses(nodes, edges, *, steps, trans_step, rot_step):
    """f32[E S 3] interpolated poses of every edge (``edges: i32[E 2]``)."""
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    n = edge_steps(a, b, trans_step=trans_step, rot_step=rot_step)
    return jax.vmap(lambda x, y, m: interpolate(x, y, m, steps=steps))(a, b, n)


def edge_free_words(nodes, edges, edge_mask, *, check, steps, trans_step, rot_step, num_worlds, block=4096):
    """Every edge × every world: packed "free along the whole edge" bits.

    Args:
      nodes: f32[V 3] roadmap poses.
      edges: i32[E 2] node pairs (E a multiple of ``block``).
      edge_mask: bool[E] real (True) vs pad edges.
      check: pose checker ``f32[... 3] -> u32[... Wd]`` (bit set: may
        collide), e.g. :func:`kernels.collision.exact_collision_words` or
        :func:`kernels.collision.collision_words` with its arrays bound.
      steps: static poses per edge S (>= max n + 1).
      trans_step, rot_step: interpolation steps (metres, radians; traced).
      num_worlds: static N.
      block: static edges per block (bounds the working set).

    Returns:
      u32[E Wd]: bit set when the world is free at every checked pose.
    """
    e = edges.shape[0]
    valid = world_mask_words(num_worlds=num_worlds)

    def one_block(args):
        ed, m = args
        poses = edge_poses(nodes, ed, steps=steps, trans_step=trans_step, rot_step=rot_step)
        words = check(poses)
        hit = jax.lax.reduce(words, jnp.uint32(0), jax.lax.bitwise_or, (1,))
        return jnp.where(m[:, None], ~hit & valid, jnp.uint32(0))

    blocks = (edges.reshape(e // block, block, 2), edge_mask.reshape(e // block, block))
    return jax.lax.map(one_block, blocks).reshape(e, -1)


def goal_words(nodes, target, origin, *, radius, voxel, window):
    """Packed per-world goal bits of nodes.

    Args:
      nodes: f32[V 3] poses.
      target: u32[H W Wd] packed target cells (any height) of N worlds.
      origin: i32[2] voxel index of cell (0, 0).
      radius: goal radius in metres (traced), 0.25 by default upstream.
      voxel: static voxel edge.
      window: static half-width in cells of the searched neighbourhood
        (``>= ceil(radius / voxel) + 1``).

    Returns:
      u32[V Wd]: bit n set when ``dist(node xy, target cell) <= radius``.
    """
    h, w, _ = target.shape
    ci = jnp.floor(nodes[:, 0] / voxel).astype(jnp.int32) - origin[0]
    cj = jnp.floor(nodes[:, 1] / voxel).astype(jnp.int32) - origin[1]
    off = jnp.arange(-window, window + 1, dtype=jnp.int32)
    ii = ci[:, None, None] + off[None, :, None]
    jj = cj[:, None, None] + off[None, None, :]
    lo_x = (ii + origin[0]).astype(jnp.float32) * voxel
    lo_y = (jj + origin[1]).astype(jnp.float32) * voxel
    gx = jnp.maximum(jnp.maximum(lo_x - nodes[:, 0, None, None], nodes[:, 0, None, None] - lo_x - voxel), 0.0)
    gy = jnp.maximum(jnp.maximum(lo_y - nodes[:, 1, None, None], nodes[:, 1, None, None] - lo_y - voxel), 0.0)
    near = (gx * gx + gy * gy <= radius * radius) & (ii >= 0) & (ii < h) & (jj >= 0) & (jj < w)
    words = target[jnp.clip(ii, 0, h - 1), jnp.clip(jj, 0, w - 1)]  # [V D D Wd]
    words = jnp.where(near[..., None], words, jnp.uint32(0))
    return jax.lax.reduce(words, jnp.uint32(0), jax.lax.bitwise_or, (1, 2))
