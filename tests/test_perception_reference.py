"""Perception geometry against data and code nobody here wrote.

* back-projection vs Open3D's ``create_from_depth_image`` / ``create_from_rgbd_image``
  (Redwood frames of ../shared/data/open3d_rgbd);
* back-projection vs SUN RGB-D's own upright clouds (``lidar/*.npz``);
* floor fitting on the real TUM, SUN3D and NYU frames (camera heights
  ≈ 1.74, 1.13, 1.62 m per ../shared/data/README.md) and vs Open3D's
  ``segment_plane``;
* voxel downsampling and outlier removal vs Open3D.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
from scipy.spatial import cKDTree

from perception import datasets as ds
from perception.camera import Intrinsics
from perception.filter import remove_statistical_outliers, voxel_downsample
from perception.floor import fit_floor, floor_frame, to_world
from perception.lift import backproject
from perception.pack import Cloud

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RGBD = DATA / "open3d_rgbd"
SUN = DATA / "sunrgbd"

#: float32 back-projection vs Open3D (float64 math): measured max 1.2e-7 m on the Redwood frames.
XYZ_ATOL_F32 = 1e-6


def need(path: Path):
    if not path.exists():
        pytest.skip(f"reference data {path} is missing (see ../shared/data/README.md)")


def o3d_intrinsic(k: Intrinsics, w: int, h: int):
    return o3d.camera.PinholeCameraIntrinsic(w, h, k.fx, k.fy, k.cx, k.cy)


@pytest.mark.parametrize("frame", [0, 3])
def test_backproject_matches_open3d_depth_image(frame):
    need(RGBD)
    path = RGBD / "RGBD" / "depth" / f"{frame:05d}.png"
    k = ds.primesense_intrinsics(RGBD / "camera_primesense.json")
    raw = o3d.io.read_image(str(path))
    ref = np.asarray(o3d.geometry.PointCloud.create_from_depth_image(
        raw, o3d_intrinsic(k, 640, 480), depth_scale=1000.0, depth_trunc=1e6).points)
    pts, valid = backproject(ds.mm_depth(path), k)
    ours = pts[0][valid[0]].numpy()  # row-major pixel order, same as Open3D
    assert ours.shape == ref.shape and ours.shape[0] > 100_000
    err = np.abs(ours - ref).max()
    assert err < XYZ_ATOL_F32, err


def test_backproject_matches_open3d_rgbd_image_with_stride():
    need(RGBD)
    k = ds.primesense_intrinsics(RGBD / "camera_primesense.json")
    color = o3d.io.read_image(str(RGBD / "RGBD" / "color" / "00001.jpg"))
    depth = o3d.io.read_image(str(RGBD / "RGBD" / "depth" / "00001.png"))
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(color, depth, depth_scale=1000.0, depth_trunc=1e6,
                                                              convert_rgb_to_intensity=False)
    ref = np.asarray(o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, o3d_intrinsic(k, 640, 480)).points)
    pts, valid = backproject(ds.mm_depth(RGBD / "RGBD" / "depth" / "00001.png"), k)
    assert np.abs(pts[0][valid[0]].numpy() - ref).max() < XYZ_ATOL_F32
    # stride: Open3D keeps pixels (u, v) with u % s == 0 and v % s == 0, like ours
    ref4 = np.asarray(o3d.geometry.PointCloud.create_from_depth_image(
        depth, o3d_intrinsic(k, 640, 480), depth_scale=1000.0, depth_trunc=1e6, stride=4).points)
    p4, v4 = backproject(ds.mm_depth(RGBD / "RGBD" / "depth" / "00001.png"), k, stride=4)
    assert np.abs(p4[0][v4[0]].numpy() - ref4).max() < XYZ_ATOL_F32


@pytest.mark.parametrize("index", [1, 2, 3, 4])
def test_backproject_reproduces_sunrgbd_upright_cloud(index):
    need(SUN)
    depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
    rtilt, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
    pts, valid = backproject(depth, k)
    up = pts[0][valid[0]].numpy().astype(np.float64) @ (rtilt @ ds.CAM_TO_SUNRGBD).T
    lidar = np.load(SUN / "lidar" / f"{index:06d}.npz")["pc"][:, :3].astype(np.float64)
    dist, _ = cKDTree(up).query(lidar)
    # the dataset's 50k points are a subsample of exactly these points (measured max ~5e-5 m);
    # the 0-based/1-based pixel mistake alone would give a ~5 mm median.
    assert np.max(dist) < 1e-4, (np.median(dist), np.max(dist))


@pytest.mark.parametrize("name,decode,depth_file,height", [
    ("TUM", ds.tum_depth, "TUM_depth.png", 1.74),
    ("SUN3D", ds.sun3d_depth, "SUN_depth.png", 1.13),
    ("NYU", ds.nyu_depth, "NYU_depth.pgm", 1.62),
])
def test_floor_on_real_frames(name, decode, depth_file, height):
    need(RGBD)
    k = ds.primesense_intrinsics(RGBD / "camera_primesense.json")
    depth = decode(RGBD / "RGBD" / "other_formats" / depth_file)
    pts, valid = backproject(depth, k, stride=2)
    lower = valid.clone()
    lower[:, : depth.shape[0] // 4] = False  # no segmentation here: the lower half, as the README's check
    x = pts.reshape(1, -1, 3)
    planes = [fit_floor(x, lower.reshape(1, -1), min_inlier_ratio=0.1, seed=seed) for seed in range(3)]
    heights = sorted(float(p.height[0]) for p in planes)
    # real sensor floors are warped by a cm or two at range, so the fitted height moves
    # by ~1 cm between seeds (measured: TUM 1.727-1.733, SUN3D 1.124-1.141, NYU 1.617-1.624)
    assert abs(heights[1] - height) < 0.02, (name, heights)
    assert max(abs(h - height) for h in heights) < 0.03, (name, heights)
    plane = planes[0]
    assert float(plane.rmse[0]) <= 0.01
    # Open3D's RANSAC on the same candidates finds the same plane
    cand = x[0][lower.reshape(-1)].numpy().astype(np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cand))
    o3d.utility.random.seed(0)
    (a, b, c, dd), _ = pc.segment_plane(distance_threshold=0.015, ransac_n=3, num_iterations=500)
    n_ref = np.array([a, b, c]) / np.linalg.norm([a, b, c])
    cos = abs(float(np.dot(n_ref, plane.normal[0].numpy().astype(np.float64))))
    assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
    assert abs(abs(dd) / np.linalg.norm([a, b, c]) - height) < 0.07
    # the world frame puts the floor inliers at z ≈ 0 and the camera at z = height
    rot, tr = floor_frame(plane)
    z = to_world(x, rot, tr)[0][lower.reshape(-1)][:, 2]
    on = z.abs() < 0.015
    assert abs(float(on.float().mean()) - float(plane.inlier_ratio[0])) < 1e-3
    assert abs(float(torch.sqrt((z[on] ** 2).mean())) - float(plane.rmse[0])) < 1e-4
    assert torch.allclose(tr[0, 2], plane.height[0])


def test_floor_on_sunrgbd_matches_rtilt_gravity():
    need(SUN)
    depth = ds.mm_depth(SUN / "depth_png_derived" / "000001_depth_mm.png")
    rtilt, k = ds.sunrgbd_calib(SUN / "calib" / "000001.txt")
    pts, valid = backproject(depth, k)
    lower = valid.clone()
    lower[:, : int(depth.shape[0] * 0.6)] = False
    plane = fit_floor(pts.reshape(1, -1, 3), lower.reshape(1, -1), min_inlier_ratio=0.1)
    up_cam = (rtilt @ ds.CAM_TO_SUNRGBD).T @ np.array([0.0, 0.0, 1.0])  # dataset's up in our camera frame
    cos = float(np.dot(up_cam, plane.normal[0].numpy()))
    assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
    assert 1.1 < float(plane.height[0]) < 1.35  # README: camera heights 1.16–1.26 m


def test_voxel_downsample_matches_open3d():
    rng = np.random.default_rng(0)
    v = 0.05
    x = rng.uniform(0.5 * v + 1e-4, 40 * v, (5000, 3))
    x[0] = 0.5 * v  # puts Open3D's grid origin (min bound − v/2) at 0, like ours
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
    ref = np.asarray(pc.voxel_down_sample(v).points)
    cloud = Cloud(torch.tensor(x, dtype=torch.float32), torch.zeros(len(x), dtype=torch.int64),
                  torch.zeros(len(x), dtype=torch.int64), 1)
    ours = voxel_downsample(cloud, voxel=v).xyz.numpy()
    assert ours.shape == ref.shape
    dist, _ = cKDTree(ref).query(ours)
    assert dist.max() < 1e-5


def test_outlier_removal_is_open3d_per_sample():
    rng = np.random.default_rng(1)
    a = np.concatenate([rng.normal(0, 0.1, (500, 3)), rng.uniform(-3, 3, (20, 3))])
    b = np.concatenate([rng.normal(5, 0.2, (300, 3)), rng.uniform(0, 10, (10, 3))])
    cloud = Cloud(torch.tensor(np.concatenate([a, b]), dtype=torch.float32),
                  torch.zeros(len(a) + len(b), dtype=torch.int64),
                  torch.cat([torch.zeros(len(a), dtype=torch.int64), torch.ones(len(b), dtype=torch.int64)]), 2)
    out = remove_statistical_outliers(cloud, neighbors=20, std_ratio=2.0)
    for s, arr in enumerate((a, b)):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(arr.astype(np.float32).astype(np.float64)))
        _, ind = pc.remove_statistical_outlier(20, 2.0)
        ref = arr.astype(np.float32)[np.asarray(ind)]
        np.testing.assert_array_equal(out.of(s)[0].numpy(), ref)


@pytest.mark.parametrize("index", [1, 3])
def test_lift_chain_on_sunrgbd_frames(index):
    """The whole chain on real depth: planted affine bias, observed middle third, floor labels from
    the dataset's own gravity (Rtilt): the lowest 5 cm band of the upright cloud."""
    from perception.chain import lift_samples

    need(SUN)
    depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
    rtilt, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
    pts, valid = backproject(depth, k)
    v = valid[0].numpy()
    z_up = (pts[0].numpy().astype(np.float64) @ (rtilt @ ds.CAM_TO_SUNRGBD).T)[..., 2]
    floor = v & (np.abs(z_up - np.percentile(z_up[v], 2)) < 0.05)
    labels = np.where(floor, 11, 0)
    labels[~v] = -1
    pred = np.where(depth > 0, (depth - 0.2) / 1.15, 0).astype(np.float32)
    ref = depth.copy()
    w = depth.shape[1]
    ref[:, : w // 3] = 0
    ref[:, 2 * w // 3:] = 0
    res = lift_samples(pred, labels, k, reference=ref)
    assert abs(float(res.fit.scale[0]) - 1.15) < 1e-3 and abs(float(res.fit.shift[0]) - 0.2) < 1e-3
    assert 1.15 < float(res.floor.height[0]) < 1.27  # README: camera heights 1.16–1.26 m
    up_cam = (rtilt @ ds.CAM_TO_SUNRGBD).T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(min(float(np.dot(up_cam, res.floor.normal[0].numpy())), 1.0))) < 3.0
    p = res.points[0, : int(res.counts[0])]
    z, lab = p[:, 2], p[:, 3]
    assert float(z[lab != 11].min()) >= 0.2 - 1e-6 and float(z[lab == 11].abs().max()) <= 0.2 + 1e-6
