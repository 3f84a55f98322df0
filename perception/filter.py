"""Point filters of the lifting chain: floor trim, voxel downsampling, statistical outliers.

All act on a ragged :class:`perception.pack.Cloud` in the floor-aligned
world frame (z up, floor at z = 0, metres).

Floor trim (paper appendix F: "up to 20 cm above the floor plane is trimmed
to reduce floating floor-adjacent geometry"): a point is *kept* iff

* it is labelled floor and ``|z| <= height`` (floor pixels stay, so the
  floor remains in the world — SPEC §4's occupancy drops floor points and
  the same 0.20 m band itself; free space, search volume and the floor
  height need them); floor-labelled points farther than ``height`` from the
  plane are segmentation or depth errors and are removed; or
* it has any other label and ``z >= height`` — non-floor geometry below
  the band (the lowest 20 cm of furniture, floor clutter, points under the
  floor) is removed.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from mdjax.validate import fail
from mdjax_kernels.common import on_threads
from perception import outliers
from perception.pack import Cloud


def trim_near_floor(cloud: Cloud, *, height: float = 0.20, floor_label: int = 11) -> Cloud:
    """Removes floor-adjacent geometry (module docstring).

    Args:
      cloud: world-frame ragged cloud.
      height: band height above the floor in metres (0.20).
      floor_label: vocabulary label of the floor.
    """
    if not height >= 0:
        fail("trim_height", "a non-negative height in metres", height)
    return cloud.select(trim_keep(cloud.xyz[:, 2], cloud.label, height=height, floor_label=floor_label))


def trim_keep(z: torch.Tensor, label: torch.Tensor, *, height: float = 0.20, floor_label: int = 11) -> torch.Tensor:
    """``bool[...]``: the points :func:`trim_near_floor` keeps, from world heights ``z f32[...]`` and labels ``i[...]``."""
    return torch.where(label == floor_label, z.abs() <= height, z >= height)


def trimmed_grid_cloud(xyz: torch.Tensor, label: torch.Tensor, valid: torch.Tensor, *, height: float = 0.20,
                       floor_label: int = 11) -> Cloud:
    """``Cloud.from_grid(xyz, label, valid & trim_keep(xyz[..., 2], label, ...))`` in one compiled pass.

    The same points in the same order (sample, then pixel): the trim's comparisons are float32
    with the height rounded to float32, as torch compares a float32 tensor with a Python scalar.

    Args:
      xyz: f32[B H W 3] world-frame points per pixel.
      label: i64[B H W] labels (-1: no label, dropped).
      valid: bool[B H W] pixels with depth.
      height, floor_label: as :func:`trim_keep`.
    """
    if not height >= 0:
        fail("trim_height", "a non-negative height in metres", height)
    if xyz.dtype != torch.float32 or label.dtype != torch.int64 or valid.dtype != torch.bool:
        return Cloud.from_grid(xyz, label, valid & trim_keep(xyz[..., 2], label, height=height,
                                                              floor_label=floor_label))
    b = xyz.shape[0]
    pts, lab, smp = _trim_gather(xyz.reshape(b, -1, 3).numpy(), label.reshape(b, -1).numpy(),
                                 valid.reshape(b, -1).numpy(), np.float32(height), int(floor_label))
    return Cloud(torch.from_numpy(pts), torch.from_numpy(lab), torch.from_numpy(smp), b)


@numba.njit(cache=True, nogil=True)
def _trim_gather(xyz, label, valid, h, floor_label):
    n = 0
    for b in range(xyz.shape[0]):
        for i in range(xyz.shape[1]):
            n += _trim_kept(xyz[b, i, 2], label[b, i], valid[b, i], h, floor_label)
    pts = np.empty((n, 3), np.float32)
    lab = np.empty(n, np.int64)
    smp = np.empty(n, np.int64)
    j = 0
    for b in range(xyz.shape[0]):
        for i in range(xyz.shape[1]):
            if _trim_kept(xyz[b, i, 2], label[b, i], valid[b, i], h, floor_label):
                pts[j, 0], pts[j, 1], pts[j, 2] = xyz[b, i, 0], xyz[b, i, 1], xyz[b, i, 2]
                lab[j] = label[b, i]
                smp[j] = b
                j += 1
    return pts, lab, smp


@numba.njit(cache=True, nogil=True, inline="always")
def _trim_kept(z, label, valid, h, floor_label):
    if not valid or label < 0:
        return False
    return abs(z) <= h if label == floor_label else z >= h


def voxel_downsample(cloud: Cloud, *, voxel: float) -> Cloud:
    """One point per occupied (sample, label, voxel): the centroid of its points.

    Voxels are cubes of side ``voxel`` metres on the grid ``floor(p / voxel)``;
    labels never merge (two classes in one voxel give two points). Output is
    sorted by (sample, label, voxel).

    The grouping is one compiled pass (float32 ``floor(p / voxel)`` as torch divides, one int64
    key per point, a stable LSD radix sort, centroid sums in input order as ``index_add_``
    accumulates them): the same output as :func:`voxel_downsample_torch`, bit for bit
    (tests/test_perception_voxel_equivalence.py), which remains for keys that do not fit in
    62 bits and negative labels.
    """
    if not voxel > 0:
        fail("voxel_size", "a positive edge length in metres", voxel)
    if cloud.xyz.shape[0] == 0:
        return cloud
    if cloud.xyz.dtype != torch.float32:
        return voxel_downsample_torch(cloud, voxel=voxel)
    xyz = cloud.xyz.contiguous().numpy()
    label, sample = cloud.label.contiguous().numpy(), cloud.sample.contiguous().numpy()
    if label.dtype != np.int64 or sample.dtype != np.int64 or int(label.min()) < 0 or int(sample.min()) < 0 \
            or int(sample.max()) >= cloud.num_samples:
        return voxel_downsample_torch(cloud, voxel=voxel)
    q, qmin, qmax = _voxel_cells(xyz, np.float32(voxel))
    ext = qmax - qmin + 1
    nl = int(label.max()) + 1
    span = float(cloud.num_samples) * nl * float(ext[0]) * float(ext[1]) * float(ext[2])
    if not span < 2.0 ** 62:
        return voxel_downsample_torch(cloud, voxel=voxel)
    with outliers._PARALLEL_LOCK:  # guards outliers' scratch buffers
        out_xyz, out_key = _voxel_centroids(xyz, label, sample, q, qmin, ext, nl, cloud.num_samples)
    rest = torch.from_numpy(out_key) // int(ext[0] * ext[1] * ext[2])
    return Cloud(torch.from_numpy(out_xyz), rest % nl, rest // nl, cloud.num_samples)


def voxel_downsample_torch(cloud: Cloud, *, voxel: float) -> Cloud:
    """:func:`voxel_downsample` in torch ops (``torch.unique`` and ``index_add_``); the reference."""
    if not voxel > 0:
        fail("voxel_size", "a positive edge length in metres", voxel)
    if cloud.xyz.shape[0] == 0:
        return cloud
    q = torch.floor(cloud.xyz / voxel).to(torch.int64)
    q = q - q.min(0).values
    ext = q.max(0).values + 1
    nl = int(cloud.label.max()) + 1
    span = float(cloud.num_samples) * nl * float(ext[0]) * float(ext[1]) * float(ext[2])
    if span < 2.0 ** 62:  # one int64 key per point (fast path)
        key = (((cloud.sample * nl + cloud.label) * ext[0] + q[:, 0]) * ext[1] + q[:, 1]) * ext[2] + q[:, 2]
        uniq, inv = torch.unique(key, sorted=True, return_inverse=True)
        rest = uniq // (ext[0] * ext[1] * ext[2])
        sample, label = rest // nl, rest % nl
    else:  # clouds spanning ~1e5 voxels per axis: unique rows instead of packed keys
        rows = torch.cat([cloud.sample[:, None], cloud.label[:, None], q], dim=1)
        uniq, inv = torch.unique(rows, dim=0, sorted=True, return_inverse=True)
        sample, label = uniq[:, 0], uniq[:, 1]
    cnt = torch.bincount(inv, minlength=uniq.shape[0]).to(torch.float32)
    xyz = torch.zeros(uniq.shape[0], 3, dtype=torch.float32).index_add_(0, inv, cloud.xyz) / cnt[:, None]
    return Cloud(xyz, label, sample, cloud.num_samples)


def _voxel_cells(xyz, v):
    """``(q i64[P 3], lo i64[3], hi i64[3])``: ``floor(xyz / v)`` in float32 and its per-axis range."""
    q = np.empty((xyz.shape[0], 3), np.int64)
    lo = np.full(3, np.iinfo(np.int64).max)
    hi = np.full(3, np.iinfo(np.int64).min)
    _voxel_floor(xyz, v, q, lo, hi)
    return q, lo, hi


@numba.njit(cache=True, nogil=True)
def _voxel_floor(xyz, v, q, lo, hi):
    """``q = floor(xyz / v)`` (float32, then int64) and ``lo``/``hi`` lowered/raised to its per-axis range (the
    arrays allocated by the caller, as np.empty/np.full in a kernel each compile their own overload; the
    running range in locals, which the stores to ``q`` cannot alias)."""
    lo0, lo1, lo2, hi0, hi1, hi2 = lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    for i in range(xyz.shape[0]):
        c0 = int(np.floor(xyz[i, 0] / v))
        c1 = int(np.floor(xyz[i, 1] / v))
        c2 = int(np.floor(xyz[i, 2] / v))
        q[i, 0], q[i, 1], q[i, 2] = c0, c1, c2
        lo0, lo1, lo2 = min(lo0, c0), min(lo1, c1), min(lo2, c2)
        hi0, hi1, hi2 = max(hi0, c0), max(hi1, c1), max(hi2, c2)
    lo[0], lo[1], lo[2], hi[0], hi[1], hi[2] = lo0, lo1, lo2, hi0, hi1, hi2


def _voxel_centroids(xyz, label, sample, q, lo, ext, nl, num_samples):
    """``(xyz f32[U 3], key i64[U])``: the centroid and key of each occupied (sample, label, voxel), keys ascending.

    Keys ``sample * span + local``, ``local = ((label e0 + q0) e1 + q1) e2 + q2`` (``q - lo``),
    sorted stably: a counting sort by sample, then an LSD radix sort of each sample's local keys
    (at most 10 bits a pass, in cache). Each voxel's points stay in input order, so the float32
    sums are ``((0 + x_first) + ...) + x_last`` as ``index_add_`` adds them, then divided by the count.

    The per-sample sorts and means run on ``numba.get_num_threads()`` threads, thread ``w`` taking
    samples ``w, w + threads, ...`` (:func:`mdjax_kernels.common.on_threads`; the values do not depend
    on the thread count). Plain nogil kernels rather than one ``parallel=True`` kernel, and arrays
    allocated here rather than in the kernels: the parfor kernel's first compile took ~7 s.
    Call under ``outliers._PARALLEL_LOCK`` (as the outlier kernels are called).
    """
    n = xyz.shape[0]
    span = nl * ext[0] * ext[1] * ext[2]
    start = np.zeros(num_samples + 1, np.int64)
    cur, kc = np.empty(n, np.int64), np.empty(n, np.int64)  # (point, local key) pairs in the current order
    top = int(_voxel_keys(label, sample, q, lo, ext, start, cur, kc))
    bits = 1
    while (top >> bits) > 0:
        bits += 1
    passes = (bits + 9) // 10
    width = (bits + passes - 1) // passes
    mask = (1 << width) - 1
    nxt, kn = np.empty(n, np.int64), np.empty(n, np.int64)
    ucount = np.zeros(num_samples + 1, np.int64)
    threads = min(numba.get_num_threads(), max(num_samples, 1))
    on_threads(_voxel_sort_worker, (start, cur, kc, nxt, kn, passes, width, mask, ucount), threads=threads)
    np.cumsum(ucount, out=ucount)
    u = int(ucount[num_samples])
    out = np.zeros((u, 3), np.float32)
    ukey = np.empty(u, np.int64)
    on_threads(_voxel_mean_worker, (xyz, start, cur, kc, ucount, span, out, ukey), threads=threads)
    return out, ukey


@numba.njit(cache=True, nogil=True)
def _voxel_keys(label, sample, q, lo, ext, start, cur, kc):
    """The counting sort by sample: ``start`` (zeros on entry, ``i64[S + 1]``) the sample bounds, ``cur``/``kc``
    (``i64[n]``) each point and its local key in sample order (input order within a sample); returns the
    largest local key."""
    n = q.shape[0]
    local = np.empty(n, np.int64)
    top = 0
    for i in range(n):
        k = ((label[i] * ext[0] + (q[i, 0] - lo[0])) * ext[1] + (q[i, 1] - lo[1])) * ext[2] + (q[i, 2] - lo[2])
        local[i] = k
        top = max(top, k)
        start[sample[i] + 1] += 1
    num_samples = start.shape[0] - 1
    for b in range(num_samples):
        start[b + 1] += start[b]
    fill = np.empty(num_samples, np.int64)
    for b in range(num_samples):
        fill[b] = start[b]
    for i in range(n):
        cur[fill[sample[i]]] = i
        kc[fill[sample[i]]] = local[i]
        fill[sample[i]] += 1
    return top


@numba.njit(cache=True, nogil=True)
def _voxel_sort_worker(start, cur, kc, nxt, kn, passes, width, mask, ucount, w, threads):
    """Samples ``w, w + threads, ...``: the stable LSD radix sort of their ``(cur, kc)`` ranges by ``kc``, and
    ``ucount[b + 1]``: sample ``b``'s number of distinct keys."""
    cnt = np.empty(mask + 2, np.int64)  # allocated here: a caller's array may alias nxt/kn (~10% slower)
    for b in range(w, start.shape[0] - 1, threads):
        b0, b1 = start[b], start[b + 1]
        for p in range(passes if b1 - b0 > 1 else 0):
            sh = p * width
            for r in range(mask + 2):
                cnt[r] = 0
            for i in range(b0, b1):
                cnt[((kc[i] >> sh) & mask) + 1] += 1
            cnt[0] = b0
            for r in range(1, mask + 2):
                cnt[r] += cnt[r - 1]
            for i in range(b0, b1):
                r = (kc[i] >> sh) & mask
                nxt[cnt[r]] = cur[i]
                kn[cnt[r]] = kc[i]
                cnt[r] += 1
            for i in range(b0, b1):
                cur[i] = nxt[i]
                kc[i] = kn[i]
        u = 0
        for i in range(b0, b1):
            if i == b0 or kc[i] != kc[i - 1]:
                u += 1
        ucount[b + 1] = u


