"""Sound SE(2) collision checks of a rectangular robot against voxel worlds.

The robot is a rectangle footprint (``length`` along its heading, ``width``
across) centred at ``(x, y)`` with heading ``θ``, extruded over the height
band of :mod:`kernels.occupancy`. A pose collides with a world iff the
footprint intersects (closed sets: touching counts) the square of a
band-occupied cell. This is what python-fcl reports for a box per occupied
voxel against a box robot spanning the band. Occupancy is packed 32 worlds
per ``uint32`` word, so every lookup returns the verdicts of 32 worlds.
Two checkers, both sound (never "free" for a pose that touches a voxel):

**Exact (default)** — :func:`exact_collision_words`. Per pose, the
footprint is cut into the voxel columns (x slabs) it crosses (at most
``floor(2r/voxel) + 2``, ``r`` the half-diagonal; 11 for Stretch at 5 cm).
In each slab the touched cells form one y interval, computed in closed form
(:func:`slab_intervals`), and one lookup in a span table (the OR of 1..S
consecutive cells along y, :func:`span_table`) gives that slab's verdict for
32 worlds. Slabs and intervals are widened by ``POS_EPS`` = 1e-4 m against
float rounding; that is the only conservatism (false collisions only for
poses within 1e-4 m of a voxel; measured against python-fcl).

**C-space** — :func:`dilate` + :func:`collision_words`, one lookup per pose:

* Orientation: ``bins`` bins over the full turn, bin ``k`` centred at
  ``k·2π/bins`` and covering ``±π/bins``. The footprint is symmetric under
  ``θ → θ + π``, so bins ``k`` and ``k + bins/2`` coincide and only
  ``bins/2`` are stored.
* Position: each voxel is split into ``subdiv × subdiv`` C-space cells of
  edge ``c = voxel / subdiv``; a C-space cell is judged free only if *every*
  centre in the (closed) cell with *every* heading in the (closed) bin is
  free.
* The swept footprint of a bin is the union of the footprint over the
  bin, computed on the host (:func:`swept_offsets`) from ``angle_samples + 1``
  headings spread over the bin (widened by 1e-4 rad) each inflated by
  ``2·r·sin(δ/4)`` (``δ`` the sample spacing: no point of the footprint
  moves further between samples) plus 1e-4 m for float rounding of the
  cell lookup. A voxel offset is hit iff its square, Minkowski-grown by the
  C-space cell, is within that distance of a sampled footprint (exact
  rectangle–box distance). Each row of the offset mask is then filled
  between its first and last hit (a superset again).
* Dilation: C_obs(bin, cell) = OR over mask rows of an interval-OR of the
  occupancy row, each interval-OR two lookups in a sparse table of
  power-of-two runs (``O(rows)`` word operations per cell instead of
  ``O(rows·cols)``).
* Price: false collisions within about ``c·√2 + r·π/bins`` of an obstacle
  (measured 5–7 % of FCL-free random poses at subdiv 2, 64 bins); about
  8× cheaper per pose than the exact checker once the C-space is built.

Poses whose footprint leaves the grid are judged colliding in every world.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels.occupancy import WORD, popcount, unpack_worlds, world_mask_words

#: float-rounding allowances of the cell / bin lookup (metres, radians).
POS_EPS = 1e-4
ANG_EPS = 1e-4


# -- host-side static precomputation (numpy; once per robot/grid config) ----

def _rect_box_distance(theta, hl, hw, box):
    """Distance between rotated rectangles and boxes (numpy, broadcast).

    Args:
      theta: f64[...] headings.
      hl, hw: half length / half width.
      box: f64[... 4] ``(xmin, ymin, xmax, ymax)``.

    Returns:
      f64[...] Euclidean distance (0 when they intersect).
    """
    c, s = np.cos(theta), np.sin(theta)
    u = np.stack([c, s], -1)
    v = np.stack([-s, c], -1)
    signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float64)
    # rectangle vertices [... 4 2]
    rv = (signs[:, 0, None] * hl) * u[..., None, :] + (signs[:, 1, None] * hw) * v[..., None, :]
    lo, hi = box[..., None, :2], box[..., None, 2:]
    # vertices of the rectangle to the box
    d_rb = np.linalg.norm(np.maximum(np.maximum(lo - rv, rv - hi), 0.0), axis=-1).min(-1)
    # box vertices to the rectangle (in the rectangle frame)
    bx = np.stack([box[..., [0, 2, 2, 0]], box[..., [1, 1, 3, 3]]], -1)  # [... 4 2]
    pu = np.einsum("...kd,...d->...k", bx, u)
    pv = np.einsum("...kd,...d->...k", bx, v)
    gu = np.maximum(np.abs(pu) - hl, 0.0)
    gv = np.maximum(np.abs(pv) - hw, 0.0)
    d_br = np.sqrt(gu * gu + gv * gv).min(-1)
    # separating-axis test for intersection (axes x, y, u, v)
    sep_x = (rv[..., 0].max(-1) < box[..., 0]) | (rv[..., 0].min(-1) > box[..., 2])
    sep_y = (rv[..., 1].max(-1) < box[..., 1]) | (rv[..., 1].min(-1) > box[..., 3])
    sep_u = (pu.max(-1) < -hl) | (pu.min(-1) > hl)
    sep_v = (pv.max(-1) < -hw) | (pv.min(-1) > hw)
    intersect = ~(sep_x | sep_y | sep_u | sep_v)
    return np.where(intersect, 0.0, np.minimum(d_rb, d_br))


def swept_offsets(*, length, width, voxel, subdiv, bins, angle_samples=16):
    """Voxel offsets the footprint can touch from each C-space cell and bin.

    Args:
      length, width: footprint in metres (length along the heading).
      voxel: voxel edge in metres.
      subdiv: C-space cells per voxel edge.
      bins: orientation bins over the full turn (even).
      angle_samples: headings sampled per bin (plus one).

    Returns:
      bool[bins/2 subdiv subdiv D D]: ``[k, a, b, E + dx, E + dy]`` is True
      when a robot centred in sub-cell ``(a, b)`` of voxel ``(I, J)`` with a
      heading in bin ``k`` may touch voxel ``(I + dx, J + dy)``; ``D = 2E + 1``.
    """
    hl, hw = 0.5 * length, 0.5 * width
    rc = math.hypot(hl, hw)
    half = bins // 2
    cell = voxel / subdiv
    width_b = 2 * math.pi / bins
    delta = (width_b + 2 * ANG_EPS) / angle_samples
    rho = 2 * rc * math.sin(delta / 4) + POS_EPS
    ext = int(math.ceil((rc + rho) / voxel)) + 1
    d = np.arange(-ext, ext + 1, dtype=np.float64)
    k = np.arange(half, dtype=np.float64)
    theta = (k[:, None] * width_b - 0.5 * width_b - ANG_EPS
             + np.arange(angle_samples + 1)[None, :] * delta)  # [K S]
    a = np.arange(subdiv, dtype=np.float64)
    # box of offsets q - p for p in sub-cell a and q in voxel d (1D)
    lo = d[None, :] * voxel - (a[:, None] + 1) * cell - POS_EPS  # [s D]
    hi = (d[None, :] + 1) * voxel - a[:, None] * cell + POS_EPS
    box = np.stack(np.broadcast_arrays(
        lo[:, None, :, None], lo[None, :, None, :], hi[:, None, :, None], hi[None, :, None, :]), -1)
    # box [s s D D 4]; theta [K S] -> distance [K S s s D D]
    dist = _rect_box_distance(theta[:, :, None, None, None, None], hl, hw, box[None, None])
    return (dist <= rho).any(axis=1)


def swept_rows(*, length, width, voxel, subdiv, bins, angle_samples=16):
    """Row-interval form of :func:`swept_offsets` for :func:`dilate`.

    Each row ``dx`` of an offset mask is replaced by the interval between
    its first and last hit (a superset), encoded as two sparse-table
    lookups.

    Returns:
      ``(table, levels, ext)``: ``table: i32[G D 3]`` with ``G = bins/2 ·
      subdiv²`` (index ``(k·subdiv + a)·subdiv + b``) and per row
      ``(level, col1, col2)`` (``level == levels`` marks an empty row, read
      from an all-zero level); ``levels`` the number of sparse-table levels;
      ``ext`` the offset radius E (mask rows/cols are ``-E..E``).
    """
    mask = swept_offsets(length=length, width=width, voxel=voxel, subdiv=subdiv, bins=bins,
                         angle_samples=angle_samples)
    dim = mask.shape[-1]
    ext = (dim - 1) // 2
    flat = mask.reshape(-1, dim, dim)
    any_row = flat.any(-1)
    first = np.argmax(flat, axis=-1)
    last = dim - 1 - np.argmax(flat[..., ::-1], axis=-1)
    span = np.where(any_row, last - first + 1, 1)
    level = np.floor(np.log2(span)).astype(np.int64)
    levels = int(math.floor(math.log2(dim))) + 1
    col1 = first
    col2 = last - (1 << level) + 1
    level = np.where(any_row, level, levels)
    table = np.stack([level, np.where(any_row, col1, 0), np.where(any_row, col2, 0)], -1)
    return table.astype(np.int32), levels, ext


# -- kernels ----------------------------------------------------------------

def sparse_table(occ, *, ext, levels):
    """Power-of-two run ORs along axis 1 of a zero-padded packed grid.

    Args:
      occ: u32[H W Wd] packed band occupancy.
      ext: static padding E on both sides of both spatial axes.
      levels: static number of levels L.

    Returns:
      u32[L+1 H+2E W+2E Wd]: level ``p`` at ``(I, J)`` is the OR of padded
      columns ``J .. J + 2^p − 1``; level L is all zero.
    """
    pad = (1 << levels)
    grid = jnp.pad(occ, ((ext, ext), (ext, ext + pad), (0, 0)))
    out = [grid]
    for p in range(1, levels):
        prev = out[-1]
        step = 1 << (p - 1)
        shifted = jnp.pad(prev[:, step:], ((0, 0), (0, step), (0, 0)))
        out.append(prev | shifted)
    width = occ.shape[1] + 2 * ext
    out = [t[:, :width] for t in out] + [jnp.zeros_like(out[0][:, :width])]
    return jnp.stack(out)


def dilate(occ, table, *, ext, levels, subdiv):
    """C-space obstacle bits per orientation bin.

    Args:
      occ: u32[H W Wd] packed band occupancy of N worlds (bit per world).
      table: i32[G D 3] row intervals from :func:`swept_rows`.
      ext, levels, subdiv: static, from :func:`swept_rows`.

    Returns:
      u32[K H·s W·s Wd] with ``K = G / s²``: bit n set when a pose in that
      C-space cell and bin may collide in world n.
    """
    h, w, nw = occ.shape
    tab = sparse_table(occ, ext=ext, levels=levels)
    rows = table.shape[1]

    def one(params):
        def body(r, acc):
            lvl, c1, c2 = params[r, 0], params[r, 1], params[r, 2]
            s1 = jax.lax.dynamic_slice(tab, (lvl, r, c1, 0), (1, h, w, nw))
            s2 = jax.lax.dynamic_slice(tab, (lvl, r, c2, 0), (1, h, w, nw))
            return acc | s1[0] | s2[0]

        return jax.lax.fori_loop(0, rows, body, jnp.zeros((h, w, nw), jnp.uint32))

    out = jax.lax.map(one, table)  # [G H W Wd]
    k = table.shape[0] // (subdiv * subdiv)
    out = out.reshape(k, subdiv, subdiv, h, w, nw).transpose(0, 3, 1, 4, 2, 5)
    return out.reshape(k, h * subdiv, w * subdiv, nw)


def cell_of(configs, origin, *, voxel, subdiv, bins):
    """C-space cell of poses.

    Args:
      configs: f32[... 3] poses ``(x, y, θ)`` in metres / radians.
      origin: i32[2] voxel index of grid cell (0, 0).
      voxel, subdiv, bins: static grid parameters.

    Returns:
      ``(k, i, j)``: i32[...] stored bin (``0 .. bins/2 − 1``) and C-space
      cell indices (may lie outside the grid).
    """
    cell = voxel / subdiv
    i = jnp.floor(configs[..., 0] / cell).astype(jnp.int32) - origin[0] * subdiv
    j = jnp.floor(configs[..., 1] / cell).astype(jnp.int32) - origin[1] * subdiv
    t = configs[..., 2] / (2 * math.pi / bins)
    k = jnp.mod(jnp.floor(t + 0.5).astype(jnp.int32), bins // 2)
    return k, i, j


def collision_words(configs, bits, origin, *, voxel, subdiv, bins):
    """Packed per-world collision verdicts of poses.

    Args:
      configs: f32[... 3] poses ``(x, y, θ)``.
      bits: u32[K Hc Wc Wd] C-space obstacle bits from :func:`dilate`.
      origin: i32[2] voxel index of grid cell (0, 0).
      voxel, subdiv, bins: static grid parameters.

    Returns:
      u32[... Wd]: bit n set when the pose may collide in world n (all bits
      set outside the grid, pad worlds included).
    """
    k, i, j = cell_of(configs, origin, voxel=voxel, subdiv=subdiv, bins=bins)
    _, hc, wc, _ = bits.shape
    inside = (i >= 0) & (i < hc) & (j >= 0) & (j < wc)
    words = bits[k, jnp.clip(i, 0, hc - 1), jnp.clip(j, 0, wc - 1)]
    return jnp.where(inside[..., None], words, jnp.uint32(0xFFFFFFFF))


def collides(configs, bits, origin, *, voxel, subdiv, bins, num_worlds):
    """bool[B N]: pose b may collide in world n (sound; see module docstring).

    Args:
      configs: f32[B 3] poses ``(x, y, θ)``.
      bits: u32[K Hc Wc Wd] C-space obstacle bits.
      origin: i32[2] voxel index of grid cell (0, 0).
      voxel, subdiv, bins, num_worlds: static.
    """
    words = collision_words(configs, bits, origin, voxel=voxel, subdiv=subdiv, bins=bins)
    return unpack_worlds(words, num_worlds=num_worlds)


def collision_fraction(configs, bits, origin, *, voxel, subdiv, bins, num_worlds):
    """f32[B]: p̂_coll(x) = (1/N) Σ_n 1[x ∉ F(w_n)] (SPEC §3)."""
    words = collision_words(configs, bits, origin, voxel=voxel, subdiv=subdiv, bins=bins)
    hits = popcount(words & world_mask_words(num_worlds=num_worlds))
    return hits.astype(jnp.float32) / num_worlds


# -- exact check: footprint slabs against span tables ----------------------------

def footprint_slabs(length, width, voxel):
    """Voxel slabs (x columns) a footprint can span: ``floor((2r + 2·eps) / voxel) + 2``, r the half-diagonal."""
    return int(math.floor((math.hypot(length, width) + 2 * POS_EPS) / voxel)) + 2


def span_table(occ, *, spans):
    """Runs of 1..``spans`` cells along y, flattened: one lookup answers one slab interval.

    Args:
      occ: u32[H W Wd] packed band occupancy.
      spans: static longest run S_max.

    Returns:
      u32[S_max·H·W + 2, Wd]: row ``((s − 1)·H + I)·W + J`` is the OR of cells
      ``(I, J .. J + s − 1)`` (cells past the grid count as free; the caller
      judges footprints leaving the grid as colliding); row ``S_max·H·W`` is
      all zero (slabs the footprint misses read it) and the last row is all
      ones (slabs outside the grid read it).
    """
    h, w, nw = occ.shape
    grid = jnp.pad(occ, ((0, 0), (0, spans), (0, 0)))
    out = [grid[:, :w]]
    acc = grid
    for k in range(1, spans):
        acc = acc | jnp.pad(grid[:, k:], ((0, 0), (0, k), (0, 0)))
        out.append(acc[:, :w])
    flat = jnp.stack(out).reshape(spans * h * w, nw)
    return jnp.concatenate([flat, jnp.zeros((1, nw), occ.dtype), jnp.full((1, nw), 0xFFFFFFFF, occ.dtype)], 0)


def heading_terms(configs, *, length, width):
    """Per-pose ``(x, y, a, b, cos φ, sin φ)`` of :func:`footprint_vertices` (``φ = θ mod π/2`` and the
    half extents ``a`` along, ``b`` across the rotated axis): the trigonometry, computed once per pose."""
    x, y, th = configs[..., 0], configs[..., 1], configs[..., 2]
    half_pi = 0.5 * math.pi
    t = jnp.mod(th, math.pi)
    swap = t >= half_pi
    phi = jnp.where(swap, t - half_pi, t)
    a = jnp.where(swap, 0.5 * width, 0.5 * length)
    b = jnp.where(swap, 0.5 * length, 0.5 * width)
    return x, y, a, b, jnp.cos(phi), jnp.sin(phi)


def vertices_of(x, y, a, b, c, s):
    """:func:`footprint_vertices` from :func:`heading_terms` (multiplies and adds only)."""
    ac, as_, bc, bs = a * c, a * s, b * c, b * s
    return (x - ac - bs, y - as_ + bc,  # L = c − a·u + b·v
            x + ac - bs, y + as_ + bc,  # T = c + a·u + b·v
            x + ac + bs, y + as_ - bc,  # R = c + a·u − b·v
            x - ac + bs, y - as_ - bc,  # B = c − a·u − b·v
            s / jnp.maximum(c, 1e-12),  # slope of L→T and B→R (along u)
            c / jnp.maximum(s, 1e-12))  # |slope| of T→R and L→B (along v)


def footprint_vertices(configs, *, length, width):
    """Per-pose footprint geometry in the canonical frame of :func:`slab_intervals`.

    Args:
      configs: f32[... 3] poses.
      length, width: footprint (static floats).

    Returns:
      tuple of f32[...]: ``(xl, yl, xt, yt, xr, yr, xb, yb, m_u, m_v)`` —
      the left, top, right and bottom vertices and the two slopes.
    """
    return vertices_of(*heading_terms(configs, length=length, width=width))


def slab_row(geom, k, origin, *, voxel, eps=POS_EPS):
    """The y interval of slab ``k`` (counted from the footprint's first column).

    Args:
      geom: :func:`footprint_vertices` output (f32[...] each).
      k: i32 slab number (traced).
      origin: i32[2] voxel index of grid cell (0, 0).
      voxel: static voxel edge.
      eps: widening in metres.

    Returns:
      ``(i, jlo, jhi, empty)``: i32[...] grid row (x index), first / last
      touched grid column, bool[...] slab missed by the footprint.
    """
    xl, yl, xt, yt, xr, yr, xb, yb, m_u, m_v = geom
    iw = jnp.floor((xl - eps) / voxel).astype(jnp.int32) + k
    lo_x = jnp.maximum(iw.astype(jnp.float32) * voxel - eps, xl)
    hi_x = jnp.minimum((iw + 1).astype(jnp.float32) * voxel + eps, xr)
    big = jnp.float32(1e6)
    qt = jnp.minimum(jnp.maximum(xt, lo_x), hi_x)
    top = jnp.minimum(jnp.minimum(yl + (qt - xl) * m_u, yt - (qt - xt) * m_v), yt)
    top = jnp.maximum(top, yt - big * jnp.maximum(jnp.abs(qt - xt) - eps, 0.0))
    qb = jnp.minimum(jnp.maximum(xb, lo_x), hi_x)
    bot = jnp.maximum(jnp.maximum(yl - (qb - xl) * m_v, yb + (qb - xb) * m_u), yb)
    bot = jnp.minimum(bot, yb + big * jnp.maximum(jnp.abs(qb - xb) - eps, 0.0))
    jlo = jnp.floor((bot - eps) / voxel).astype(jnp.int32) - origin[1]
    jhi = jnp.floor((top + eps) / voxel).astype(jnp.int32) - origin[1]
    return iw - origin[0], jlo, jhi, lo_x > hi_x


def slab_intervals(configs, origin, *, length, width, voxel, slabs, eps=POS_EPS):
    """Cells touched by the footprint, per x slab, as y intervals (branch-free).

    By symmetry the rectangle at heading θ equals the one at
    ``φ = θ mod π/2`` with its extents swapped when ``θ mod π ≥ π/2``, so
    with ``φ ∈ [0, π/2)`` its vertices are, in x order, left ``L``, bottom
    ``B`` / top ``T`` and right ``R``. Its upper boundary ``L → T → R`` is
    concave: ``min`` of the two lines through ``L, T`` and ``T, R``; its max
    over an x interval ``[a, b]`` is its value at ``clip(x_T, a, b)``. The
    lower boundary likewise (convex, ``max`` of two lines, min at
    ``clip(x_B, a, b)``). For the slab of voxel column ``i`` the interval is
    ``[i·v − eps, (i+1)·v + eps] ∩ [x_L, x_R]``; the touched cells are
    ``floor((ymin − eps) / v) .. floor((ymax + eps) / v)``, the first slab
    is ``floor((x_L − eps) / v)``. Evaluations within ``eps`` of ``T``
    (``B``) return ``y_T`` (``y_B``), so steep lines never lose the vertex to
    rounding. Every widening only adds cells: sound, conservative by at most
    ``eps`` (tested against python-fcl). No ``where`` over slabs: XLA:CPU
    vectorises min / max but not broadcast selects.

    Args:
      configs: f32[... 3] poses.
      origin: i32[2] voxel index of grid cell (0, 0).
      length, width: footprint (static floats).
      voxel: static voxel edge.
      slabs: static number of slabs S (>= :func:`footprint_slabs`).
      eps: widening in metres.

    Returns:
      ``(i, jlo, jhi, empty)``: i32[S ...] and bool[S ...] (see :func:`slab_row`).
    """
    geom = footprint_vertices(configs, length=length, width=width)
    rows = [slab_row(geom, k, origin, voxel=voxel, eps=eps) for k in range(slabs)]
    return tuple(jnp.stack(r) for r in zip(*rows))


def slab_lookup_row(geom, k, origin, *, grid_shape, slabs, eps=POS_EPS, voxel):
    """i32[...] row of the :func:`span_table` that answers slab ``k`` of each pose: the interval of
    :func:`slab_row` as ``((span − 1)·H + i)·W + jlo``; the all-zero row ``S·H·W`` for a slab the
    footprint misses, the all-ones row ``S·H·W + 1`` for one that leaves the grid or spans more than
    ``slabs`` cells."""
    h, w = grid_shape
    zero = slabs * h * w
    i, jlo, jhi, empty = slab_row(geom, k, origin, voxel=voxel, eps=eps)
    span = jhi - jlo + 1
    clamp = lambda v, lo, hi: jnp.minimum(jnp.maximum(v, lo), hi)  # (jnp.clip lowers to a slow clamp)
    flat = ((clamp(span, 1, slabs) - 1) * h + clamp(i, 0, h - 1)) * w + clamp(jlo, 0, w - 1)
    em = empty.astype(jnp.int32)
    bad = ((~empty) & ((i < 0) | (i >= h) | (jlo < 0) | (jhi >= w) | (span > slabs))).astype(jnp.int32)
    flat = flat * (1 - em) + zero * em
    return flat * (1 - bad) + (zero + 1) * bad


def exact_collision_words(configs, spans, origin, *, grid_shape, length, width, voxel, slabs):
    """Voxel-exact packed verdicts (sound, conservative by at most 1e-4 m).

    One span-table lookup per voxel slab the footprint crosses; each lookup
    returns 32 worlds per word. Three stages, each a fusion of its own
    (``optimization_barrier`` between them): the trigonometry once per pose
    (:func:`heading_terms`); per slab the table row (:func:`slab_lookup_row`,
    multiplies, adds and compares only, vectorised over poses); one gather of
    all rows and the OR over slabs. Fused into one loop with the gathers (the
    previous form), XLA:CPU emitted scalar code, ~2× slower; fused into the
    rows, it recomputed the trigonometry for every slab. The verdicts are the
    same bits either way (the same float operations in the same order).

    Args:
      configs: f32[B 3] poses.
      spans: u32[S_max·H·W + 2, Wd] from :func:`span_table` (``S_max == slabs``).
      origin: i32[2] voxel index of grid cell (0, 0).
      grid_shape: static ``(H, W)``.
      length, width, voxel, slabs: static.

    Returns:
      u32[B Wd]: bit n set when the footprint touches an occupied cell of
      world n; all bits set when it leaves the grid (never for poses inside
      a search volume the grid was sized for).
    """
    terms = jax.lax.optimization_barrier(heading_terms(configs, length=length, width=width))
    rows = jax.lax.optimization_barrier(tuple(
        slab_lookup_row(vertices_of(*terms), k, origin, grid_shape=grid_shape, slabs=slabs, voxel=voxel)
        for k in range(slabs)))
    words = jnp.take(spans, jnp.concatenate(rows), axis=0, mode="clip").reshape(slabs, configs.shape[0], -1)
    words = jax.lax.optimization_barrier(words)
    acc = words[0]
    for k in range(1, slabs):
        acc = acc | words[k]
    return acc


__all__ = [
    "footprint_slabs", "span_table", "heading_terms", "vertices_of", "footprint_vertices", "slab_row",
    "slab_lookup_row", "slab_intervals",
    "exact_collision_words", "WORD", "swept_offsets", "swept_rows", "sparse_table", "dilate",
    "cell_of", "collision_words", "collides", "collision_fraction"
]
