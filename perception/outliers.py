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
2. points are visited in cell order, in chunks of ``CHUNK`` (the parallel
   tasks); a point's search radius ``R`` starts at 1.2 x the previous
   point's k-th distance. Every point of every cell that a ball of radius
   ``R`` can reach (cell bounds padded by 1e-9 cells against rounding) is
   compared, on the finest level whose cells are at least ``R / SPAN``
   wide; if at least ``k'`` points lie within ``R``, the ``k'`` smallest
   distances among them are the exact ``k'`` smallest of the cloud (ties at
   the ``k'``-th distance have equal values, so the sum is the same whichever
   tied point is taken); otherwise ``R`` grows (x1.5 to x4) and the search
   repeats, up to the whole box, so isolated points far away are exact too;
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

# numba's default OpenMP threading layer calls omp_set_num_threads on the libgomp that torch
# shares: after one parallel call torch.get_num_threads() went from 1 to 2 (measured), which
# changes every later torch stage and Open3D's OpenMP loops. The workqueue layer has its own
# threads; it is not re-entrant, so parallel calls are serialised by _PARALLEL_LOCK.
# NUMBA_THREADING_LAYER in the environment still wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
_PARALLEL_LOCK = threading.Lock()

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
LEVELS = 5
#: a search of radius r uses the finest level whose cell edge is >= r / SPAN.
SPAN = 2.0
#: consecutive points (cell order) per parallel task; each starts its radius from the previous point's.
CHUNK = 256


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
    if backend not in BACKENDS:
        fail("outlier_backend", f"one of {BACKENDS}", backend)
    if int(neighbors) != neighbors or neighbors < 1 or not std_ratio > 0:
        fail("outlier parameters", "an integer neighbors >= 1 and std_ratio > 0", (neighbors, std_ratio))
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        fail("xyz", "shape [n 3]", f"shape {xyz.shape}")
    n = xyz.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    if not np.isfinite(xyz).all():
        fail("xyz", "finite coordinates", "NaN or infinite values")
    if backend == "grid":
        a = mean_knn_distance(xyz, int(neighbors))
        keep, near = _decide(a, float(std_ratio), DECISION_TOL)
        if not near:
            return keep
        if info is not None:
            info["open3d_recomputed"] = info.get("open3d_recomputed", 0) + 1
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    _, ind = pc.remove_statistical_outlier(nb_neighbors=int(neighbors), std_ratio=float(std_ratio))
    keep = np.zeros(n, dtype=bool)
    keep[np.asarray(ind, dtype=np.int64)] = True
    return keep


def mean_knn_distance(xyz: np.ndarray, k: int) -> np.ndarray:
    """``f64[n]``: ``a_i``, the mean distance of each point to its ``min(k, n)`` nearest points (itself included).

    Args:
      xyz: f64[n 3] points in metres, n >= 1, C-contiguous.
      k: neighbours, >= 1.
    """
    n = xyz.shape[0]
    lo = xyz.min(0)
    ext = xyz.max(0) - lo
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
    edges, dims = np.array(edges), np.array(dims)
    sx, starts, soff, order = _bin_levels(xyz, lo, edges, dims)
    with _PARALLEL_LOCK:
        return _knn_mean(sx, starts, soff, order, lo, edges, dims, k, SPAN, CHUNK)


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
def _occupancy(xyz, lo, c, dims):
    """Point-weighted mean number of points in a point's cell (``sum count^2 / n``)."""
    n = xyz.shape[0]
    cnt = np.zeros(dims[0] * dims[1] * dims[2], np.int64)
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
def _bin_levels(xyz, lo, edges, dims):
    """Counting sort of the points into the cells of every level: ``sx f64[L n 3]`` (points in
    cell order), ``starts i64[sum(cells + 1)]`` (CSR cell starts, level ``l`` from ``soff[l]``), and
    ``order i64[n]``, the input index of each slot of the level-0 order."""
    n = xyz.shape[0]
    nl = edges.shape[0]
    soff = np.zeros(nl + 1, np.int64)
    for l in range(nl):
        soff[l + 1] = soff[l] + dims[l, 0] * dims[l, 1] * dims[l, 2] + 1
    starts = np.zeros(soff[nl], np.int64)
    sx = np.empty((nl, n, 3))
    lin = np.empty(n, np.int64)
    order = np.empty(n, np.int64)
    for l in range(nl):
        st = starts[soff[l]:soff[l + 1]]
        for i in range(n):
            lin[i] = _cell_of(xyz[i], lo, edges[l], dims[l])
            st[lin[i] + 1] += 1
        for j in range(1, st.shape[0]):
            st[j] += st[j - 1]
        fill = st[:-1].copy()
        for i in range(n):
            sx[l, fill[lin[i]]] = xyz[i]
            if l == 0:
                order[fill[lin[i]]] = i
            fill[lin[i]] += 1
    return sx, starts, soff, order


