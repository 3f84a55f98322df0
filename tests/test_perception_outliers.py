"""The grid backend of the statistical outlier removal keeps exactly the points Open3D keeps.

Reference: ``open3d.geometry.PointCloud.remove_statistical_outlier`` (nb_neighbors=20,
std_ratio=2.0 unless a case says otherwise), on real SUN RGB-D frames
(../shared/data/sunrgbd) and on synthetic clouds built to break a grid search:
duplicated points, exact distance ties, fewer points than neighbours, one and two
points, isolated points kilometres away, several samples in one Cloud.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch

from perception import datasets as ds
from perception.chain import LiftSettings
from perception.filter import remove_statistical_outliers, voxel_downsample
from perception.lift import backproject
from perception.outliers import mean_knn_distance, statistical_keep
from perception.pack import Cloud

SUN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "sunrgbd"


def open3d_keep(xyz, neighbors=20, std_ratio=2.0):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    _, ind = pc.remove_statistical_outlier(nb_neighbors=neighbors, std_ratio=std_ratio)
    keep = np.zeros(len(xyz), dtype=bool)
    keep[np.asarray(ind, dtype=np.int64)] = True
    return keep


def assert_grid_is_open3d(xyz, neighbors=20, std_ratio=2.0, *, deferred=0):
    """The grid's kept set equals Open3D's; ``deferred``: how many times the grid may hand the cloud to
    Open3D (an a_i within 1e-9 of the threshold) -- 0 where the grid must decide by itself."""
    info = {}
    ours = statistical_keep(xyz, neighbors=neighbors, std_ratio=std_ratio, backend="grid", info=info)
    assert info.get("open3d_recomputed", 0) == deferred
    np.testing.assert_array_equal(ours, open3d_keep(xyz, neighbors, std_ratio))
    return ours


def brute_mean_knn(xyz, k):
    """a_i by brute force in the same float64 formula: ascending squared distances, then the mean of roots."""
    x = np.asarray(xyz, np.float64)
    d = x[:, None, :] - x[None, :, :]
    d2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
    kk = min(k, len(x))
    near = np.sort(d2, axis=1)[:, :kk]
    out = np.zeros(len(x))
    for j in range(kk):
        out += np.sqrt(near[:, j])
    return out / kk


def need_sun():
    if not SUN.exists():
        pytest.skip(f"reference data {SUN} is missing (see ../shared/data/README.md)")


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_sunrgbd_lidar_voxelised(index):
    """SUN RGB-D's own upright clouds (50k points), voxelised at 3 cm by Open3D: 17-21k points."""
    need_sun()
    pc = np.load(SUN / "lidar" / f"{index:06d}.npz")["pc"][:, :3].astype(np.float64)
    x = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pc)).voxel_down_sample(0.03).points)
    assert 10_000 < len(x) < 30_000
    keep = assert_grid_is_open3d(x)
    assert 0 < (~keep).sum() < 0.2 * len(x)


def test_sunrgbd_depth_lifted_two_samples_in_one_cloud():
    """Two depth frames back-projected (stride 2), voxelised at 3 cm by perception.filter, in one Cloud:
    the wrapper's kept points are the same with either backend and equal Open3D's per sample."""
    need_sun()
    parts = []
    for index in (1, 3):
        depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
        _, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
        pts, valid = backproject(depth, k, stride=2)
        parts.append(pts[0][valid[0]])
    xyz = torch.cat(parts)
    sample = torch.cat([torch.full((len(p),), i, dtype=torch.int64) for i, p in enumerate(parts)])
    cloud = voxel_downsample(Cloud(xyz, torch.zeros(len(xyz), dtype=torch.int64), sample, 2), voxel=0.03)
    grid = remove_statistical_outliers(cloud, neighbors=20, std_ratio=2.0, backend="grid")
    ref = remove_statistical_outliers(cloud, neighbors=20, std_ratio=2.0, backend="open3d")
    assert torch.equal(grid.xyz, ref.xyz) and torch.equal(grid.sample, ref.sample)
    for b in range(2):
        x = cloud.of(b)[0].numpy().astype(np.float64)
        assert 10_000 < len(x) < 30_000
        np.testing.assert_array_equal(grid.of(b)[0].numpy(), x[open3d_keep(x)].astype(np.float32))


