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

from mdjax_kernels.occupancy import world_mask_words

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


def pair_distances(nodes, *, rot_weight=ROT_WEIGHT):
    """f32[V V] :func:`se2_distance` between all node pairs, ``inf`` on the diagonal.

    ``nodes: f32[V 3]`` with headings in ``[−π, π)`` (so ``|Δθ| < 2π`` and
    ``|wrap(Δθ)| = min(|Δθ|, 2π − |Δθ|)``, cheaper than a modulo). One
    elementwise pass (a sum over a minor axis of 2 was ~6× slower on XLA:CPU).
    XLA fuses a product that feeds an addition into an FMA, which rounds
    differently; ``max(p, 0) = p`` for these products (all ≥ 0) keeps each
    one rounded on its own, so the values are bit-identical to numpy's
    ``sqrt(dx*dx + dy*dy) + w*min(dth, 2π − dth)`` in float32.
    """
    return row_distances(nodes, jnp.arange(nodes.shape[0], dtype=jnp.int32), rot_weight=rot_weight)


def row_distances(nodes, rows, *, rot_weight=ROT_WEIGHT):
    """f32[R V]: the rows ``rows: i32[R]`` of :func:`pair_distances` (the same values, bit for bit:
    the same elementwise formula on the same operands), ``inf`` where ``rows[r] == j``."""
    x, y, th = nodes[:, 0], nodes[:, 1], nodes[:, 2]
    dx = x[rows][:, None] - x[None, :]
    dy = y[rows][:, None] - y[None, :]
    dth = jnp.abs(th[rows][:, None] - th[None, :])
    sq = jnp.maximum(dx * dx, 0.0) + jnp.maximum(dy * dy, 0.0)
    d = jnp.sqrt(sq) + jnp.maximum(rot_weight * jnp.minimum(dth, 2 * math.pi - dth), 0.0)
    return jnp.where(rows[:, None] == jnp.arange(nodes.shape[0])[None, :], jnp.inf, d)


def knn(nodes, *, k, rot_weight=ROT_WEIGHT):
    """k nearest neighbours under :func:`se2_distance` (self excluded; ties: the lower index first).

    Args:
      nodes: f32[V 3] with headings in ``[−π, π)``.
      k: static number of neighbours.
      rot_weight: metres per radian (traced).

    Returns:
      i32[V k] neighbour indices, nearest first.
    """
    return knn_rows(nodes, jnp.arange(nodes.shape[0], dtype=jnp.int32), k=k, rot_weight=rot_weight)


def knn_rows(nodes, rows, *, k, rot_weight=ROT_WEIGHT):
    """i32[R k]: the rows ``rows: i32[R]`` of :func:`knn` (rows are independent: a row split over
    devices gives the same neighbours)."""
    _, idx = jax.lax.top_k(-row_distances(nodes, rows, rot_weight=rot_weight), k)
    return idx.astype(jnp.int32)


def edge_steps(a, b, *, trans_step, rot_step):
    """i32[...]: interpolation intervals n of edges ``a → b`` (see module doc)."""
    dxy = b[..., :2] - a[..., :2]
    dist = jnp.sqrt(jnp.sum(dxy * dxy, -1))
    dth = jnp.abs(wrap_angle(b[..., 2] - a[..., 2]))
    n = jnp.maximum(jnp.ceil(dist / trans_step), jnp.ceil(dth / rot_step))
    return jnp.maximum(n, 1).astype(jnp.int32)


def interpolate(a, b, n, *, steps, offset=0):
    """Interpolated poses of one edge.

    Args:
      a, b: f32[3] end poses.
      n: i32 number of intervals.
      steps: static number of returned poses S.
      offset: i32 index of the first returned pose (traced; chunks of an edge).

    Returns:
      f32[S 3]: pose ``i`` at ``t = min(offset + i, n)/n``; headings wrapped.
    """
    t = jnp.minimum(offset + jnp.arange(steps), n).astype(jnp.float32) / n.astype(jnp.float32)
    dth = wrap_angle(b[2] - a[2])
    xy = a[None, :2] + t[:, None] * (b[None, :2] - a[None, :2])
    th = wrap_angle(a[2] + t * dth)
    return jnp.concatenate([xy, th[:, None]], -1)


def edge_poses(nodes, edges, *, steps, trans_step, rot_step):
    """f32[E S 3] interpolated poses of every edge (``edges: i32[E 2]``)."""
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    n = edge_steps(a, b, trans_step=trans_step, rot_step=rot_step)
    return jax.vmap(lambda x, y, m: interpolate(x, y, m, steps=steps))(a, b, n)