@numba.njit(cache=True, nogil=True, parallel=True)
def _knn_mean(sx, starts, soff, order, lo, edges, dims, k, span, chunk):
    n = sx.shape[1]
    kk = min(k, n)
    nl = edges.shape[0]
    out = np.empty(n)
    nchunk = (n + chunk - 1) // chunk
    for ch in numba.prange(nchunk):
        best = np.empty(kk)
        buf = np.empty(n + 1)  # the branchless append writes one slot past the last kept distance
        rad = edges[0]
        for t in range(ch * chunk, min(n, (ch + 1) * chunk)):
            p = sx[0, t]  # level-0 cell order: consecutive points are neighbours
            while True:
                lev = 0
                while lev < nl - 1 and rad > span * edges[lev]:
                    lev += 1
                cnt = _within(sx[lev], starts[soff[lev]:soff[lev + 1]], p, lo, edges[lev], dims[lev], rad,
                              best, kk, buf)
                if cnt == kk:
                    break
                rad *= max(1.5, min(4.0, 1.2 * np.sqrt(kk / max(cnt, 1))))
            s = 0.0
            for j in range(kk):
                s += np.sqrt(best[j])
            out[t] = s / kk
            rad = 1.2 * np.sqrt(best[kk - 1]) + 1e-9 * edges[0]
    # back to input order: point t of the level-0 order is the one whose sorted slot is t
    res = np.empty(n)
    for t in range(n):
        res[order[t]] = out[t]
    return res


@numba.njit(cache=True, nogil=True)
def _within(sx, starts, p, lo, c, dims, rad, best, kk, buf):
    """Fills ``best`` (ascending) with the ``kk`` smallest squared distances from ``p`` that are
    ``<= rad^2``; returns how many it found (``kk``: certified, the module docstring).

    Every point of the cells that a ball of radius ``rad`` can reach is compared; the
    distances within ``rad`` are appended to ``buf`` without branches (a cell's z-run of
    cells is one contiguous CSR range), then the ``kk`` smallest are insertion-sorted:
    about twice as fast as inserting while scanning (mispredicted branches).
    """
    r2 = rad * rad
    span = rad / c * (1.0 + 1e-9) + 1e-9
    px, py, pz = p[0], p[1], p[2]
    u0 = (px - lo[0]) / c
    u1 = (py - lo[1]) / c
    u2 = (pz - lo[2]) / c
    x0, x1 = max(int(np.floor(u0 - span)), 0), min(int(np.floor(u0 + span)), dims[0] - 1)
    y0, y1 = max(int(np.floor(u1 - span)), 0), min(int(np.floor(u1 + span)), dims[1] - 1)
    z0, z1 = max(int(np.floor(u2 - span)), 0), min(int(np.floor(u2 + span)), dims[2] - 1)
    cc = c * c
    nb = 0
    for ix in range(x0, x1 + 1):
        gx = _gap(ix, u0)
        for iy in range(y0, y1 + 1):
            gy = _gap(iy, u1)
            if (gx * gx + gy * gy) * cc > r2:
                continue
            base = (ix * dims[1] + iy) * dims[2]
            for j in range(starts[base + z0], starts[base + z1 + 1]):
                dx = sx[j, 0] - px
                dy = sx[j, 1] - py
                dz = sx[j, 2] - pz
                d = (dx * dx + dy * dy) + dz * dz
                buf[nb] = d
                nb += d <= r2
    if nb < kk:
        return nb
    cnt = 0
    for a in range(nb):
        d = buf[a]
        if cnt < kk:
            m = cnt
            cnt += 1
        elif d < best[kk - 1]:
            m = kk - 1
        else:
            continue
        while m > 0 and best[m - 1] > d:
            best[m] = best[m - 1]
            m -= 1
        best[m] = d
    return cnt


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
    keep = np.zeros(n, np.bool_)
    near = False
    for i in range(n):
        keep[i] = a[i] > 0 and a[i] < thr
        if a[i] > 0 and abs(a[i] - thr) <= tol * abs(thr):
            near = True
    return keep, near