def test_duplicated_points():
    """Points with >= k copies have a_i = 0 (removed by both); fewer copies shift the distances."""
    rng = np.random.default_rng(0)
    base = rng.normal(0.0, 0.3, (400, 3))
    x = np.concatenate([base, np.repeat(base[:5], 30, axis=0), np.repeat(base[5:40], 3, axis=0)])
    x = x[rng.permutation(len(x))]
    keep = assert_grid_is_open3d(x)
    assert not keep[np.all(np.isin(x, base[:5]), axis=1)].any()  # the 31-fold points: a_i = 0


def test_all_points_identical():
    """Every a_i = 0: mean = std = 0, nothing kept (0 < a_i fails), decided without Open3D."""
    assert not assert_grid_is_open3d(np.full((50, 3), 0.7)).any()
    assert not assert_grid_is_open3d(np.full((5, 3), -2.0)).any()


def test_non_finite_points_are_refused():
    x = np.zeros((30, 3))
    x[4, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        statistical_keep(x, neighbors=20, std_ratio=2.0)


@pytest.mark.parametrize("spacing", [0.1, 1.0, 0.05])
def test_lattice_ties(spacing):
    """An integer lattice: many neighbours at exactly equal distances (the k-th is a tie), plus noise points."""
    g = np.arange(11) * spacing
    lat = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    far = np.array([[20.0, 0.0, 0.0], [0.0, -15.0, 3.0], [0.5, 0.5, 40.0]]) * spacing
    x = np.concatenate([lat, far])
    assert_grid_is_open3d(x)
    assert_grid_is_open3d(x, neighbors=7, std_ratio=0.5)
    np.testing.assert_array_equal(mean_knn_distance(np.ascontiguousarray(x), 20), brute_mean_knn(x, 20))


@pytest.mark.parametrize("n", [2, 3, 5, 19, 20, 21, 40])
def test_fewer_points_than_neighbours(n):
    rng = np.random.default_rng(n)
    x = rng.normal(0.0, 1.0, (n, 3))
    assert_grid_is_open3d(x, deferred=int(n == 2))  # two points: both a_i equal the threshold
    np.testing.assert_array_equal(mean_knn_distance(x, 20), brute_mean_knn(x, 20))


def test_one_and_two_points():
    """One point: std = 0/0, nothing kept. Two points: a = d/2 for both, std = 0, nothing kept
    (a < a is false); the grid decides these itself only when they are away from the threshold,
    so here it defers to Open3D (a_i equals the threshold)."""
    one = np.array([[0.3, -1.0, 2.0]])
    assert not assert_grid_is_open3d(one).any()
    two = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    assert not assert_grid_is_open3d(two, deferred=1).any()
    assert statistical_keep(np.zeros((0, 3)), neighbors=20, std_ratio=2.0).shape == (0,)


def test_isolated_points_far_away():
    """A dense cluster and a few points 10 m to 10 km away: their searches must grow far past the cluster."""
    rng = np.random.default_rng(3)
    cluster = rng.normal(0.0, 0.05, (3000, 3))
    far = np.array([[10.0, 0, 0], [0, 300.0, 0], [0, 0, -1e4], [1e3, 1e3, 1e3], [1e3 + 0.5, 1e3, 1e3]])
    x = np.concatenate([cluster[:1500], far, cluster[1500:]])
    keep = assert_grid_is_open3d(x)
    # the 10 km point inflates std to ~180 m: the 10 m and 300 m points stay, the 1 km pair and 10 km go
    assert keep[1500:1502].all() and not keep[1502:1505].any()
    assert_grid_is_open3d(x, neighbors=3, std_ratio=1.0)
    sub = np.concatenate([cluster[:300], far])
    np.testing.assert_array_equal(mean_knn_distance(sub, 20), brute_mean_knn(sub, 20))


def test_planar_and_anisotropic_clouds():
    """A flat wall (zero extent along z), a thin line, a room-sized box surface with noise."""
    rng = np.random.default_rng(4)
    wall = np.concatenate([rng.uniform(0, 4, (4000, 2)), np.zeros((4000, 1))], axis=1)
    line = np.concatenate([rng.uniform(0, 10, (800, 1)), np.full((800, 2), 0.25)], axis=1)
    assert_grid_is_open3d(wall)
    assert_grid_is_open3d(line)
    assert_grid_is_open3d(np.concatenate([wall, line, rng.uniform(-2, 6, (200, 3))]), neighbors=12)


def test_several_samples_in_one_cloud_both_backends():
    """Samples of 3000, 25, 20 and 1 points (the last two <= k: kept whole), an empty one and 700 points."""
    rng = np.random.default_rng(5)
    sizes = [3000, 25, 20, 1, 0, 700]
    xyz = np.concatenate([rng.normal(i, 0.2 + 0.1 * i, (s, 3)) for i, s in enumerate(sizes)]).astype(np.float32)
    sample = np.concatenate([np.full(s, i) for i, s in enumerate(sizes)])
    cloud = Cloud(torch.from_numpy(xyz), torch.zeros(len(xyz), dtype=torch.int64), torch.from_numpy(sample),
                  len(sizes))
    grid = remove_statistical_outliers(cloud, backend="grid")
    ref = remove_statistical_outliers(cloud, backend="open3d")
    assert torch.equal(grid.xyz, ref.xyz) and torch.equal(grid.sample, ref.sample)
    for b, s in enumerate(sizes):
        x = cloud.of(b)[0].numpy().astype(np.float64)
        want = x if s <= 20 else x[open3d_keep(x)]
        np.testing.assert_array_equal(grid.of(b)[0].numpy(), want.astype(np.float32))


def test_backend_setting_is_validated_and_recorded():
    with pytest.raises(ValueError, match="outlier_backend"):
        LiftSettings(outlier_backend="kdtree")
    with pytest.raises(ValueError, match="outlier_backend"):
        remove_statistical_outliers(Cloud(torch.zeros(0, 3), torch.zeros(0, dtype=torch.int64),
                                          torch.zeros(0, dtype=torch.int64), 1), backend="Grid")
    grid, o3d_ = LiftSettings(), LiftSettings(outlier_backend="open3d")
    assert dataclasses.asdict(grid)["outlier_backend"] == "grid"
    assert grid.digest() != o3d_.digest()


def test_batched_clouds_equal_one_call_per_cloud():
    """statistical_keep_clouds / mean_knn_distances over several clouds (one parallel search) give each
    cloud's own result: a_i equal the brute force per cloud, kept sets equal Open3D's per cloud; empty
    clouds are allowed and bad bounds are refused."""
    from perception.outliers import mean_knn_distances, statistical_keep_clouds

    rng = np.random.default_rng(6)
    parts = [rng.normal(0.0, 0.3, (900, 3)), np.zeros((0, 3)), rng.uniform(-1, 1, (40, 3)) * [1, 1, 0],
             rng.normal(5.0, 0.1, (1200, 3)), rng.normal(0.0, 1.0, (21, 3))]
    x = np.concatenate(parts)
    bounds = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
    a = mean_knn_distances(x, bounds, 20)
    keep = statistical_keep_clouds(x, bounds, neighbors=20, std_ratio=2.0)
    for i, p in enumerate(parts):
        lo, hi = bounds[i], bounds[i + 1]
        if len(p):
            np.testing.assert_array_equal(a[lo:hi], brute_mean_knn(p, 20))
            np.testing.assert_array_equal(keep[lo:hi], open3d_keep(p))
    with pytest.raises(ValueError, match="bounds"):
        statistical_keep_clouds(x, bounds[:-1], neighbors=20, std_ratio=2.0)
    with pytest.raises(ValueError, match="bounds"):
        statistical_keep_clouds(x, bounds[::-1], neighbors=20, std_ratio=2.0)


def test_sorting_network_sorts_as_its_pairs_do():
    """sort32 (the network emitted as LLVM IR) sorts any nb <= 32 values (ties, zeros, +inf pad) and gives,
    bit for bit (signed zeros included), Python's min/max applied to batcher_pairs(32) in order."""
    from perception import _sortnet

    pairs = _sortnet.batcher_pairs(32)
    assert len(pairs) == 191 and tuple(pairs) == _sortnet.PAIRS
    rng = np.random.default_rng(7)
    out = np.empty(32)
    for nb in range(33):
        for trial in range(40):
            buf = rng.random(33)
            if trial % 2:
                buf = np.round(buf * 3) / 3  # many ties
            buf[: nb // 4] = 0.0
            if trial % 4 == 3:
                buf[: nb // 8] = -0.0
            _sortnet.sort32(buf, nb, out)
            np.testing.assert_array_equal(out[:nb], np.sort(buf[:nb]))
            assert np.isinf(out[nb:]).all()
            v = [float(buf[i]) if i < nb else np.inf for i in range(32)]
            for i, j in pairs:
                v[i], v[j] = min(v[i], v[j]), max(v[i], v[j])
            np.testing.assert_array_equal(out.view(np.int64), np.array(v).view(np.int64))
