"""The compiled trim-and-gather and packing give the torch implementations' tensors bit for bit (issue 11).

``perception.filter.trimmed_grid_cloud`` replaces ``Cloud.from_grid(xyz, label, valid &
trim_keep(...))`` and ``perception.pack.pack`` fills the padded rows in one compiled pass;
``_reference_pack`` below is the previous ``pack`` (commit ac68e18), frozen here. Real SUN RGB-D
frames from ../shared/data and the benchmark batch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mdjax.vocab import DEFAULT_VOCAB
from perception import datasets as ds
from perception.filter import trim_keep, trimmed_grid_cloud
from perception.floor import fit_floor, floor_frame, to_world
from perception.lift import backproject
from perception.pack import Cloud, pack

SUN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "sunrgbd"
FLOOR = DEFAULT_VOCAB.floor


def need(path: Path):
    if not path.exists():
        pytest.skip(f"reference data {path} is missing (see ../shared/data/README.md)")


def _reference_pack(cloud, *, num_points=None, vocab=DEFAULT_VOCAB):
    counts = cloud.counts()
    biggest = int(counts.max()) if cloud.num_samples else 0
    m = max(1, biggest) if num_points is None else int(num_points)
    assert biggest <= m
    assert bool(torch.isfinite(cloud.xyz).all())
    out = torch.zeros(cloud.num_samples, m, 4, dtype=torch.float32)
    out[..., 3] = float(vocab.pad)
    starts = torch.cumsum(counts, 0) - counts
    row = torch.arange(cloud.sample.numel()) - starts[cloud.sample]
    out[cloud.sample, row, :3] = cloud.xyz.to(torch.float32)
    out[cloud.sample, row, 3] = cloud.label.to(torch.float32)
    return out


def _sun_world(stride):
    """The four SUN RGB-D frames in the floor frame (fitted on the gravity floor band), labelled by height."""
    xyz, valid, labels = [], [], []
    for index in (1, 2, 3, 4):
        depth = ds.mm_depth(SUN / "depth_png_derived" / f"{index:06d}_depth_mm.png")
        rtilt, k = ds.sunrgbd_calib(SUN / "calib" / f"{index:06d}.txt")
        pts, v = backproject(depth, k, stride=stride)
        z_up = (pts[0].numpy().astype(np.float64) @ (rtilt @ ds.CAM_TO_SUNRGBD).T)[..., 2]
        floor = v[0].numpy() & (np.abs(z_up - np.percentile(z_up[v[0].numpy()], 2)) < 0.05)
        plane = fit_floor(pts.reshape(1, -1, 3), torch.from_numpy(floor.reshape(1, -1)), min_inlier_ratio=0.1)
        rot, tr = floor_frame(plane)
        w = to_world(pts, rot, tr)
        lab = torch.where(torch.from_numpy(floor)[None], FLOOR, (w[..., 2] * 2).floor().long().clamp(0, 10))
        lab[:, :3, :] = -1  # some unlabelled pixels
        xyz.append(w[0]), valid.append(v[0]), labels.append(lab[0])
    return torch.stack(xyz), torch.stack(labels), torch.stack(valid)


@pytest.mark.parametrize("stride", [1, 3])
def test_trim_gather_and_pack_on_sunrgbd(stride):
    need(SUN)
    xyz, lab, valid = _sun_world(stride)
    for height in (0.2, 0.0, 0.05):
        new = trimmed_grid_cloud(xyz, lab, valid, height=height, floor_label=FLOOR)
        ref = Cloud.from_grid(xyz, lab, valid & trim_keep(xyz[..., 2], lab, height=height, floor_label=FLOOR))
        for f in ("xyz", "label", "sample"):
            assert torch.equal(getattr(new, f), getattr(ref, f))
        assert new.num_samples == ref.num_samples == 4
        assert torch.equal(pack(new), _reference_pack(ref))
        assert torch.equal(pack(new, num_points=int(new.counts().max()) + 7), _reference_pack(ref, num_points=int(
            new.counts().max()) + 7))
    # the strided (non-contiguous) label view the chain passes
    sub = (xyz[:, ::2, ::2].contiguous(), lab[:, ::2, ::2], valid[:, ::2, ::2].contiguous())
    new = trimmed_grid_cloud(*sub, height=0.2, floor_label=FLOOR)
    ref = Cloud.from_grid(*sub[:2], sub[2] & trim_keep(sub[0][..., 2], sub[1], height=0.2, floor_label=FLOOR))
    assert torch.equal(new.xyz, ref.xyz) and torch.equal(new.label, ref.label)


def test_pack_edge_cases():
    empty = Cloud(torch.zeros(0, 3), torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64), 3)
    assert torch.equal(pack(empty), _reference_pack(empty))
    c = Cloud(torch.tensor([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0], [6.0, 7.0, 8.0]]), torch.tensor([1, 2, 3]),
              torch.tensor([0, 2, 2]), 4)  # samples 1 and 3 empty
    assert torch.equal(pack(c), _reference_pack(c))
    assert torch.equal(pack(c, num_points=5), _reference_pack(c, num_points=5))
    bad = Cloud(c.xyz.clone(), c.label, c.sample, 4)
    bad.xyz[2, 1] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        pack(bad)
    with pytest.raises(ValueError, match="num_points"):
        pack(c, num_points=1)
    c64 = Cloud(c.xyz.double(), c.label, c.sample, 4)
    assert torch.equal(pack(c64), _reference_pack(c64))


def test_cloud_select_equals_boolean_indexing():
    """Cloud.select (compiled for float32/int64 clouds) keeps the rows torch's boolean indexing keeps."""
    g = torch.Generator().manual_seed(0)
    xyz = torch.randn(5000, 3, generator=g)
    label = torch.randint(0, 12, (5000,), generator=g)
    sample = torch.sort(torch.randint(0, 4, (5000,), generator=g)).values
    c = Cloud(xyz, label, sample, 4)
    for p in (0.0, 0.03, 0.5, 1.0):
        keep = torch.rand(5000, generator=g) >= p
        out = c.select(keep)
        assert torch.equal(out.xyz, xyz[keep]) and torch.equal(out.label, label[keep])
        assert torch.equal(out.sample, sample[keep]) and out.num_samples == 4
    c64 = Cloud(xyz.double(), label, sample, 4)  # the torch path
    assert torch.equal(c64.select(keep).xyz, xyz.double()[keep])
