"""Open3D's statistical outlier rule, with an exact grid k-nearest-neighbour search compiled by numba.

The rule (C++ ``open3d::geometry::PointCloud::RemoveStatisticalOutliers``,
``open3d.geometry.PointCloud.remove_statistical_outlier``), for one cloud of
``n >= 1`` points and ``k = neighbors``:

* ``d_i1 <= ... <= d_ik'``: the squared distances from point ``i`` to its
  ``k' = min(k, n)`` nearest points, the point itself (distance 0) included;
* ``a_i = (((0 + sqrt(d_i1)) + sqrt(d_i2)) + ...) / k'`` (``std::accumulate``
  in the KD-tree's ascending order);
* ``mean = (sum over a_i > 0 of a_i) / n`` and
  ``std = sqrt((sum over a_i > 0 of (a_i - mean)^2) / (n - 1))``, both sums
  running over the points in index order, the divisors counting every point;
* point ``i`` is kept iff ``0 < a_i < mean + std_ratio * std``. A one-point
  cloud keeps nothing (``std`` is 0/0 = NaN); duplicated points with at
  least ``k`` copies have ``a_i = 0`` and are removed.

Backends (``LiftSettings.outlier_backend``): ``"open3d"`` calls Open3D
(nanoflann KD-tree; single-threaded here, GIL held); ``"grid"`` finds the same
``k'`` smallest squared distances on a uniform grid and applies the same
float64 formula in the same order:

1. points are counting-sorted into cubic cells over the cloud's bounding
   box (CSR cell starts), on levels of edge ``c, 3c, 9c, ...`` (``c`` about
   1.6 x the estimated k-th neighbour distance, grown until the finest grid
   has at most ``8 n + 64`` cells; any ``c`` is exact, only speed changes);
2. the queries are visited in Morton (Z-curve) order of cells of edge ``c/2``
   (a radix sort), in chunks of ``CHUNK`` (the tasks; the chunks of all
   clouds of a batch are shared out over ``numba.get_num_threads()`` threads in
   one call, thread ``w`` taking tasks ``w, w + threads, ...``, so the values do
   not depend on the thread count); a point's search radius
   ``R`` starts at ``GROWTH`` x the previous point's k-th distance. Every point
   of every cell that a ball of radius ``R`` can reach (cell bounds padded by
   1e-9 cells against rounding) is compared, on the finest level whose cells
   are at least ``R / SPAN`` wide; if at least ``k'`` points lie within ``R``,
   the ``k'`` smallest distances among them are the exact ``k'`` smallest of
   the cloud (ties at the ``k'``-th distance have equal values, so the sum is
   the same whichever tied point is taken); otherwise ``R`` grows (x1.5 to
   x4) and the search repeats, up to the whole box, so isolated points far
   away are exact too. The distances within ``R`` are put in ascending order
   by a 32-input sorting network (:mod:`perception._sortnet`) when there are
   at most 32 of them (~90 % of the queries), otherwise the ``k'`` smallest by
   a bucket pass (``d / R^2`` is about uniform on a surface) and an insertion
   sort of the nearly sorted head;
3. squared distances are ``(dx*dx + dy*dy) + dz*dz`` in float64, as
   nanoflann's L2 adaptor sums them (numba does not contract to FMA without
   ``fastmath``).

The compiled sums follow Open3D's order, but Open3D's own binary may round
``mean + std_ratio * std`` or the squared-deviation sum differently (FMA
contraction, 1 ulp). A cloud in which some ``a_i`` lies within
``DECISION_TOL`` (relative) of its threshold is therefore recomputed with
Open3D, so the kept set is Open3D's in every case.
"""

from __future__ import annotations

import os
import threading

import numba
import numpy as np
import open3d as o3d

from mdjax.validate import fail
from mdjax_kernels.common import on_threads
from perception._sortnet import WIDTH, sort32

# numba's default OpenMP threading layer calls omp_set_num_threads on the libgomp that torch
# shares: after one parallel call torch.get_num_threads() went from 1 to 2 (measured), which
# changes every later torch stage and Open3D's OpenMP loops. The workqueue layer has its own
# threads; it is not re-entrant, so any parallel=True call must hold _PARALLEL_LOCK (there is none
# left: perception.filter's voxel kernels also run on on_threads). The lock guards _SCRATCH. NUMBA_THREADING_LAYER in the environment still wins. This module's own kernels are not
# parallel=True (parfor doubled the
# search kernel's first compile, 27 s against 12 s): plain nogil kernels, one call per thread, on
# Python threads (mdjax_kernels.common.on_threads). The kernels also fill and copy arrays element by element rather than
# by row or slice assignment, .copy(), np.zeros or np.arange: each of those compiles its own numba
# overload on first use (a row assignment also its shape-mismatch message code, numba's string
# functions), ~2.5 s of a fresh checkout's first call together.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
_PARALLEL_LOCK = threading.Lock()
#: largest scratch buffer kept between calls (bytes).
SCRATCH_BYTES = 256 << 20
_SCRATCH = [np.empty(0)]