@numba.njit(cache=True, nogil=True)
def _voxel_mean_worker(xyz, start, cur, kc, ucount, span, out, ukey, w, threads):
    """Samples ``w, w + threads, ...``: each voxel's float32 sum in input order (``out`` zeros on entry), then
    the mean, and its key, at rows ``ucount[b]...``."""
    for b in range(w, start.shape[0] - 1, threads):
        g = ucount[b] - 1
        num = 0
        for i in range(start[b], start[b + 1]):
            j = cur[i]
            if i == start[b] or kc[i] != kc[i - 1]:
                if g >= ucount[b]:
                    c = np.float32(num)
                    for a in range(3):
                        out[g, a] = out[g, a] / c
                g += 1
                ukey[g] = kc[i] + b * span
                num = 0
            for a in range(3):
                out[g, a] += xyz[j, a]
            num += 1
        if num > 0:
            c = np.float32(num)
            for a in range(3):
                out[g, a] = out[g, a] / c


def remove_statistical_outliers(cloud: Cloud, *, neighbors: int = 20, std_ratio: float = 2.0,
                                backend: str = "grid") -> Cloud:
    """Open3D's statistical outlier removal, per sample, over all labels together.

    A point is removed when its mean distance to its ``neighbors`` nearest
    neighbours exceeds the sample's mean of that statistic by more than
    ``std_ratio`` standard deviations (``PointCloud.remove_statistical_outlier``;
    20 and 2.0 are Open3D's documented example values; the exact rule is in
    :mod:`perception.outliers`). Samples with no more than ``neighbors``
    points are left unchanged.

    Args:
      cloud: ragged cloud.
      neighbors, std_ratio: the rule's parameters.
      backend: ``"grid"`` (numba grid k-NN, the same kept set as Open3D's) or ``"open3d"``
        (:data:`perception.outliers.BACKENDS`).

    Cost (~22k voxel points per sample at 768 px, stride 4, 5 cm voxels, the
    2-core development machine at load average 2-2.4, both backends timed in
    one process on the same clouds, experiments/bench_perception.py): Open3D
    50-54 ms per sample (single-threaded, GIL held), the grid backend 17-20 ms
    (all samples of a batch in one call; 2.5-3x). Exact alternatives measured
    earlier were slower than Open3D: scipy ``cKDTree`` (70-100 ms), Open3D's
    tensor ``core.nns`` (51-76 ms).
    """
    if int(neighbors) < 1 or not std_ratio > 0:
        fail("outlier parameters", "neighbors >= 1 and std_ratio > 0", (neighbors, std_ratio))
    if backend not in outliers.BACKENDS:
        fail("outlier_backend", f"one of {outliers.BACKENDS}", backend)
    counts = cloud.counts().numpy()
    keep = np.repeat(counts <= neighbors, counts)  # samples of at most `neighbors` points stay whole
    if not keep.all():  # the other samples in one call: their neighbour searches share the threads
        rest = ~keep
        xyz = cloud.xyz.numpy()
        keep[rest] = outliers.statistical_keep_clouds(
            (xyz if not keep.any() else xyz[rest]).astype(np.float64),
            np.concatenate([[0], np.cumsum(counts[counts > neighbors])]),
            neighbors=int(neighbors), std_ratio=float(std_ratio), backend=backend)
    return cloud.select(torch.from_numpy(keep))