def edge_free_words(nodes, edges, edge_mask, chunk_edge, chunk_start, edge_chunks, *, check, chunk, trans_step,
                    rot_step, num_worlds, block=256):
    """Every edge × every world: packed "free along the whole edge" bits.

    An edge's ``n + 1`` poses are checked in chunks of ``chunk`` consecutive
    poses (the last chunk repeats the end pose), so short and long edges pay
    for their own poses only, not for the longest edge's.

    Args:
      nodes: f32[V 3] roadmap poses.
      edges: i32[E 2] node pairs.
      edge_mask: bool[E] real (True) vs pad edges.
      chunk_edge: i32[C] edge of each chunk (C a multiple of ``block``).
      chunk_start: i32[C] index of the chunk's first pose on its edge.
      edge_chunks: i32[E M] chunk ids of each edge, padded with C (a
        chunk that is free everywhere).
      check: pose checker ``f32[... 3] -> u32[... Wd]`` (bit set: may
        collide), e.g. :func:`kernels.collision.exact_collision_words` or
        :func:`kernels.collision.collision_words` with its arrays bound.
      chunk: static poses per chunk.
      trans_step, rot_step: interpolation steps (metres, radians; traced).
      num_worlds: static N.
      block: static chunks per block (bounds the working set).

    Returns:
      u32[E Wd]: bit set when the world is free at every checked pose.
    """
    c = chunk_edge.shape[0]
    valid = world_mask_words(num_worlds=num_worlds)

    def one_block(args):
        ce, cs = args
        ed = edges[ce]
        a, b = nodes[ed[:, 0]], nodes[ed[:, 1]]
        n = edge_steps(a, b, trans_step=trans_step, rot_step=rot_step)
        poses = jax.vmap(lambda x, y, m, o: interpolate(x, y, m, steps=chunk, offset=o))(a, b, n, cs)
        words = check(poses)
        return jax.lax.reduce(words, jnp.uint32(0), jax.lax.bitwise_or, (1,))

    blocks = (chunk_edge.reshape(c // block, block), chunk_start.reshape(c // block, block))
    hit = jax.lax.map(one_block, blocks).reshape(c, -1)
    hit = jnp.concatenate([hit, jnp.zeros((1, hit.shape[1]), hit.dtype)], 0)
    per_edge = jax.lax.reduce(hit[edge_chunks], jnp.uint32(0), jax.lax.bitwise_or, (1,))
    return jnp.where(edge_mask[:, None], ~per_edge & valid, jnp.uint32(0))


def chunk_hit_words(nodes, chunk_a, chunk_b, chunk_start, *, check, chunk, trans_step, rot_step, block=256):
    """Collision words of edge chunks: the per-chunk half of :func:`edge_free_words`.

    Args:
      nodes: f32[V 3] roadmap poses.
      chunk_a, chunk_b: i32[C] end nodes of each chunk's edge (C a multiple of ``block``).
      chunk_start: i32[C] index of the chunk's first pose on its edge.
      check, chunk, trans_step, rot_step: as in :func:`edge_free_words`.
      block: static chunks per block (bounds the working set).

    Returns:
      u32[C Wd]: bit n set when world n may collide at one of the chunk's
      ``chunk`` poses (the same poses and verdicts as :func:`edge_free_words`;
      an edge's bits are the complement of the OR over its chunks).
    """
    c = chunk_a.shape[0]

    def one_block(args):
        ia, ib, cs = args
        a, b = nodes[ia], nodes[ib]
        n = edge_steps(a, b, trans_step=trans_step, rot_step=rot_step)
        poses = jax.vmap(lambda x, y, m, o: interpolate(x, y, m, steps=chunk, offset=o))(a, b, n, cs)
        words = check(poses)
        return jax.lax.reduce(words, jnp.uint32(0), jax.lax.bitwise_or, (1,))

    blocks = tuple(x.reshape(c // block, block) for x in (chunk_a, chunk_b, chunk_start))
    return jax.lax.map(one_block, blocks).reshape(c, -1)


def chunk_table(steps, mask, *, chunk, block):
    """Host-side (numpy) chunk layout for :func:`edge_free_words`.

    Args:
      steps: i[E] interpolation intervals n per edge.
      mask: bool[E] real edges (pad edges get no chunk).
      chunk: poses per chunk.
      block: chunk count is padded to a multiple of this (pad chunks repeat chunk 0).

    Returns:
      ``(chunk_edge i32[C], chunk_start i32[C], edge_chunks i32[E M])``.
    """
    import numpy as np

    steps = np.asarray(steps, np.int64)
    per = np.where(mask, -(-(steps + 1) // chunk), 0)
    total = int(per.sum())
    c = max(block, -(-total // block) * block)
    edge_of = np.repeat(np.arange(len(steps)), per)
    first = np.concatenate([[0], np.cumsum(per)[:-1]])
    start = (np.arange(total) - first[edge_of]) * chunk
    m = max(int(per.max()) if per.size else 1, 1)
    table = np.full((len(steps), m), c, np.int64)
    slot = np.arange(total) - first[edge_of]
    table[edge_of, slot] = np.arange(total)
    pad = c - total
    chunk_edge = np.concatenate([edge_of, np.zeros(pad, np.int64)]).astype(np.int32)
    chunk_start = np.concatenate([start, np.zeros(pad, np.int64)]).astype(np.int32)
    return chunk_edge, chunk_start, table.astype(np.int32)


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