#: values of ``LiftSettings.outlier_backend``.
BACKENDS = ("grid", "open3d")
#: relative band around the threshold inside which the grid backend defers to Open3D.
DECISION_TOL = 1e-9
#: the finest cell edge in units of the estimated k-th neighbour distance (speed only; any value is exact).
CELL_RADII = 1.6
#: most cells of the finest grid per point (memory: 8 bytes per cell and level).
MAX_CELLS_PER_POINT = 8
#: cell edge ratio between grid levels, and most levels.
LEVEL_RATIO = 3.0
LEVELS = 4
#: a search of radius r uses the finest level whose cell edge is >= r / SPAN.
SPAN = 3.0
#: consecutive queries (Morton order) per task; each starts its radius from the previous point's.
CHUNK = 256
#: the next query's radius in units of the previous query's k-th distance.
GROWTH = 1.1


def statistical_keep(xyz: np.ndarray, *, neighbors: int, std_ratio: float, backend: str = "grid",
                     info: dict | None = None) -> np.ndarray:
    """``bool[n]``: the points of one cloud that Open3D's statistical outlier removal keeps.

    Args:
      xyz: f[n 3] points in metres (converted to float64, as Open3D's ``Vector3dVector``).
      neighbors: ``k`` of the rule (module docstring), >= 1.
      std_ratio: the threshold in standard deviations, > 0.
      backend: ``"grid"`` (compiled grid search) or ``"open3d"``.
      info: if a dict, ``info["open3d_recomputed"]`` is incremented when the grid backend
        defers a cloud to Open3D (an ``a_i`` within ``DECISION_TOL`` of the threshold).
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        fail("xyz", "shape [n 3]", f"shape {xyz.shape}")
    return statistical_keep_clouds(xyz, np.array([0, xyz.shape[0]]), neighbors=neighbors, std_ratio=std_ratio,
                                   backend=backend, info=info)


def statistical_keep_clouds(xyz: np.ndarray, bounds: np.ndarray, *, neighbors: int, std_ratio: float,
                            backend: str = "grid", info: dict | None = None) -> np.ndarray:
    """``bool[n]``: :func:`statistical_keep` of each cloud ``xyz[bounds[i]:bounds[i + 1]]``, all in one call.

    With the grid backend the neighbour searches of all clouds run in one call on
    ``numba.get_num_threads()`` threads (the tasks of every cloud share the threads); each cloud's
    statistic and decision are its own.

    Args:
      xyz: f[n 3] points in metres, the clouds one after another.
      bounds: i[S+1] non-decreasing cloud boundaries, ``bounds[0] = 0``, ``bounds[-1] = n``.
      neighbors, std_ratio, backend, info: as :func:`statistical_keep` (``info`` counts the clouds deferred).
    """
    if backend not in BACKENDS:
        fail("outlier_backend", f"one of {BACKENDS}", backend)
    if int(neighbors) != neighbors or neighbors < 1 or not std_ratio > 0:
        fail("outlier parameters", "an integer neighbors >= 1 and std_ratio > 0", (neighbors, std_ratio))
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        fail("xyz", "shape [n 3]", f"shape {xyz.shape}")
    bounds = np.asarray(bounds, dtype=np.int64)
    if bounds.ndim != 1 or bounds.shape[0] < 2 or bounds[0] != 0 or bounds[-1] != xyz.shape[0] or \
            bool((np.diff(bounds) < 0).any()):
        fail("bounds", f"non-decreasing cloud boundaries from 0 to {xyz.shape[0]}", bounds)
    keep = np.zeros(xyz.shape[0], dtype=bool)
    if not np.isfinite(xyz).all():
        fail("xyz", "finite coordinates", "NaN or infinite values")
    todo = [i for i in range(bounds.shape[0] - 1) if bounds[i + 1] > bounds[i]]
    if backend == "grid" and todo:
        a = mean_knn_distances(xyz, bounds, int(neighbors))
        left = []
        for i in todo:
            lo, hi = bounds[i], bounds[i + 1]
            keep[lo:hi], near = _decide(a[lo:hi], float(std_ratio), DECISION_TOL)
            if near:
                left.append(i)
                if info is not None:
                    info["open3d_recomputed"] = info.get("open3d_recomputed", 0) + 1
        todo = left
    for i in todo:
        lo, hi = bounds[i], bounds[i + 1]
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[lo:hi]))
        _, ind = pc.remove_statistical_outlier(nb_neighbors=int(neighbors), std_ratio=float(std_ratio))
        keep[lo + np.asarray(ind, dtype=np.int64)] = True
    return keep


def mean_knn_distance(xyz: np.ndarray, k: int) -> np.ndarray:
    """``f64[n]``: ``a_i``, the mean distance of each point to its ``min(k, n)`` nearest points (itself included).

    Args:
      xyz: f64[n 3] points in metres, n >= 1, C-contiguous.
      k: neighbours, >= 1.
    """
    return mean_knn_distances(xyz, np.array([0, xyz.shape[0]], dtype=np.int64), k)


def mean_knn_distances(xyz: np.ndarray, bounds: np.ndarray, k: int) -> np.ndarray:
    """``f64[n]``: :func:`mean_knn_distance` of each cloud ``xyz[bounds[i]:bounds[i + 1]]`` (searches in one call).

    Args:
      xyz: f64[n 3] finite points in metres, C-contiguous.
      bounds: i64[S+1] cloud boundaries (:func:`statistical_keep_clouds`); empty clouds are skipped.
      k: neighbours, >= 1.
    """
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    bounds = np.ascontiguousarray(bounds, dtype=np.int64)
    ns = bounds.shape[0] - 1
    lo = np.zeros((ns, 3))
    edges = np.ones((ns, LEVELS))
    dims = np.ones((ns, LEVELS, 3), dtype=np.int64)
    nlev = np.zeros(ns, dtype=np.int64)
    for i in range(ns):
        if bounds[i + 1] > bounds[i]:
            lo[i], e, d = _levels(xyz[bounds[i]:bounds[i + 1]], k)
            nlev[i] = len(e)
            edges[i, :len(e)], dims[i, :len(e)] = e, d
    # CSR starts of (cloud i, level l) from soff[i * LEVELS + l]
    cells = np.where(np.arange(LEVELS)[None, :] < nlev[:, None], dims.prod(-1) + 1, 0).reshape(-1)
    soff = np.concatenate([[0], np.cumsum(cells)]).astype(np.int64)
    first = np.concatenate([np.arange(bounds[i], bounds[i + 1], CHUNK) for i in range(ns)] + [np.zeros(0, np.int64)])
    cloud = np.searchsorted(bounds, first, side="right") - 1
    tasks = np.stack([cloud, first, np.minimum(first + CHUNK, bounds[cloud + 1])], axis=1).astype(np.int64)
    n = xyz.shape[0]
    threads = numba.get_num_threads()
    mx = int(np.diff(bounds).max())
    with _PARALLEL_LOCK:
        # int32 cell starts (half the cache footprint of the counting sort and the searches)
        starts = np.zeros(soff[-1], np.int32 if n < 2 ** 31 else np.int64)
        sx = _scratch(LEVELS * n * 3).reshape(LEVELS, -1, 3)
        order = np.empty(n, np.int64)
        queries = np.empty(n, np.int64)
        on_threads(_bin_worker, threads=min(threads, max(ns, 1)),
                   args=(xyz, bounds, lo, edges, dims, nlev, soff, sx, starts, order, queries))
        out = np.empty(n)
        on_threads(_knn_worker, threads=min(threads, max(tasks.shape[0], 1)),
                   args=(sx, starts, soff, order, queries, bounds, tasks, lo, edges, dims, nlev, k, SPAN, GROWTH,
                         max(mx, WIDTH) + 1, out))
        return out


def _scratch(size):
    """A float64 buffer of ``size`` entries, reused between calls (held under ``_PARALLEL_LOCK``) up to
    ``SCRATCH_BYTES``: the per-level copies of a batch (~40 MB for 16 clouds of 22k points) would
    otherwise be mapped afresh by every call, and their page faults cost ~2 ms per cloud."""
    if size * 8 > SCRATCH_BYTES:
        return np.empty(size)
    if _SCRATCH[0].shape[0] < size:
        _SCRATCH[0] = np.empty(size)
    return _SCRATCH[0][:size]


def _levels(xyz, k):
    """The grid levels of one cloud: ``(lo f64[3], edges f64[L], dims i64[L 3])`` (module docstring, step 1)."""
    n = xyz.shape[0]
    lo, hi = _box(xyz)
    ext = hi - lo
    c = _cell_edge(xyz, lo, ext, k)
    while float(np.prod(np.floor(ext / c) + 1)) > MAX_CELLS_PER_POINT * n + 64:
        c *= 1.25
    edges, dims = [], []
    while True:  # levels c, 3c, 9c, ... until a level has at most 2 cells per axis
        d = np.floor(ext / c).astype(np.int64) + 1
        edges.append(c)
        dims.append(d)
        if int(d.max()) <= 2 or len(edges) == LEVELS:
            break
        c *= LEVEL_RATIO
    return lo, np.array(edges), np.array(dims)


def _cell_edge(xyz, lo, ext, k):
    """The finest cell edge: ``CELL_RADII`` x an estimate of the k-th neighbour distance of a
    surface cloud, ``sqrt(k / (pi sigma))``, with the surface density ``sigma`` taken from the
    point-weighted occupancy of a first grid (speed only; any edge is exact)."""
    n = xyz.shape[0]
    e = np.maximum(ext, 1e-9 * max(float(ext.max()), 1e-3))
    area = 2.0 * (e[0] * e[1] + e[1] * e[2] + e[0] * e[2])
    c = max(2.0 * float(np.sqrt(area / n)), 1e-9)
    while float(np.prod(np.floor(ext / c) + 1)) > 4.0 * n + 64:
        c *= 1.25
    occ = _occupancy(xyz, lo, c, np.floor(ext / c).astype(np.int64) + 1)
    sigma = occ / (1.5 * c * c)
    return max(CELL_RADII * float(np.sqrt(k / (np.pi * sigma))), 1e-9)


@numba.njit(cache=True, nogil=True)
def _box(xyz):
    """``(lo f64[3], hi f64[3])``: the bounding box of ``xyz f64[n 3]`` (n >= 1; numpy's axis-0 min/max
    over three columns took ~0.7 ms each on 20k points)."""
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = xyz[0, a]
        hi[a] = xyz[0, a]
    for i in range(1, xyz.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], xyz[i, a])
            hi[a] = max(hi[a], xyz[i, a])
    return lo, hi


@numba.njit(cache=True, nogil=True)
def _occupancy(xyz, lo, c, dims):
    """Point-weighted mean number of points in a point's cell (``sum count^2 / n``)."""
    n = xyz.shape[0]
    cnt = np.empty(dims[0] * dims[1] * dims[2], np.int64)
    for j in range(cnt.shape[0]):
        cnt[j] = 0
    for i in range(n):
        cnt[_cell_of(xyz[i], lo, c, dims)] += 1
    s = 0.0
    for j in range(cnt.shape[0]):
        s += cnt[j] * cnt[j]
    return s / n


