"""Host API for occupancy, sound SE(2) collision checks and the PRM roadmap.

This is the jit boundary for :mod:`kernels.occupancy`,
:mod:`kernels.collision` and :mod:`kernels.roadmap`: every function here
validates its inputs eagerly (``ValueError`` naming the field) and then
calls jitted kernels with bucketed static shapes.

Typical use (one task)::

    cs = build_cspace(worlds, task.search_volume, label=task.label)
    hit = collides(configs, cs)                  # bool[B N]
    p, lo, hi = p_coll(configs, cs)              # f32[B] each
    rm = build_roadmap(cs, task.start)           # nodes, edges, bits
    poses = path_poses(rm, [0, 17, 42])          # f32[P 3] checked poses

Conventions: see :mod:`kernels.occupancy` (grid, packed world bits) and
:mod:`kernels.collision` (discretisation and soundness). The grid covers the
search volume's bounding box grown by ``robot circumradius + goal radius +
2 voxels`` and is rounded up to a multiple of 16 cells per axis, so tasks of
similar size share one compiled kernel.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mdjax_kernels import bitset
from mdjax_kernels import collision as kc
from mdjax_kernels import occupancy as ko
from mdjax_kernels import roadmap as kr
from mdjax import devices, trace_cache, validate
from mdjax.tasks import SearchVolume
from mdjax.vocab import DEFAULT_VOCAB, Vocabulary
from mdjax.worlds import Worlds, bucket_size

#: Grid shapes are rounded up to a multiple of this many cells per axis.
GRID_BUCKET = 16
#: Smallest grid axis (cells) of :func:`grid_bucket`.
GRID_MIN = 64
#: Default k of the k-nearest PRM (about 5·10⁴ unique edges for 3000 nodes).
DEFAULT_K = 30
#: Poses per chunk of the all-edge kernel (an edge is checked in ceil((n+1)/CHUNK) chunks; the last
#: repeats the end pose). 4 rather than 8: on the quick reproduce's roadmaps 12 % fewer padded poses
#: (351 508 against 404 512 for 312 514 real ones) and 11 % less CPU per pass, the same bits.
CHUNK = 4
#: Chunks per block of the all-edge kernel (CHUNK·CHUNK_BLOCK = 4096 poses stay cache-resident).
CHUNK_BLOCK = 1024
#: Edge and chunk counts are padded to multiples of this (bounded recompiles).
EDGE_BUCKET = 8192


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Rectangular mobile base (Stretch defaults, SPEC §5).

    Attributes:
      length: footprint extent along the heading (m).
      width: footprint extent across the heading (m).
      height: top of the height band (m); points above are ignored.
      clearance: bottom of the band (m); points at ``z <= clearance`` (and
        floor-labelled points) are ignored.
    """

    length: float = 0.34
    width: float = 0.33
    height: float = 1.4
    clearance: float = 0.20

    def __post_init__(self):
        for f in ("length", "width", "height"):
            validate.as_positive(getattr(self, f), field=f"robot.{f}")
        c = float(self.clearance)
        if not (math.isfinite(c) and 0 <= c < float(self.height)):
            validate.fail("robot.clearance", f"a number in [0, height={self.height})", self.clearance)

    @property
    def circumradius(self) -> float:
        return 0.5 * math.hypot(self.length, self.width)


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """Discretisation of occupancy and C-space (see :mod:`kernels.collision`).

    Attributes:
      voxel: voxel edge (m); voxel index ``floor(x / voxel)``.
      bins: orientation bins over the full turn (even, >= 4).
      subdiv: C-space cells per voxel edge (centre quantisation ``voxel/subdiv``).
      angle_samples: headings sampled per bin for the swept footprint.
      goal_radius: largest goal radius the grid margin allows (m).
      method: ``"exact"`` (default): voxel-exact footprint test per pose
        (:func:`kernels.collision.exact_collision_words`, 2 lookups per
        voxel slab); ``"cspace"``: one lookup per pose in the per-bin dilated
        C-space (:func:`kernels.collision.dilate`; conservative by about
        ``voxel/subdiv·√2 + r·π/bins``). Both are sound.
    """

    voxel: float = 0.05
    bins: int = 64
    subdiv: int = 2
    angle_samples: int = 16
    goal_radius: float = 0.25
    method: str = "exact"

    def __post_init__(self):
        if self.method not in ("exact", "cspace"):
            validate.fail("grid.method", "'exact' or 'cspace'", self.method)
        validate.as_positive(self.voxel, field="grid.voxel")
        validate.as_positive(self.goal_radius, field="grid.goal_radius")
        if int(self.bins) != self.bins or self.bins < 4 or self.bins % 2:
            validate.fail("grid.bins", "an even integer >= 4", self.bins)
        if int(self.subdiv) != self.subdiv or not 1 <= self.subdiv <= 8:
            validate.fail("grid.subdiv", "an integer in [1, 8]", self.subdiv)
        if int(self.angle_samples) != self.angle_samples or self.angle_samples < 1:
            validate.fail("grid.angle_samples", "a positive integer", self.angle_samples)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CSpace:
    """Per-task occupancy and C-space of N worlds (bits packed 32 worlds a word).

    Attributes:
      bits: u32[K Hc Wc Wd] C-space obstacle bits (K = bins/2, Hc = H·subdiv);
        bit n set: a pose in that cell and bin may collide in world n.
        None unless ``grid.method == "cspace"``.
      runs: u32[S·H·W + 2, Wd] flat span table of ``occupied`` along y
        (:func:`kernels.collision.span_table`) for the exact test.
      occupied: u32[H W Wd] height-band occupancy per world.
      floor: u32[H W Wd] floor cells per world.
      target: u32[H W Wd] cells holding the queried label (any height).
      free_floor: bool[H W] C_F: floor in some world, cell inside the polygon.
      origin: i32[2] voxel index of grid cell (0, 0).
      polygon: f32[P 2] the convex CCW search polygon (padded by repeating a vertex).
      z: f32[2] the search volume's z range.
      num_worlds: static N.
      robot: static :class:`RobotConfig`.
      grid: static :class:`GridConfig`.
      label: i32[] queried label (-2 when none); a leaf, so tasks with
        different labels share compiled kernels.
    """

    bits: jax.Array | None
    runs: jax.Array
    occupied: jax.Array
    floor: jax.Array
    target: jax.Array
    free_floor: jax.Array
    origin: jax.Array
    polygon: jax.Array
    z: jax.Array
    num_worlds: int = dataclasses.field(metadata=dict(static=True))
    robot: RobotConfig = dataclasses.field(default=RobotConfig(), metadata=dict(static=True))
    grid: GridConfig = dataclasses.field(default=GridConfig(), metadata=dict(static=True))
    label: jax.Array = dataclasses.field(default_factory=lambda: jnp.int32(-2))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.occupied.shape[:2])

    @property
    def slabs(self) -> int:
        return _run_params(self.robot, self.grid)[0]

    def check_words(self, poses):
        """u32[... Wd] verdict words of ``poses: f32[... 3]`` (traceable; no validation)."""
        g, r = self.grid, self.robot
        if g.method == "cspace":
            return kc.collision_words(poses, self.bits, self.origin, voxel=float(g.voxel),
                                      subdiv=int(g.subdiv), bins=int(g.bins))
        flat = poses.reshape(-1, 3)
        words = kc.exact_collision_words(flat, self.runs, self.origin, grid_shape=self.shape,
                                         length=float(r.length), width=float(r.width), voxel=float(g.voxel),
                                         slabs=self.slabs)
        return words.reshape(poses.shape[:-1] + (words.shape[-1],))

    def occupied_mask(self) -> np.ndarray:
        """bool[N H W] unpacked band occupancy (host copy)."""
        return np.moveaxis(bitset.unpack_np(np.asarray(self.occupied), num_worlds=self.num_worlds), -1, 0)

    def cell_bounds(self) -> np.ndarray:
        """f64[4] ``(xmin, ymin, xmax, ymax)`` of the grid in metres."""
        v = self.grid.voxel
        o = np.asarray(self.origin, np.float64)
        h, w = self.shape
        return np.array([o[0] * v, o[1] * v, (o[0] + h) * v, (o[1] + w) * v])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Roadmap:
    """A PRM over C_F with per-world edge and goal bits.

    Attributes:
      nodes: f32[V 3] poses ``(x, y, θ)``; node 0 is the start.
      edges: i32[E 2] undirected edges ``i < j`` (rows past ``num_edges`` are pad ``(0, 0)``).
      edge_mask: bool[E] real edges.
      edge_free: u32[E Wd] bit n: world n free at every checked pose of the edge.
      goal: u32[V Wd] bit n: the node reaches world n's target (see :mod:`kernels.roadmap`).
      length: f32[E] translation length ‖Δxy‖ (m).
      rotation: f32[E] |wrap(Δθ)| (rad).
      steps: i32[E] interpolation intervals n (the edge is checked at n + 1 poses).
      num_worlds: static N.
      num_edges: static number of real edges.
      max_steps: static poses per edge in the padded kernels (>= max n + 1).
      trans_step, rot_step: static interpolation steps (m, rad).
    """

    nodes: jax.Array
    edges: jax.Array
    edge_mask: jax.Array
    edge_free: jax.Array
    goal: jax.Array
    length: jax.Array
    rotation: jax.Array
    steps: jax.Array
    num_worlds: int = dataclasses.field(metadata=dict(static=True))
    num_edges: int = dataclasses.field(metadata=dict(static=True))
    max_steps: int = dataclasses.field(metadata=dict(static=True))
    trans_step: float = dataclasses.field(default=0.05, metadata=dict(static=True))
    rot_step: float = dataclasses.field(default=0.10, metadata=dict(static=True))

    @property
    def num_nodes(self) -> int:
        return self.nodes.shape[0]

    def edge_free_mask(self) -> np.ndarray:
        """bool[E N] unpacked edge bits of the real edges (host copy)."""
        return bitset.unpack_np(np.asarray(self.edge_free)[: self.num_edges], num_worlds=self.num_worlds)

    def goal_mask(self) -> np.ndarray:
        """bool[V N] unpacked goal bits (host copy)."""
        return bitset.unpack_np(np.asarray(self.goal), num_worlds=self.num_worlds)


