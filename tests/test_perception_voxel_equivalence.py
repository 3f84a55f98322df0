"""The compiled voxel downsampling gives the torch implementation's clouds bit for bit (issue 11).

``perception.filter.voxel_downsample`` groups points with float32 ``floor(p / voxel)`` (torch's
division), one int64 key per point and a stable radix sort, and sums each voxel's points in input
order as ``index_add_`` does; ``voxel_downsample_torch`` is the previous implementation (commit
1b4aa4d), kept as the fallback. Every output tensor must be equal (``torch.equal``) on real SUN
RGB-D frames and lidar scans from ../shared/data, the benchmark batch and synthetic edge cases.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from perception import datasets as ds
from perception.filter import voxel_downsample, voxel_downsample_torch
from perception.lift import backproject
from perception.pack import Cloud

SUN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "sunrgbd"


def need(path: Path):
    if not path.exists():
        pytest.skip(f"reference data {path} is missing (see ../shared/data/README.md)")


def assert_same(cloud, voxel):
    new, old = voxel_downsample(cloud, voxel=voxel), voxel_downsample_torch(cloud, voxel=voxel)
    assert torch.equal(new.xyz, old.xyz) and new.xyz.dtype == old.xyz.dtype
    assert torch.equal(new.label, old.label) and torch.equal(new.sample, old.sample)
    assert new.num_samples == old.num_samples
    return new


def _cloud(parts, labels=None):
    xyz = torch.cat([torch.as_tensor(p, dtype=torch.float32) for p in parts])
    sample = torch.cat([torch.full((len(p),), i, dtype=torch.int64) for i, p in enumerate(parts)])
    label = torch.zeros(len(xyz), dtype=torch.int64) if labels is None else labels
    return Cloud(xyz, label, sample, len(parts))


def test_sunrgbd_depth_frames_with_labels():
    """Four real frames back-projected in one cloud, labelled by height band (five labels), several voxels;
    the samples shuffled so the input is not in sample order."""
    need(SUN)
    parts = []
    for index in (1, 2, 3, 4):
        depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
        _, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
        pts, valid = backproject(depth, k, stride=2)
        parts.append(pts[0][valid[0]])
    cloud = _cloud(parts)
    cloud = Cloud(cloud.xyz, torch.clamp((cloud.xyz[:, 1] * 4).floor().long() + 2, 0, 4), cloud.sample, 4)
    for voxel in (0.05, 0.03, 0.2, 0.011):
        out = assert_same(cloud, voxel)
        assert len(out.xyz) < len(cloud.xyz)
    perm = torch.randperm(len(cloud.xyz), generator=torch.Generator().manual_seed(0))
    assert_same(Cloud(cloud.xyz[perm], cloud.label[perm], cloud.sample[perm], 4), 0.05)


@pytest.mark.parametrize("index", [1, 3])
def test_sunrgbd_lidar(index):
    need(SUN)
    pc = np.load(SUN / "lidar" / f"{index:06d}.npz")["pc"]
    labels = torch.from_numpy((pc[:, 3] * 10).astype(np.int64))  # a label from the red channel
    cloud = Cloud(torch.from_numpy(pc[:, :3].copy()), labels, torch.zeros(len(pc), dtype=torch.int64), 1)
    for voxel in (0.05, 0.02):
        assert_same(cloud, voxel)


def test_benchmark_batch_cloud():
    import dataclasses
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import bench_perception as bp
    from perception.chain import LiftSettings, lift_samples

    k, depth, labels, pred, lab, ref = bp.make_batch(4, 768, seed=0)
    res = lift_samples(pred, lab, k, reference=ref, seed=1,
                       settings=dataclasses.replace(LiftSettings(), voxel_size=0.0, outlier_neighbors=0))
    n = res.counts.tolist()
    cloud = Cloud(torch.cat([res.points[b, :c, :3] for b, c in enumerate(n)]),
                  torch.cat([res.points[b, :c, 3] for b, c in enumerate(n)]).long(),
                  torch.cat([torch.full((c,), b, dtype=torch.int64) for b, c in enumerate(n)]), 4)
    assert_same(cloud, 0.05)


def test_edge_cases():
    rng = np.random.default_rng(0)
    base = rng.normal(0.0, 2.0, (3000, 3))
    dup = np.concatenate([base, base[:500], -base[:200]])  # repeated points, negative coordinates
    assert_same(_cloud([dup, base[:1], np.zeros((0, 3)), base * 1e-3]), 0.05)
    assert_same(_cloud([np.array([[0.05, -0.05, 0.1]]) * k for k in range(1, 40)]), 0.05)  # on voxel faces
    assert_same(_cloud([base]), 1e-4)
    # fallbacks: negative labels and a key span beyond 62 bits take the torch path
    lab = torch.from_numpy(rng.integers(-1, 3, len(base)))
    assert_same(_cloud([base], lab), 0.05)
    far = np.concatenate([base, [[1e5, -1e5, 1e5]]])
    assert_same(_cloud([far]), 1e-4)
    empty = _cloud([np.zeros((0, 3))])
    assert voxel_downsample(empty, voxel=0.05).xyz.shape == (0, 3)
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(empty, voxel=0.0)