@numba.njit(cache=True, nogil=True, inline="always")
def _cell_of(p, lo, c, dims):
    ix = min(max(int(np.floor((p[0] - lo[0]) / c)), 0), dims[0] - 1)
    iy = min(max(int(np.floor((p[1] - lo[1]) / c)), 0), dims[1] - 1)
    iz = min(max(int(np.floor((p[2] - lo[2]) / c)), 0), dims[2] - 1)
    return (ix * dims[1] + iy) * dims[2] + iz


@numba.njit(cache=True, nogil=True)
def _bin_worker(xyz, bounds, lo, edges, dims, nlev, soff, sx, starts, order, queries, w, threads):
    """Counting sort of the points of clouds ``w, w + threads, ...`` into the cells of their levels.

    Fills ``sx`` (``f64[L n 3]``, level ``l``: each cloud's points in cell order, in its own
    ``bounds`` range), ``starts`` (zeros on entry, ``i32/i64[soff[-1]]``: CSR cell starts as
    global point positions, cloud ``i`` level ``l`` from ``soff[i * L + l]``), ``order i64[n]``
    (the input index of each slot of the level-0 order) and ``queries i64[n]`` (each cloud's
    level-0 slots in Morton order of cells of half the finest edge), in those clouds' ranges.
    """
    nl = edges.shape[1]
    for i in range(w, bounds.shape[0] - 1, threads):
        b0, b1 = bounds[i], bounds[i + 1]
        m = b1 - b0
        if m == 0:
            continue
        lin = np.empty(m, np.int64)
        for l in range(nlev[i]):
            st = starts[soff[i * nl + l]:soff[i * nl + l + 1]]
            st[0] = b0
            for j in range(m):
                lin[j] = _cell_of(xyz[b0 + j], lo[i], edges[i, l], dims[i, l])
                st[lin[j] + 1] += 1
            for j in range(1, st.shape[0]):
                st[j] += st[j - 1]
            fill = np.empty(st.shape[0] - 1, np.int64)
            for j in range(fill.shape[0]):
                fill[j] = st[j]
            for j in range(m):
                for a in range(3):  # element-wise: a row assignment compiles numba's shape-mismatch message code
                    sx[l, fill[lin[j]], a] = xyz[b0 + j, a]
                if l == 0:
                    order[fill[lin[j]]] = b0 + j
                fill[lin[j]] += 1
        _morton_order(sx[0, b0:b1], lo[i], 0.5 * edges[i, 0], queries[b0:b1])
        for j in range(m):
            queries[b0 + j] += b0