# -- validation ---------------------------------------------------------------

def _points_of(worlds, vocab: Vocabulary) -> tuple[np.ndarray, Vocabulary]:
    if isinstance(worlds, Worlds):
        vocab = worlds.vocab
        pts = np.asarray(worlds.points)
        if pts.ndim != 3:
            validate.fail("worlds.points", "one task [N M 4] (index a task first: worlds[t])",
                          f"shape {pts.shape}")
        if pts.shape[0] == 0:
            validate.fail("worlds.points.shape[0] (N)", "at least 1 world", f"shape {pts.shape}")
        return pts.astype(np.float32, copy=False), vocab
    arr = np.asarray(worlds)
    if arr.ndim == 3 and arr.shape[0] == 0:
        validate.fail("worlds.points.shape[0] (N)", "at least 1 world", f"shape {arr.shape}")
    return validate.as_points(arr, field="worlds.points", ranks=(3,), vocab=vocab), vocab


def _volume_of(volume, pts: np.ndarray, vocab: Vocabulary, robot: RobotConfig) -> SearchVolume:
    if volume is None:
        valid = pts[..., 3] != vocab.pad
        if not valid.any():
            validate.fail("worlds.points", "at least one valid point (to bound the search volume)", "none")
        xy = pts[valid][:, :2]
        lo, hi = xy.min(0), xy.max(0)
        if not (hi > lo).all():
            validate.fail("search_volume", "points spanning a non-degenerate xy box", f"{lo.tolist()}..{hi.tolist()}")
        poly = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], np.float32)
        return SearchVolume(poly, np.array([robot.clearance, robot.height], np.float32))
    if isinstance(volume, dict):
        return SearchVolume.parse(volume)
    if not isinstance(volume, SearchVolume):
        validate.fail("search_volume", "a SearchVolume, a {polygon, z} dict or None", type(volume).__name__)
    return SearchVolume(validate.as_polygon(volume.polygon), validate.as_z_range(volume.z))


def _as_configs(configs, *, field: str) -> np.ndarray:
    arr = np.asarray(configs)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        validate.fail(field, "a float array [B, 3] of (x, y, theta)", f"dtype {arr.dtype}")
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        validate.fail(field, "an array [B, 3] of (x, y, theta)", f"shape {arr.shape}")
    if arr.shape[0] == 0:
        validate.fail(f"{field}.shape[0] (B)", "at least 1 configuration", f"shape {arr.shape}")
    arr = arr.astype(np.float32)
    bad = ~np.isfinite(arr)
    if bad.any():
        b = int(np.argwhere(bad)[0][0])
        validate.fail(f"{field}[{b}]", "finite (x, y, theta)", arr[b].tolist())
    return arr