@numba.njit(cache=True, nogil=True)
def _morton_order(p, lo, c, out):
    """``out``: the indices of ``p f64[m 3]`` sorted by the Z-curve key of their cells of edge ``c``
    (10 bits per axis, clamped; ties keep index order): an LSD radix sort of 3 x 10 bits."""
    m = p.shape[0]
    key = np.empty(m, np.int64)
    for j in range(m):
        q = 0
        for a in range(3):
            v = min(max(int(np.floor((p[j, a] - lo[a]) / c)), 0), 1023)
            for bit in range(10):
                q |= ((v >> bit) & 1) << (3 * bit + a)
        key[j] = q
    cur = np.empty(m, np.int64)
    for j in range(m):
        cur[j] = j
    nxt = np.empty(m, np.int64)
    cnt = np.empty(1025, np.int64)
    for sh in range(0, 30, 10):
        for r in range(1025):
            cnt[r] = 0
        for j in range(m):
            cnt[((key[cur[j]] >> sh) & 1023) + 1] += 1
        for r in range(1, 1025):
            cnt[r] += cnt[r - 1]
        for j in range(m):
            r = (key[cur[j]] >> sh) & 1023
            nxt[cnt[r]] = cur[j]
            cnt[r] += 1
        cur, nxt = nxt, cur
    for j in range(m):
        out[j] = cur[j]


@numba.njit(cache=True, nogil=True)
def _knn_worker(sx, starts, soff, order, queries, bounds, tasks, lo, edges, dims, nlev, k, span, growth, size, out,
                w, threads):
    """``out f64[n]`` (input order): ``a_i`` of the points of tasks ``w, w + threads, ...``, each within its
    own cloud.

    ``tasks i64[T 3]``: (cloud, first, end) runs of ``queries``; each task starts its radius afresh, so
    the values do not depend on which thread runs it. ``size``: the buffers' length (at least the
    largest cloud and ``WIDTH``, plus one), allocated once per call.
    """
    nl = edges.shape[1]
    buf = np.empty(size)
    key = np.empty(size, np.int64)
    hist = np.empty(size + 2, np.int64)
    head = np.empty(size)
    for task in range(w, tasks.shape[0], threads):
        i, t0, t1 = tasks[task, 0], tasks[task, 1], tasks[task, 2]
        kk = min(k, bounds[i + 1] - bounds[i])
        nli = nlev[i]
        rad = edges[i, 0]
        for t in range(t0, t1):
            q = queries[t]
            px, py, pz = sx[0, q, 0], sx[0, q, 1], sx[0, q, 2]
            while True:
                lev = 0
                while lev < nli - 1 and rad > span * edges[i, lev]:
                    lev += 1
                nb = _within(sx, starts, soff[i * nl + lev], lev, px, py, pz, lo[i], edges[i, lev],
                             dims[i, lev, 0], dims[i, lev, 1], dims[i, lev, 2], rad, buf)
                if nb >= kk:
                    break
                rad *= max(1.5, min(4.0, 1.2 * np.sqrt(kk / max(nb, 1))))
            if nb <= WIDTH:  # most queries: a branch-free sorting network
                sort32(buf, nb, head)
            else:
                _smallest_sorted(buf, nb, kk, rad * rad, key, hist, head)
            s = 0.0
            for j in range(kk):
                s += np.sqrt(head[j])
            out[order[q]] = s / kk
            rad = growth * np.sqrt(head[kk - 1]) + 1e-9 * edges[i, 0]