def _inside_polygon_np(xy: np.ndarray, poly: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    e = np.roll(poly, -1, axis=0) - poly
    d = xy[:, None, :] - poly[None]
    cross = e[None, :, 0] * d[..., 1] - e[None, :, 1] * d[..., 0]
    return (cross >= -tol).all(-1)


def _check_inside(configs: np.ndarray, cs: CSpace, *, field: str) -> None:
    poly = np.asarray(cs.polygon, np.float64)
    inside = _inside_polygon_np(configs[:, :2].astype(np.float64), poly)
    if not inside.all():
        b = int(np.argmin(inside))
        validate.fail(f"{field}[{b}]", "a position inside the search polygon", configs[b].tolist())


# -- C-space ------------------------------------------------------------------

def _run_params(robot: RobotConfig, grid: GridConfig) -> tuple[int, int]:
    """``(slabs, spans)`` of the exact test: slabs per footprint and longest y run (cells)."""
    n = kc.footprint_slabs(float(robot.length), float(robot.width), float(grid.voxel))
    return n, n


@functools.lru_cache(maxsize=32)
def _swept_table(length, width, voxel, subdiv, bins, angle_samples):
    table, levels, ext = kc.swept_rows(length=length, width=width, voxel=voxel, subdiv=subdiv,
                                       bins=bins, angle_samples=angle_samples)
    return table, levels, ext


def grid_for_volume(volume: SearchVolume, robot: RobotConfig = RobotConfig(),
                    grid: GridConfig = GridConfig()) -> tuple[np.ndarray, tuple[int, int]]:
    """Grid origin (voxel index, i32[2]) and bucketed shape ``(H, W)`` for a volume."""
    v = float(grid.voxel)
    margin = robot.circumradius + grid.goal_radius + 2 * v
    lo = volume.polygon.min(0).astype(np.float64) - margin
    hi = volume.polygon.max(0).astype(np.float64) + margin
    origin = np.floor(lo / v).astype(np.int64)
    size = np.ceil(hi / v).astype(np.int64) - origin
    size = -(-size // GRID_BUCKET) * GRID_BUCKET
    return origin.astype(np.int32), grid_bucket(int(size[0]), int(size[1]))


def grid_bucket(h: int, w: int) -> tuple[int, int]:
    """The compiled grid shape for a needed ``(h, w)`` (cells): bounded recompiles across tasks.

    Each axis is rounded up to the ladder ``{2^k, 1.5·2^k}`` (at least
    :data:`GRID_MIN` cells), and to the square of the longer axis when that at
    most doubles the cells, so rooms of similar size share one shape (one
    compile of every kernel) whichever way they are oriented. The grid only
    grows past the needed margin (same origin), so no verdict changes: poses
    inside the search volume never reach the added cells.
    """
    from mdjax_kernels.common import bucket_size

    bh, bw = bucket_size(h, minimum=GRID_MIN), bucket_size(w, minimum=GRID_MIN)
    s = max(bh, bw)
    return (s, s) if s * s <= 2 * bh * bw else (bh, bw)


def grid_bytes(shape: tuple[int, int], num_worlds: int, grid: GridConfig = GridConfig()) -> int:
    """Estimated peak bytes of :func:`build_cspace`: three dense ``bool[N H W]`` grids with int32 scatter
    scratch (16 B per cell and world), plus the packed per-bin C-space bits for ``method="cspace"``."""
    cells = int(shape[0]) * int(shape[1])
    extra = cells * int(grid.subdiv) ** 2 * int(grid.bins) * -(-int(num_worlds) // 32) * 4 * 2 \
        if grid.method == "cspace" else 0
    return cells * int(num_worlds) * 16 + extra


def check_grid_size(shape: tuple[int, int], num_worlds: int, grid: GridConfig, volume: SearchVolume) -> None:
    """Refuses, before any kernel, an occupancy grid whose cells overflow int32 indices or whose
    estimated memory (:func:`grid_bytes`) exceeds the machine's (see :mod:`mdjax.resources`)."""
    from mdjax import resources

    cells = int(shape[0]) * int(shape[1])
    sub = int(grid.subdiv) ** 2 if grid.method == "cspace" else 1
    lo, hi = volume.polygon.min(0), volume.polygon.max(0)
    span = (f"the search volume spans x {lo[0]:.6g}..{hi[0]:.6g}, y {lo[1]:.6g}..{hi[1]:.6g} m; "
            "bound it (--polygon/--bounds or the task's search_volume) or remove far points")
    if cells * sub >= 2 ** 31:
        validate.fail("grid", f"at most {2 ** 31 - 1} cells (int32 cell indices) at voxel {grid.voxel} m",
                      f"{shape[0]} x {shape[1]} cells ({span})")
    resources.require(grid_bytes(shape, num_worlds, grid), field="grid",
                      what=f"an occupancy grid of {num_worlds} worlds", hint=f"{shape[0]} x {shape[1]} cells ({span})")


def _pad_polygon(poly: np.ndarray) -> np.ndarray:
    """The polygon padded to a multiple of 8 vertices (>= 8) by repeating its last vertex: the values of
    :func:`mdjax_kernels.events.pad_polygon`, on the host (an eager jnp call costs ~8 ms per C-space)."""
    poly = np.asarray(poly, np.float32).reshape(-1, 2)
    size = max(8, -(-poly.shape[0] // 8) * 8)
    return np.concatenate([poly, np.repeat(poly[-1:], size - poly.shape[0], 0)], 0)


#: Point rows per occupancy scatter call: worlds of any size reuse one compiled scatter.
POINT_CHUNK = 8192


@trace_cache.cached(static_argnames=("shape", "voxel"))
@functools.partial(jax.jit, static_argnames=("shape", "voxel"), donate_argnums=(0, 1, 2))
def _scatter_chunk_jit(occ, flo, tgt, points, origin, floor_label, target_label, z_lo, z_hi, *, shape, voxel):
    """ORs one chunk of rows (f32[N POINT_CHUNK 4]) into the three bool[N H W] grids."""
    o, f, t = ko.occupancy_grids(points, origin, shape=shape, voxel=voxel, floor_label=floor_label,
                                 target_label=target_label, z_lo=z_lo, z_hi=z_hi)
    return occ | o, flo | f, tgt | t


def _occupancy_chunked(pts: np.ndarray, origin, floor_label, target_label, z_lo, z_hi, *, shape, voxel):
    """The three bool[N H W] grids of :func:`kernels.occupancy.occupancy_grids`, scattered
    :data:`POINT_CHUNK` rows at a time (the last chunk padded with label -1 rows, which every kernel
    drops): each cell is the OR over all rows either way, so the grids equal one call's, and the
    compiled shapes depend on N and the grid only, not on the worlds' point count. With several host
    devices (:mod:`mdjax.devices`) the worlds are split into one contiguous slice per device, each
    scattered there; the grids are joined on the first device (per-world values: the same grids)."""
    from mdjax_kernels.common import PAD_LABEL

    n, m = pts.shape[0], pts.shape[1]
    # the worlds split over the host devices (mdjax.devices), one contiguous slice scattered on each
    # (device None: the default device, as with one device)
    devs = (devices.cpu_devices() if n > 1 else []) or [None]
    bounds = [(int(sl[0]), int(sl[-1]) + 1) for sl in np.array_split(np.arange(n), len(devs)) if len(sl)]
    devs = devs[:len(bounds)]
    args = [jax.device_put((np.asarray(origin), floor_label, target_label, z_lo, z_hi), d) for d in devs]
    grids = [jax.device_put(tuple(np.zeros((hi - lo,) + tuple(shape), bool) for _ in range(3)), d)
             for (lo, hi), d in zip(bounds, devs)]
    for start in range(0, max(m, 1), POINT_CHUNK):
        part = pts[:, start: start + POINT_CHUNK]
        if part.shape[1] < POINT_CHUNK:
            full = np.zeros((n, POINT_CHUNK, 4), np.float32)
            full[..., 3] = PAD_LABEL
            full[:, : part.shape[1]] = part
            part = full
        for i, ((lo, hi), d) in enumerate(zip(bounds, devs)):
            grids[i] = _scatter_chunk_jit(*grids[i], jax.device_put(part[lo:hi], d), *args[i], shape=shape,
                                          voxel=voxel)
    if len(grids) == 1:
        return grids[0]
    return tuple(jnp.concatenate([jax.device_put(g[k], devs[0]) for g in grids], 0) for k in range(3))


@trace_cache.cached(static_argnames=("shape", "voxel", "subdiv", "ext", "levels", "run_levels", "cspace"))
@functools.partial(jax.jit, static_argnames=("shape", "voxel", "subdiv", "ext", "levels", "run_levels",
                                             "cspace"))
def _build_cspace_jit(occ, flo, tgt, origin, polygon, table, *, shape, voxel, subdiv, ext, levels, run_levels,
                       cspace):
    occ_w, flo_w, tgt_w = ko.pack_worlds(occ), ko.pack_worlds(flo), ko.pack_worlds(tgt)
    bits = kc.dilate(occ_w, table, ext=ext, levels=levels, subdiv=subdiv) if cspace else None
    runs = kc.span_table(occ_w, spans=run_levels)
    inside = ko.polygon_cells(polygon, origin, shape=shape, voxel=voxel)
    free_floor = jnp.any(flo, axis=0) & inside
    return bits, runs, occ_w, flo_w, tgt_w, free_floor


def build_cspace(worlds, volume: SearchVolume | dict | None = None, *, label: int | str | None = None,
                 robot: RobotConfig = RobotConfig(), grid: GridConfig = GridConfig(),
                 vocab: Vocabulary = DEFAULT_VOCAB, require_floor: bool = True) -> CSpace:
    """Occupancy and C-space of one task's N worlds.

    Args:
      worlds: :class:`Worlds` of one task (``points: f32[N M 4]``) or the array.
      volume: the task's convex :class:`SearchVolume`; None: the xy bounding
        box of all valid points with the robot's height band.
      label: queried label (int or class name) for goal bits; None for none.
      robot, grid: configurations (static).
      vocab: vocabulary when ``worlds`` is an array.
      require_floor: raise when C_F is empty (planning needs it; pure
        collision queries do not).

    Returns:
      :class:`CSpace`.
    """
    if not isinstance(robot, RobotConfig):
        validate.fail("robot", "a RobotConfig", type(robot).__name__)
    if not isinstance(grid, GridConfig):
        validate.fail("grid", "a GridConfig", type(grid).__name__)
    pts, vocab = _points_of(worlds, vocab)
    vol = _volume_of(volume, pts, vocab, robot)
    if label is None:
        lab = -2
    elif isinstance(label, str):
        lab = vocab.label_of(label)
    else:
        lab = int(label)
        if not 0 <= lab < vocab.num_labels:
            validate.fail("label", f"a label in [0, {vocab.num_labels - 1}]", label)
    origin, shape = grid_for_volume(vol, robot, grid)
    check_grid_size(shape, pts.shape[0], grid, vol)
    if grid.method == "cspace":
        table, levels, ext = _swept_table(float(robot.length), float(robot.width), float(grid.voxel),
                                          int(grid.subdiv), int(grid.bins), int(grid.angle_samples))
    else:
        table, levels, ext = np.zeros((1, 1, 3), np.int32), 1, 0
    n = pts.shape[0]
    poly = _pad_polygon(vol.polygon)
    occ, flo, tgt = _occupancy_chunked(np.asarray(pts, np.float32), origin, np.int32(vocab.floor), np.int32(lab),
                                       np.float32(robot.clearance), np.float32(robot.height), shape=shape,
                                       voxel=float(grid.voxel))
    bits, runs, occ_w, flo_w, tgt_w, free_floor = _build_cspace_jit(
        occ, flo, tgt, jnp.asarray(origin), jnp.asarray(poly), jnp.asarray(table),
        shape=shape, voxel=float(grid.voxel), subdiv=int(grid.subdiv), ext=ext, levels=levels,
        run_levels=_run_params(robot, grid)[1], cspace=grid.method == "cspace")
    if require_floor and not bool(np.asarray(free_floor).any()):
        validate.fail("worlds (C_F)", "floor-labelled points (label "
                      f"{vocab.floor}) in cells inside the search polygon", "an empty free floor")
    return CSpace(bits=bits, runs=runs, occupied=occ_w, floor=flo_w, target=tgt_w, free_floor=free_floor,
                  origin=jnp.asarray(origin), polygon=jnp.asarray(poly),
                  z=jnp.asarray(vol.z), num_worlds=n, robot=robot, grid=grid, label=jnp.int32(lab))


@trace_cache.cached(static_argnames=())
@jax.jit
def _collision_words_jit(configs, cs):
    return cs.check_words(configs)


def _padded(configs: np.ndarray) -> np.ndarray:
    b = configs.shape[0]
    p = bucket_size(b, minimum=64)
    return np.concatenate([configs, np.repeat(configs[-1:], p - b, 0)], 0)


def collision_words(configs, cs: CSpace, *, field: str = "configs", check_volume: bool = True) -> jax.Array:
    """u32[B Wd] packed verdicts (bit n: may collide in world n) of validated poses."""
    arr = _as_configs(configs, field=field)
    if check_volume:
        _check_inside(arr, cs, field=field)
    words = _collision_words_jit(jnp.asarray(_padded(arr)), cs)
    # sliced on the host and put back with device_put: jnp.asarray of a host array compiles per shape
    return jax.device_put(np.asarray(words)[: arr.shape[0]])


def collides(configs, cs: CSpace, *, check_volume: bool = True) -> np.ndarray:
    """bool[B N]: configuration b may collide in world n (sound: never False when it collides).

    Args:
      configs: f32[B 3] poses ``(x, y, θ)`` (metres, radians), inside the
        search polygon (``check_volume=False`` skips that check; poses off
        the grid then collide everywhere).
      cs: the task's :class:`CSpace`.
    """
    words = collision_words(configs, cs, check_volume=check_volume)
    return bitset.unpack_np(np.asarray(words), num_worlds=cs.num_worlds)


def p_coll(configs, cs: CSpace, *, delta: float = 0.05, check_volume: bool = True):
    """p̂_coll(x) = (1/N) Σ_n 1[x ∉ F(w_n)] with a two-sided Hoeffding interval.

    Returns:
      ``(p, lo, hi)``, each f64[B]; ``[lo, hi] = p ± sqrt(log(2/δ)/(2N))``
      clipped to [0, 1] (:func:`mdjax.bounds.hoeffding_interval`).
    """
    from mdjax.bounds import hoeffding_interval

    delta = validate.as_delta(delta)
    hit = collides(configs, cs, check_volume=check_volume)
    p = hit.mean(axis=1).astype(np.float64)
    lo, hi = hoeffding_interval(p, cs.num_worlds, delta)
    return p, np.atleast_1d(lo), np.atleast_1d(hi)


# -- roadmap --------------------------------------------------------------------

def roadmap_bytes(num_nodes: int, *, oversample: int = 4, num_worlds: int = 1) -> int:
    """Estimated peak bytes of the roadmap's node stage: the dense ``[V V]`` SE(2) distances of the
    k-NN (offsets, heading gaps, distances: ~16 B per pair) plus the oversampled candidates' checks."""
    v = int(num_nodes)
    return 16 * v * v + v * int(oversample) * (16 + 4 * -(-int(num_worlds) // 32))


def check_roadmap_size(num_nodes: int, *, oversample: int = 4, num_worlds: int = 1) -> None:
    """Refuses, before any kernel, a roadmap whose estimate (:func:`roadmap_bytes`) exceeds the memory."""
    from mdjax import resources

    resources.require(roadmap_bytes(num_nodes, oversample=oversample, num_worlds=num_worlds), field="num_nodes",
                      what="a roadmap", hint=f"{int(num_nodes)} nodes (k-NN over all node pairs)")


@trace_cache.cached(static_argnames=("num_nodes", "oversample"))
@functools.partial(jax.jit, static_argnames=("num_nodes", "oversample"))
def _nodes_jit(key, start, cs, *, num_nodes, oversample):
    cand = kr.sample_nodes(key, cs.free_floor, cs.origin, num=(num_nodes - 1) * oversample, voxel=cs.grid.voxel)
    words = cs.check_words(cand)
    return kr.select_nodes(start, cand, words, num_nodes=num_nodes, num_worlds=cs.num_worlds)


@trace_cache.cached(static_argnames=("k",))
@functools.partial(jax.jit, static_argnames=("k",))
def _knn_rows_jit(nodes, rows, rot_weight, *, k):
    return kr.knn_rows(nodes, rows, k=k, rot_weight=rot_weight)


def roadmap_knn(nodes, k: int, rot_weight: float) -> np.ndarray:
    """i32[V k] :func:`kernels.roadmap.knn` of the roadmap's nodes, its rows split evenly over the host
    devices (:mod:`mdjax.devices`; the [V, V] distances and the top-k are most of the roadmap build),
    side by side; one call on one device or an accelerator. The same neighbours either way."""
    v = int(nodes.shape[0])
    devs = devices.cpu_devices()
    if len(devs) < 2 or v < 2 * len(devs):
        return np.asarray(_knn_rows_jit(nodes, jnp.arange(v, dtype=jnp.int32), rot_weight, k=k))
    per = -(-v // len(devs))
    rows = np.minimum(np.arange(per * len(devs), dtype=np.int32), v - 1).reshape(len(devs), per)
    reps = devices.replicas(nodes, devs)
    parts = [_knn_rows_jit(reps[i], jax.device_put(rows[i], devs[i]), rot_weight, k=k) for i in range(len(devs))]
    return np.concatenate([np.asarray(p) for p in parts], 0)[:v]


#: Chunks per call of the all-edge kernel: roadmaps of any size reuse one compiled kernel.
SUPER_BLOCK = 8 * CHUNK_BLOCK


@trace_cache.cached(static_argnames=("chunk", "block"))
@functools.partial(jax.jit, static_argnames=("chunk", "block"))
def _chunk_hits_jit(nodes, cs, cols, trans_step, rot_step, *, chunk, block):
    """``cols: i32[3 C]``: the chunks' end nodes a, b and first pose index (one host→device copy per call)."""
    return kr.chunk_hit_words(nodes, cols[0], cols[1], cols[2], check=cs.check_words, chunk=chunk,
                              trans_step=trans_step, rot_step=rot_step, block=block)


@trace_cache.cached(static_argnames=("voxel", "window"))
@functools.partial(jax.jit, static_argnames=("voxel", "window"))
def _goal_jit(nodes, target, origin, radius, *, voxel, window):
    return kr.goal_words(nodes, target, origin, radius=radius, voxel=voxel, window=window)


def same_volume(spaces: Sequence["CSpace"], *, field: str) -> None:
    """Refuses C-spaces that do not share grid, robot, shape and origin (``field`` named in the error)."""
    first = spaces[0]
    for cs in spaces:
        if not isinstance(cs, CSpace):
            validate.fail(field, "C-spaces from build_cspace", type(cs).__name__)
    for cs in spaces[1:]:
        if (cs.grid != first.grid or cs.robot != first.robot or cs.shape != first.shape
                or not np.array_equal(np.asarray(cs.origin), np.asarray(first.origin))):
            validate.fail(field, "C-spaces of one search volume (the same grid, robot, shape and origin)",
                          f"grid {cs.grid}, shape {cs.shape}, origin {np.asarray(cs.origin).tolist()} against "
                          f"{first.grid}, {first.shape}, {np.asarray(first.origin).tolist()}")


def stack_words(spaces: Sequence["CSpace"], *, field: str = "riders") -> "CSpace":
    """One C-space whose words are those of ``spaces`` side by side (word-aligned: space ``i`` owns words
    ``[sum(Wd_<i), sum(Wd_<=i))``), so one kernel pass answers every space; :func:`word_ranges` splits the
    answers again. Each world's bit is computed from that world only, so each space's bits are exactly
    those of a pass of its own. The spaces must share grid, robot, shape and origin (C-spaces of one search
    volume), else ``field`` is named in the error."""
    first = spaces[0]
    same_volume(spaces, field=field)
    if len(spaces) == 1:
        return first
    cat = lambda name: jnp.concatenate([getattr(cs, name) for cs in spaces], -1)
    words = sum(bitset.num_words(cs.num_worlds) for cs in spaces)
    return dataclasses.replace(first, bits=None if first.bits is None else cat("bits"), runs=cat("runs"),
                               occupied=cat("occupied"), floor=cat("floor"), target=cat("target"),
                               num_worlds=words * kc.WORD)


def word_ranges(spaces: Sequence["CSpace"]) -> list[tuple[int, int]]:
    """``[lo, hi)`` word columns of each space in :func:`stack_words`."""
    out, lo = [], 0
    for cs in spaces:
        hi = lo + bitset.num_words(cs.num_worlds)
        out.append((lo, hi))
        lo = hi
    return out


def check_edges(nodes, edges, edge_mask, steps, cs: "CSpace", *, trans_step: float, rot_step: float,
                radius: float = 0.25):
    """Edge and goal bits of an edge list (no validation; used by the roadmap builders).

    Args:
      nodes: f32[V 3]; edges: i32[E 2]; edge_mask: bool[E];
      steps: i[E] interpolation intervals per edge (host array); cs: the CSpace.

    An edge's ``n + 1`` poses are checked in chunks of :data:`CHUNK` (the last
    chunk repeats the end pose), :data:`SUPER_BLOCK` chunks per kernel call
    (the last call padded with copies of chunk 0), so the compiled kernel
    depends on V, N and the grid only, never on the number of edges or
    chunks; the per-edge OR over its (contiguous) chunks runs on the host.
    The poses and verdicts are those of :func:`kernels.roadmap.edge_free_words`.

    Returns:
      ``(edge_free u32[E Wd], goal u32[V Wd])``.
    """
    return check_edges_of(nodes, edges, edge_mask, steps, [cs], trans_step=trans_step, rot_step=rot_step,
                          radius=radius)[0]


def check_edges_of(nodes, edges, edge_mask, steps, spaces: Sequence["CSpace"], *, trans_step: float,
                   rot_step: float, radius: float = 0.25) -> list[tuple]:
    """:func:`check_edges` for several C-spaces of one search volume in one pass (:func:`stack_words`):
    the poses, their trigonometry and table rows are computed once, each lookup reads every space's
    words. Returns ``[(edge_free, goal)]``, one pair per space, each equal to its own pass's."""
    cs = stack_words(spaces)
    ed = np.asarray(edges, np.int64).reshape(-1, 2)
    mask = np.asarray(edge_mask, bool)
    steps = np.asarray(steps, np.int64)
    per = np.where(mask, -(-(steps + 1) // CHUNK), 0)
    total = int(per.sum())
    first = np.concatenate([[0], np.cumsum(per)[:-1]])
    edge_of = np.repeat(np.arange(len(per)), per)
    start = (np.arange(total) - first[edge_of]) * CHUNK
    cp = max(SUPER_BLOCK, -(-total // SUPER_BLOCK) * SUPER_BLOCK)
    cols = np.zeros((3, cp), np.int32)
    cols[0, :total], cols[1, :total], cols[2, :total] = ed[edge_of, 0], ed[edge_of, 1], start
    if total:
        cols[:2, total:] = cols[:2, :1]
    nodes_j = jnp.asarray(nodes)
    # the super-blocks are independent calls: dealt out over the host devices (mdjax.devices), side by side
    reps = devices.replicas((nodes_j, cs), devices.cpu_devices() if cp > SUPER_BLOCK else [])
    parts = [_chunk_hits_jit(*reps[i % len(reps)], np.ascontiguousarray(cols[:, lo: lo + SUPER_BLOCK]),
                             trans_step, rot_step, chunk=CHUNK, block=CHUNK_BLOCK)
             for i, lo in enumerate(range(0, cp, SUPER_BLOCK))]
    window = int(math.ceil(radius / cs.grid.voxel)) + 1
    goal = _goal_jit(nodes_j, cs.target, cs.origin, radius, voxel=cs.grid.voxel, window=window)
    hits = np.concatenate([np.asarray(h) for h in parts], 0)[:total]
    real = per > 0
    any_hit = np.bitwise_or.reduceat(hits, first[real], axis=0) if total else None
    out = []
    for space, (lo, hi) in zip(spaces, word_ranges(spaces)):
        free = np.zeros((len(per), hi - lo), np.uint32)
        if total:
            free[real] = ~any_hit[:, lo:hi] & bitset.full_np(space.num_worlds)[None]
        out.append((jax.device_put(free), goal if len(spaces) == 1 else jax.device_put(np.asarray(goal)[:, lo:hi])))
    return out


def undirected_edges(nbrs: np.ndarray) -> np.ndarray:
    """i32[E 2] unique undirected edges ``i < j`` (sorted) from ``nbrs: i32[V k]``."""
    v, k = nbrs.shape
    i = np.repeat(np.arange(v, dtype=np.int64), k)
    j = nbrs.reshape(-1).astype(np.int64)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(lo * v + hi)
    return np.stack([key // v, key % v], -1).astype(np.int32)


@trace_cache.cached(static_argnames=())
@jax.jit
def _edge_geometry_jit(nodes, edges, trans_step, rot_step):
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    n = kr.edge_steps(a, b, trans_step=trans_step, rot_step=rot_step)
    dxy = b[:, :2] - a[:, :2]
    length = jnp.sqrt(jnp.sum(dxy * dxy, -1))
    rot = jnp.abs(kr.wrap_angle(b[:, 2] - a[:, 2]))
    return n, length, rot


def build_roadmap(cs: CSpace, start, **kwargs) -> Roadmap:
    """PRM in C_F with every-edge × every-world validity and per-node goal bits: the roadmap of
    :func:`build_roadmap_and_riders` without riders (same arguments)."""
    return build_roadmap_and_riders(cs, start, **kwargs)[0]


def build_roadmap_and_riders(cs: CSpace, start, *, num_nodes: int = 3000, k: int = DEFAULT_K, seed: int = 0,
                             radius: float = 0.25, trans_step: float = 0.05, rot_step: float = 0.10,
                             oversample: int = 4, rot_weight: float = kr.ROT_WEIGHT,
                             timings: dict | None = None, riders: Sequence[CSpace] = ()
                             ) -> tuple[Roadmap, tuple[Roadmap, ...]]:
    """PRM in C_F with every-edge × every-world validity and per-node goal bits, and the same
    roadmap's bits in other C-spaces of the task (``riders``) from the same edge pass.

    Args:
      cs: the task's :class:`CSpace` (its ``label`` sets the goal cells).
      start: f32[3] start pose ``(x, y, θ)`` inside the search polygon, free
        in at least one world; it becomes node 0.
      num_nodes: V including the start (default 3000).
      k: neighbours per node (default 30: about 5·10⁴ unique edges for 3000 nodes).
      seed: PRNG seed; the roadmap is a deterministic function of it.
      radius: goal radius (m), at most ``cs.grid.goal_radius``.
      trans_step, rot_step: interpolation steps (m, rad).
      oversample: candidates drawn per node (those free in some world are kept first).
      rot_weight: metres per radian in the SE(2) distance.
      timings: optional dict; receives wall seconds ``roadmap_build`` (node
        sampling, k-NN, edge list) and ``edge_checks`` (all edges × all
        worlds and goal bits), each synchronised with ``block_until_ready``.
      riders: C-spaces of the same search volume whose edge and goal bits on
        this roadmap are computed in the same pass (:func:`check_edges_of`);
        the nodes are drawn from ``cs`` alone. Their roadmaps are in
        the second return value, each equal to :func:`recheck_roadmap` of
        the roadmap in that C-space.

    Returns:
      ``(roadmap, riders' roadmaps)``: :class:`Roadmap` and a tuple of them.
    """
    import time
    if not isinstance(cs, CSpace):
        validate.fail("cspace", "a CSpace from build_cspace", type(cs).__name__)
    riders = tuple(riders)
    same_volume((cs,) + riders, field="riders")
    st = _as_configs(start, field="start")
    if st.shape[0] != 1:
        validate.fail("start", "one pose (x, y, theta)", f"shape {np.asarray(start).shape}")
    _check_inside(st, cs, field="start")
    num_nodes = validate.as_ints([num_nodes], field="num_nodes", minimum=2)[0]
    k = validate.as_ints([k], field="k", minimum=1, maximum=num_nodes - 1)[0]
    oversample = validate.as_ints([oversample], field="oversample", minimum=1)[0]
    check_roadmap_size(num_nodes, oversample=oversample, num_worlds=cs.num_worlds)
    trans_step = validate.as_positive(trans_step, field="trans_step")
    rot_step = validate.as_positive(rot_step, field="rot_step")
    rot_weight = float(rot_weight)
    if not (math.isfinite(rot_weight) and rot_weight >= 0):
        validate.fail("rot_weight", "a finite number >= 0", rot_weight)
    radius = validate.as_positive(radius, field="radius")
    if radius > cs.grid.goal_radius + 1e-9:
        validate.fail("radius", f"at most grid.goal_radius={cs.grid.goal_radius} (the grid margin)", radius)
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        validate.fail("seed", "an integer", seed)
    sw = np.asarray(collision_words(st, cs, field="start"))
    if not (bitset.unpack_np(sw, num_worlds=cs.num_worlds)[0] == 0).any():
        validate.fail("start", "a pose free in at least one world", f"{st[0].tolist()} collides in all "
                      f"{cs.num_worlds} worlds")
    t0 = time.perf_counter()
    nodes = _nodes_jit(jax.random.PRNGKey(seed), jnp.asarray(st[0]), cs, num_nodes=num_nodes,
                       oversample=oversample)
    edges = undirected_edges(roadmap_knn(nodes, k, np.float32(rot_weight)))
    e = edges.shape[0]
    ep = max(EDGE_BUCKET, -(-e // EDGE_BUCKET) * EDGE_BUCKET)
    pad = ep - e
    edges_p = np.concatenate([edges, np.zeros((pad, 2), np.int32)], 0)
    mask = np.concatenate([np.ones(e, bool), np.zeros(pad, bool)])
    n, length, rot = (np.asarray(x) for x in _edge_geometry_jit(nodes, jnp.asarray(edges_p), trans_step, rot_step))
    steps = int(n[:e].max()) + 1
    steps = -(-steps // 4) * 4
    t1 = time.perf_counter()
    checked = check_edges_of(nodes, edges_p, mask, np.where(mask, n, 1), (cs,) + riders, trans_step=trans_step,
                             rot_step=rot_step, radius=radius)
    if timings is not None:
        jax.block_until_ready(checked)
        timings["roadmap_build"] = t1 - t0
        timings["edge_checks"] = time.perf_counter() - t1
    live = lambda x: jnp.asarray(np.where(mask, x, 0).astype(x.dtype))
    rm = Roadmap(nodes=nodes, edges=jnp.asarray(edges_p), edge_mask=jnp.asarray(mask), edge_free=checked[0][0],
                 goal=checked[0][1], length=live(length), rotation=live(rot),
                 steps=jnp.asarray(np.where(mask, n, 1).astype(np.int32)), num_worlds=cs.num_worlds, num_edges=e,
                 max_steps=steps, trans_step=trans_step, rot_step=rot_step)
    return rm, tuple(dataclasses.replace(rm, edge_free=f, goal=g, num_worlds=r.num_worlds)
                     for r, (f, g) in zip(riders, checked[1:]))


def recheck_roadmap(rm: Roadmap, cs: CSpace, *, radius: float = 0.25) -> Roadmap:
    """The same roadmap (nodes, edges, interpolation) with edge and goal bits of another CSpace.

    Use it to score one roadmap under several world sets (baselines, GT
    replay): only ``edge_free``, ``goal`` and ``num_worlds`` change.
    """
    if not isinstance(rm, Roadmap):
        validate.fail("roadmap", "a Roadmap from build_roadmap", type(rm).__name__)
    if not isinstance(cs, CSpace):
        validate.fail("cspace", "a CSpace from build_cspace", type(cs).__name__)
    radius = validate.as_positive(radius, field="radius")
    if radius > cs.grid.goal_radius + 1e-9:
        validate.fail("radius", f"at most grid.goal_radius={cs.grid.goal_radius} (the grid margin)", radius)
    free, goal = check_edges(rm.nodes, rm.edges, rm.edge_mask, np.asarray(rm.steps), cs, trans_step=rm.trans_step,
                             rot_step=rm.rot_step, radius=radius)
    return dataclasses.replace(rm, edge_free=free, goal=goal, num_worlds=cs.num_worlds)


@trace_cache.cached(static_argnames=("steps",))
@functools.partial(jax.jit, static_argnames=("steps",))
def _edge_poses_jit(nodes, edges, trans_step, rot_step, *, steps):
    return kr.edge_poses(nodes, edges, steps=steps, trans_step=trans_step, rot_step=rot_step)


def edge_poses(rm: Roadmap, edge_ids) -> list[np.ndarray]:
    """The checked poses of roadmap edges, in stored direction ``i → j``.

    Args:
      rm: the roadmap.
      edge_ids: i[L] edge indices (< ``rm.num_edges``).

    Returns:
      L arrays f32[n_e + 1, 3]: exactly the poses :func:`build_roadmap` checked.
    """
    ids = np.asarray(edge_ids, np.int64).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= rm.num_edges):
        validate.fail("edge_ids", f"indices in [0, {rm.num_edges - 1}]", ids.tolist())
    if ids.size == 0:
        return []
    p = bucket_size(ids.size, minimum=64)
    sel = np.concatenate([ids, np.repeat(ids[-1:], p - ids.size)])
    edges = jnp.asarray(np.asarray(rm.edges)[sel])
    n = np.asarray(rm.steps)[ids]
    steps = max(8, 1 << int(n.max()).bit_length())  # >= max n + 1, a power of two: bounded recompiles
    poses = np.asarray(_edge_poses_jit(rm.nodes, edges, rm.trans_step, rm.rot_step, steps=steps))
    return [poses[i, : n[i] + 1] for i in range(ids.size)]


def edge_index(rm: Roadmap) -> dict[tuple[int, int], int]:
    """``{(i, j): e}`` for the real edges (``i < j``)."""
    ed = np.asarray(rm.edges)[: rm.num_edges]
    return {(int(a), int(b)): e for e, (a, b) in enumerate(ed)}


def path_edges(rm: Roadmap, path: Sequence[int], *, index: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Edge ids and directions (True: stored ``i → j``) along a node path."""
    path = [int(p) for p in path]
    if any(p < 0 or p >= rm.num_nodes for p in path):
        validate.fail("path", f"node ids in [0, {rm.num_nodes - 1}]", path)
    if index is not None:
        ids, fwd = [], []
        for a, b in zip(path[:-1], path[1:]):
            key = (min(a, b), max(a, b))
            if key not in index:
                validate.fail("path", "consecutive nodes joined by a roadmap edge", f"no edge {a}-{b}")
            ids.append(index[key])
            fwd.append(a < b)
        return np.asarray(ids, np.int64), np.asarray(fwd, bool)
    # No dict of all E edges (a Python loop over E per call): a sorted-key lookup of the path's edges only.
    p = np.asarray(path, np.int64)
    a, b = p[:-1], p[1:]
    v = int(rm.num_nodes)
    ed = np.asarray(rm.edges)[: rm.num_edges].astype(np.int64)
    keys = ed[:, 0] * v + ed[:, 1]
    order = np.argsort(keys, kind="stable")
    want = np.minimum(a, b) * v + np.maximum(a, b)
    pos = np.minimum(np.searchsorted(keys[order], want), max(len(keys) - 1, 0))
    hit = (keys[order][pos] == want) if len(keys) else np.zeros(len(want), bool)
    if not hit.all():
        i = int(np.argmin(hit))
        validate.fail("path", "consecutive nodes joined by a roadmap edge", f"no edge {int(a[i])}-{int(b[i])}")
    return order[pos].astype(np.int64), a < b


def path_poses(rm: Roadmap, path: Sequence[int], *, index: dict | None = None) -> np.ndarray:
    """f32[P 3]: every checked pose along a node path, in travel order.

    Consecutive edges share their end node once; a one-node path gives that
    node. The poses are those :func:`build_roadmap` checked (edges stored
    ``i → j`` are reversed when travelled ``j → i``).
    """
    path = [int(p) for p in path]
    if not path:
        validate.fail("path", "at least one node", path)
    if len(path) == 1:
        if not 0 <= path[0] < rm.num_nodes:
            validate.fail("path", f"node ids in [0, {rm.num_nodes - 1}]", path)
        return np.asarray(rm.nodes)[path[0]][None].astype(np.float32)
    ids, fwd = path_edges(rm, path, index=index)
    parts = edge_poses(rm, ids)
    out = []
    for i, (p, f) in enumerate(zip(parts, fwd)):
        p = p if f else p[::-1]
        out.append(p if i == 0 else p[1:])
    return np.concatenate(out, 0).astype(np.float32)