@numba.njit(cache=True, nogil=True, inline="always")
def _within(sx, starts, so, lev, px, py, pz, lo, c, d0, d1, d2, rad, buf):
    """Appends to ``buf`` the squared distances ``<= rad^2`` from ``(px, py, pz)`` to the points of
    level ``lev`` (cell edge ``c``, dims ``d0 x d1 x d2``, CSR starts from ``starts[so]``) in the
    cells a ball of radius ``rad`` can reach; returns how many (``>= kk``: certified, the module docstring).

    Every point of those cells is compared; the distances within ``rad`` are appended without
    branches (a column's z-run of cells is one contiguous CSR range).
    """
    r2 = rad * rad
    span = rad / c * (1.0 + 1e-9) + 1e-9
    u0 = (px - lo[0]) / c
    u1 = (py - lo[1]) / c
    u2 = (pz - lo[2]) / c
    x0, x1 = max(int(np.floor(u0 - span)), 0), min(int(np.floor(u0 + span)), d0 - 1)
    y0, y1 = max(int(np.floor(u1 - span)), 0), min(int(np.floor(u1 + span)), d1 - 1)
    z0, z1 = max(int(np.floor(u2 - span)), 0), min(int(np.floor(u2 + span)), d2 - 1)
    cc = c * c
    nb = 0
    for ix in range(x0, x1 + 1):
        gx = _gap(ix, u0)
        for iy in range(y0, y1 + 1):
            gy = _gap(iy, u1)
            if (gx * gx + gy * gy) * cc > r2:
                continue
            base = so + (ix * d1 + iy) * d2
            for j in range(starts[base + z0], starts[base + z1 + 1]):
                dx = sx[lev, j, 0] - px
                dy = sx[lev, j, 1] - py
                dz = sx[lev, j, 2] - pz
                d = (dx * dx + dy * dy) + dz * dz
                buf[nb] = d
                nb += d <= r2
    return nb


@numba.njit(cache=True, nogil=True, inline="always")
def _smallest_sorted(buf, nb, kk, r2, key, hist, head):
    """``head[:kk]``: the ``kk`` smallest of ``buf[:nb]`` (``kk <= nb``, all in ``[0, r2]``), ascending.

    Bucket ``floor(d * (nb + 1) / r2)`` is monotone in ``d``; the buckets up to the one holding
    the ``kk``-th value are scattered in bucket order (equal values share a bucket) and the
    nearly sorted head is insertion-sorted: fewer mispredicted branches than inserting every
    distance into a sorted list of ``kk``.
    """
    nbk = nb + 1
    scale = nbk / r2
    for j in range(nbk + 1):
        hist[j] = 0
    for j in range(nb):
        q = min(int(buf[j] * scale), nbk - 1)
        key[j] = q
        hist[q + 1] += 1
    last = 0
    acc = 0
    while True:  # hist[b] becomes the first slot of bucket b, up to the bucket reaching kk
        acc += hist[last + 1]
        hist[last + 1] = acc
        if acc >= kk:
            break
        last += 1
    for j in range(nb):
        q = key[j]
        if q <= last:
            head[hist[q]] = buf[j]
            hist[q] += 1
    for j in range(1, acc):
        d = head[j]
        m = j
        while m > 0 and head[m - 1] > d:
            head[m] = head[m - 1]
            m -= 1
        head[m] = d


@numba.njit(cache=True, nogil=True, inline="always")
def _gap(i, u):
    """Lower bound (in cells, less 1e-9) of the distance along one axis from ``u`` to cell ``i``."""
    g = max(i - u, u - (i + 1), 0.0)
    return max(g - 1e-9, 0.0)


@numba.njit(cache=True, nogil=True)
def _decide(a, std_ratio, tol):
    """Open3D's statistic on ``a f64[n]`` (module docstring): ``(keep bool[n], near)``, ``near``
    when some ``a_i > 0`` lies within ``tol`` (relative) of the threshold."""
    n = a.shape[0]
    total = 0.0
    for i in range(n):
        if a[i] > 0:
            total += a[i]
    mean = total / n
    sq = 0.0
    for i in range(n):
        if a[i] > 0:
            sq += (a[i] - mean) * (a[i] - mean)
    std = np.sqrt(sq / (n - 1)) if n > 1 else np.nan
    thr = mean + std_ratio * std
    keep = np.empty(n, np.bool_)  # every entry is set below
    near = False
    for i in range(n):
        keep[i] = a[i] > 0 and a[i] < thr
        if a[i] > 0 and abs(a[i] - thr) <= tol * abs(thr):
            near = True
    return keep, near
